"""``starnet evaluate``: metrics per location and overall, from the tensor store of a split."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from model.baselines import cv
from model.metrics import summarize
from pipeline.errors import InputError
from pipeline.tensor_store import SCALARS, open_store, store_dir

MODELS = ("cv",)


def evaluate_cv(data: Path, split: str) -> dict[str, dict[str, float]]:
    """{'overall': metrics, '<dataset>/<location>': metrics, ...} of constant velocity."""
    path = store_dir(data, split)
    meta, arrays = open_store(path)
    if meta["count"] == 0:
        raise InputError(path, f"split '{split}' has no samples")
    sc = np.asarray(arrays["scalars"], dtype=np.float64)
    v = np.stack([sc[:, SCALARS.index("vx0_local")], sc[:, SCALARS.index("vy0_local")]], axis=-1)
    gt = np.asarray(arrays["future"], dtype=np.float64) / 100.0
    pred = cv.predict(v, gt.shape[1])
    heading, speed = sc[:, SCALARS.index("heading_end_local")], sc[:, SCALARS.index("speed_end")]
    index = pq.read_table(path / "index.parquet", columns=["dataset", "location"])
    groups = np.char.add(np.char.add(index["dataset"].to_numpy().astype(str), "/"),
                         index["location"].to_numpy().astype(str))
    out = {"overall": summarize(pred, gt, heading, speed)}
    for g in sorted(set(groups.tolist())):
        m = groups == g
        out[g] = summarize(pred[m], gt[m], heading[m], speed[m])
    return out


def format_table(model: str, split: str, results: dict[str, dict[str, float]]) -> str:
    lines = [f"{model} on {split}", f"{'location':42s} {'samples':>8s} {'minADE':>8s} {'minFDE':>8s} {'MR':>7s}"]
    for name, r in results.items():
        lines.append(f"{name:42s} {r['samples']:8d} {r['minADE']:8.3f} {r['minFDE']:8.3f} {r['MR']:7.3f}")
    return "\n".join(lines)
