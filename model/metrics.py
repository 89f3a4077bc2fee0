"""Trajectory metrics (DESIGN 10) on NumPy arrays: minADE/minFDE over modes and the INTERACTION
miss rate. Predictions are (S, M, F, 2), ground truth (S, F, 2), both in the agent's local frame.
"""

from __future__ import annotations

import numpy as np


def displacement(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(S, M, F) L2 error of every mode at every step."""
    return np.linalg.norm(pred - gt[:, None], axis=-1)


def min_ade_fde(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: min over modes of the mean error, and of the final error."""
    d = displacement(pred, gt)
    return d.mean(axis=-1).min(axis=-1), d[..., -1].min(axis=-1)


def miss(pred: np.ndarray, gt: np.ndarray, heading_end: np.ndarray, speed_end: np.ndarray) -> np.ndarray:
    """INTERACTION miss per sample: every mode's final error, rotated into the ground-truth heading at
    the last step, exceeds 1 m laterally or the speed-dependent longitudinal threshold (1 m below
    1.4 m/s, 2 m above 11 m/s, linear in between)."""
    e = pred[:, :, -1] - gt[:, None, -1]  # (S, M, 2)
    c, s = np.cos(heading_end)[:, None], np.sin(heading_end)[:, None]
    lon = c * e[..., 0] + s * e[..., 1]
    lat = -s * e[..., 0] + c * e[..., 1]
    lon_thr = np.interp(speed_end, [1.4, 11.0], [1.0, 2.0])[:, None]
    missed = (np.abs(lon) > lon_thr) | (np.abs(lat) > 1.0)
    return missed.all(axis=1)


def summarize(pred: np.ndarray, gt: np.ndarray, heading_end: np.ndarray, speed_end: np.ndarray) -> dict[str, float]:
    ade, fde = min_ade_fde(pred, gt)
    return {"samples": len(gt), "minADE": float(ade.mean()), "minFDE": float(fde.mean()),
            "MR": float(miss(pred, gt, heading_end, speed_end).mean())}
