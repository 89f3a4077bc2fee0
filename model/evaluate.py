"""``starnet evaluate``: metrics per location and overall, from the tensor store of a split."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from model.baselines import cv
from model.metrics import summarize
from pipeline.errors import InputError
from pipeline.tensor_store import SCALARS, open_store, store_dir


def _split_arrays(data: Path, split: str) -> tuple[Path, dict[str, np.ndarray]]:
    path = store_dir(data, split)
    meta, arrays = open_store(path)
    if meta["count"] == 0:
        raise InputError(path, f"split '{split}' has no samples")
    return path, arrays


def _grouped(path: Path, arrays: dict[str, np.ndarray], pred: np.ndarray) -> dict[str, dict[str, float]]:
    """{'overall': metrics, '<dataset>/<location>': metrics, ...} of predictions for a whole split."""
    sc = np.asarray(arrays["scalars"], dtype=np.float64)
    gt = np.asarray(arrays["future"], dtype=np.float64) / 100.0
    heading, speed = sc[:, SCALARS.index("heading_end_local")], sc[:, SCALARS.index("speed_end")]
    index = pq.read_table(path / "index.parquet", columns=["dataset", "location"])
    groups = np.char.add(np.char.add(index["dataset"].to_numpy().astype(str), "/"),
                         index["location"].to_numpy().astype(str))
    out = {"overall": summarize(pred, gt, heading, speed)}
    for g in sorted(set(groups.tolist())):
        m = groups == g
        out[g] = summarize(pred[m], gt[m], heading[m], speed[m])
    return out


def evaluate_cv(data: Path, split: str) -> dict[str, dict[str, float]]:
    """Constant velocity from the dataset's velocity at t0."""
    path, arrays = _split_arrays(data, split)
    sc = np.asarray(arrays["scalars"], dtype=np.float64)
    v = np.stack([sc[:, SCALARS.index("vx0_local")], sc[:, SCALARS.index("vy0_local")]], axis=-1)
    return _grouped(path, arrays, cv.predict(v, arrays["future"].shape[1]))


def evaluate_run(run: Path, data: Path, split: str, device: str = "cpu") -> dict[str, dict[str, float]]:
    """A trained run's best checkpoint on a split."""
    from model.data import StoreDataset
    from model.run import load_run
    from model.train import predict

    path, arrays = _split_arrays(data, split)
    model, _ = load_run(run, device)
    ds = StoreDataset(path)
    pred, _ = predict(model, ds, np.arange(len(ds)), device=device)
    return _grouped(path, arrays, pred)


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
