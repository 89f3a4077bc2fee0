"""Trajectory metrics (docs/design.md §10) on NumPy arrays: minADE/minFDE over modes and the
INTERACTION miss rate. Predictions are (S, M, F, 2), ground truth (S, F, 2), both in the agent's
local frame.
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


def joint_metrics(pred: np.ndarray, gt: np.ndarray, scene: np.ndarray, pred_map: np.ndarray, width: np.ndarray
                  ) -> dict[str, float]:
    """Scene-level metrics of joint predictions, one mode index for all agents of a scene.

    ``pred`` (R, M, F, 2) and ``gt`` (R, F, 2) per candidate row in its own frame, ``scene`` (R,)
    the scene of each row, ``pred_map`` (R, M, F, 2) the same predictions in the map frame and
    ``width`` (R,) the agents' widths. minJointADE/FDE: per scene the best mode index of the
    agents' mean error, averaged over scenes. Cross-collision rate: over (scene, mode) pairs of
    scenes with K >= 2, the share where two predicted agents come closer than half their widths
    summed at the same step (an overlap whatever their headings: a conservative count).
    """
    d = displacement(pred, gt)  # (R, M, F)
    scenes, inverse, counts = np.unique(scene, return_inverse=True, return_counts=True)
    ade = np.zeros((len(scenes), d.shape[1]))
    fde = np.zeros_like(ade)
    np.add.at(ade, inverse, d.mean(axis=-1))
    np.add.at(fde, inverse, d[..., -1])
    ade, fde = ade / counts[:, None], fde / counts[:, None]
    collided, pairs_scenes = 0, 0
    for s in np.flatnonzero(counts >= 2):
        rows = np.flatnonzero(inverse == s)
        p = pred_map[rows]  # (K, M, F, 2)
        dist = np.linalg.norm(p[:, None] - p[None, :], axis=-1)  # (K, K, M, F)
        limit = (width[rows][:, None] + width[rows][None, :]) / 2
        close = (dist < limit[..., None, None]) & ~np.eye(len(rows), dtype=bool)[..., None, None]
        collided += int(close.any(axis=(0, 1, 3)).sum())
        pairs_scenes += p.shape[1]
    return {"scenes": len(scenes), "minJointADE": float(ade.min(axis=1).mean()),
            "minJointFDE": float(fde.min(axis=1).mean()),
            "cross_collision": float(collided / pairs_scenes) if pairs_scenes else 0.0}


def joint_metrics_by_k(pred: np.ndarray, gt: np.ndarray, scene: np.ndarray, pred_map: np.ndarray,
                       width: np.ndarray) -> dict[int, dict[str, float]]:
    """:func:`joint_metrics` per scene size K (the number of agents of a scene): K -> metrics of
    the scenes with K agents (same arguments). Their scene-weighted means are the overall figures."""
    _scenes, inverse, counts = np.unique(scene, return_inverse=True, return_counts=True)
    k_of_row = counts[inverse]
    out = {}
    for k in np.unique(counts):
        rows = k_of_row == k
        out[int(k)] = joint_metrics(pred[rows], gt[rows], scene[rows], pred_map[rows], width[rows])
    return out
