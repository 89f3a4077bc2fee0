"""``starnet evaluate``: metrics per location and overall, from the tensor store of a split."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from model.baselines import cv
from model.inference.metrics import joint_metrics, joint_metrics_by_k, summarize
from pipeline.errors import InputError
from pipeline.sampling.layout import decoded, scalar
from pipeline.sampling.tensor_store import open_joint, open_store, store_dir


def _split_arrays(data: Path, split: str) -> tuple[Path, dict[str, np.ndarray]]:
    path = store_dir(data, split)
    meta, arrays = open_store(path)
    if meta["count"] == 0:
        raise InputError(path, f"split '{split}' has no samples")
    return path, arrays


def _grouped(path: Path, arrays: dict[str, np.ndarray], pred: np.ndarray, rows: np.ndarray | None = None,
             by: str = "location") -> dict[str, dict[str, float]]:
    """{'overall': metrics, '<dataset>/<location>': metrics, ...} of predictions for the store
    rows ``rows`` (default: the whole split, in store order); ``by="dataset"``: {'<dataset>': ...}."""
    rows = np.arange(len(arrays["scalars"])) if rows is None else rows
    gt = decoded(arrays, "future", rows)
    heading, speed = scalar(arrays, "heading_end_local", rows), scalar(arrays, "speed_end", rows)
    index = pq.read_table(path / "index.parquet", columns=["dataset", "location"])
    groups = index["dataset"].to_numpy().astype(str)
    if by == "location":
        groups = np.char.add(np.char.add(groups, "/"), index["location"].to_numpy().astype(str))
    groups = groups[rows]
    out = {"overall": summarize(pred, gt, heading, speed)}
    for g in sorted(set(groups.tolist())):
        m = groups == g
        out[g] = summarize(pred[m], gt[m], heading[m], speed[m])
    return out


def evaluate_cv(data: Path, split: str, by: str = "location") -> dict[str, dict[str, float]]:
    """Constant velocity from the dataset's velocity at t0."""
    path, arrays = _split_arrays(data, split)
    v = np.stack([scalar(arrays, "vx0_local"), scalar(arrays, "vy0_local")], axis=-1)
    return _grouped(path, arrays, cv.predict(v, arrays["future"].shape[1]), by=by)


def evaluate_run(run: Path, data: Path, split: str, device: str = "cpu", by: str = "location"
                 ) -> dict[str, dict[str, float]]:
    """A trained run's best checkpoint on a split (joint models: on the virtual ego of every joint
    scene, which with ``starnet sample --joint`` is every target once).

    >>> metrics = starnet.evaluate_run(run, data, "val")
    >>> sorted(metrics["overall"])
    ['MR', 'minADE', 'minFDE', 'samples']
    """
    return evaluate_run_and_scenes(run, data, split, device, by)[0]


def evaluate_run_and_scenes(run: Path, data: Path, split: str, device: str = "cpu", by: str = "location"
                            ) -> tuple[dict[str, dict[str, float]], dict[str, float] | None]:
    """:func:`evaluate_run`, and for a single-agent model on a split sampled with ``--joint`` the
    scene metrics of its predictions, each scene's candidates predicted alone and joined by a
    common mode index (None without joint scenes; joint models: :func:`evaluate_joint_run`)."""
    from model.inference.predict import open_run_split, predict
    from model.run import load_run

    path, arrays = _split_arrays(data, split)
    model, config = load_run(run, device)
    ds = open_run_split(config.model, config.model_config, path, run)
    scenes = np.arange(len(ds))
    pred, _ = predict(model, ds, scenes, device=device, label=f"predict {Path(run).name} ({split})")
    rows = ds.label_rows(scenes)
    per_agent = _grouped(path, arrays, pred, rows, by=by)
    if ds.joint or not (path / "joint_rows.npy").is_file():
        return per_agent, None
    joint_rows, _ = open_joint(path)
    k = (joint_rows >= 0).sum(axis=1)
    cand_rows = joint_rows[joint_rows >= 0]  # row-major: scene by scene, candidates in order
    return per_agent, _scene_metrics(arrays, pred[cand_rows], cand_rows, np.repeat(np.arange(len(k)), k))


def _scene_metrics(arrays: dict[str, np.ndarray], pos: np.ndarray, rows: np.ndarray, scene: np.ndarray
                   ) -> dict[str, float]:
    """model.inference.metrics.joint_metrics of predictions ``pos`` (R, M, F, 2), each in its store row's frame."""
    from pipeline.frames import to_global

    origin = decoded(arrays, "origin", rows)
    r, m, f, _ = pos.shape
    pred_map = to_global(pos.reshape(r, m * f, 2), origin[:, :2], origin[:, 2]).reshape(pos.shape)
    gt = decoded(arrays, "future", rows)
    width = scalar(arrays, "width", rows)
    by_k = joint_metrics_by_k(pos, gt, scene, pred_map, width)
    per_k = {f"K={k} {name}": v for k, r in by_k.items() for name, v in r.items()}
    return joint_metrics(pos, gt, scene, pred_map, width) | per_k


def evaluate_joint_run(run: Path, data: Path, split: str, device: str = "cpu", by: str = "location"
                       ) -> tuple[dict[str, dict[str, float]], dict[str, float]]:
    """A joint run on every joint scene of a split, predicted once: the virtual egos' metrics
    (as :func:`evaluate_run`) and the scene metrics (model.inference.metrics.joint_metrics)."""
    from model.inference.predict import open_run_split, predict_scenes
    from model.run import load_run

    path, arrays = _split_arrays(data, split)
    model, config = load_run(run, device)
    ds = open_run_split(config.model, config.model_config, path, run)
    out = predict_scenes(model, ds, np.arange(len(ds)), device=device, label=f"predict {Path(run).name} ({split})")
    ego = out.cand == 0
    per_agent = _grouped(path, arrays, out.pos[ego], out.row[ego], by=by)
    return per_agent, _scene_metrics(arrays, out.pos, out.row, out.scene)


def format_table(split: str, results: dict[str, dict[str, dict[str, float]]]) -> str:
    """Table I layout: one row per model, minADE / minFDE / MR per location and overall (m = 3 modes)."""
    models = list(results)
    groups = list(results[models[0]])
    lines = [f"split {split}: minADE / minFDE in m, MR (m = 3 modes; cv has one)"]
    for g in groups:
        lines.append(f"{g} ({results[models[0]][g]['samples']} samples)")
        for name in models:
            r = results[name][g]
            lines.append(f"  {name:28s} {r['minADE']:7.3f} {r['minFDE']:7.3f} {r['MR']:7.3f}")
    return "\n".join(lines)


def evaluate_table(runs: list[Path], split: str, data: Path | None = None, device: str = "cpu") -> list[dict]:
    """The paper's Table I as rows: cv on every data folder involved, then each run on its own data
    (``data`` overrides), with minADE/minFDE/MR per dataset and the joint metrics of joint runs."""
    from model.registry import JOINT
    from model.run import RunConfig

    configs = [RunConfig.load(run) for run in runs]
    folders = [Path(data or c.data) for c in configs]
    table = []
    for folder in dict.fromkeys(folders):
        table.append({"model": "cv", "run": "", "data": str(folder), **_flat(evaluate_cv(folder, split, "dataset"))})
    for run, cfg, folder in zip(runs, configs, folders, strict=True):
        row = {"model": cfg.model, "run": Path(run).name, "data": str(folder)}
        if cfg.model in JOINT:
            per_agent, scene_metrics = evaluate_joint_run(run, folder, split, device, "dataset")
            row |= _flat(per_agent) | scene_metrics
        else:
            per_agent, scene_metrics = evaluate_run_and_scenes(run, folder, split, device, "dataset")
            row |= _flat(per_agent) | (scene_metrics or {})
        table.append(row)
    return table


def _flat(results: dict[str, dict[str, float]]) -> dict[str, float]:
    return {f"{g} {k}": v for g, r in results.items() if g != "overall" for k, v in r.items()}


def table_markdown(split: str, table: list[dict]) -> str:
    """Markdown of :func:`evaluate_table`: one row per model, ADE / FDE / MR per dataset (m = 3)."""
    datasets = sorted({c.rsplit(" ", 1)[0] for row in table for c in row if c.endswith(" minADE")})
    joint = ("minJointADE", "minJointFDE", "cross_collision")
    has_joint = any(j in row for row in table for j in joint)
    head = ["model", "run"] + [f"{d} {m}" for d in datasets for m in ("ADE", "FDE", "MR")]
    head += list(joint) if has_joint else []
    lines = [f"Table I on split {split} (best of m = 3 modes; cv has one)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in table:
        cells = [row["model"], row["run"]]
        for d in datasets:
            cells += [_cell(row.get(f"{d} {m}")) for m in ("minADE", "minFDE", "MR")]
        cells += [_cell(row.get(j)) for j in joint] if has_joint else []
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines + _per_k_markdown(table))


def _per_k_markdown(table: list[dict]) -> list[str]:
    """minJointFDE per scene size K (scenes of each K in the header), one row per model with scene figures."""
    ks = sorted({int(c.split()[0][2:]) for row in table for c in row if c.startswith("K=")})
    if not ks:
        return []
    counts = next(row for row in table if f"K={ks[0]} scenes" in row)
    head = ["model", "run"] + [f"K={k} ({int(counts.get(f'K={k} scenes', 0))})" for k in ks]
    lines = ["", "minJointFDE per scene size K (scenes)", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in table:
        if any(c.startswith("K=") for c in row):
            lines.append("| " + " | ".join([row["model"], row["run"]] + [_cell(row.get(f"K={k} minJointFDE"))
                                                                        for k in ks]) + " |")
    return lines


def _cell(v: float | None) -> str:
    return "" if v is None else f"{v:.3f}"


def write_table(runs: list[Path], split: str, data: Path | None, device: str, json_out: Path | None = None,
                markdown: Path | None = None, csv_out: Path | None = None) -> str:
    """`evaluate --table`: the paper's Table I over ``runs``, written as Markdown, CSV and JSON
    where asked; returns its Markdown for the terminal."""
    import csv
    import json

    rows = evaluate_table(runs, split, data, device)
    text = table_markdown(split, rows)
    if markdown is not None:
        markdown.write_text(text + "\n")
    if csv_out is not None:
        with csv_out.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
            writer.writeheader()
            writer.writerows(rows)
    if json_out is not None:
        json_out.write_text(json.dumps({"split": split, "table": rows}, indent=1))
    return text
