"""Small NumPy polyline helpers shared by the map reader, the vectoriser and the simulator."""

from __future__ import annotations

import numpy as np


def polyline_length(xy: np.ndarray) -> float:
    """Total length of an (n, 2) polyline, metres."""
    if len(xy) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def cumulative_length(xy: np.ndarray) -> np.ndarray:
    """Arc length at every vertex, starting at 0."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1) if len(xy) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_at(xy: np.ndarray, s: np.ndarray, cum: np.ndarray | None = None) -> np.ndarray:
    """Points at arc lengths ``s`` along the polyline (clamped to its ends); ``cum``: its
    ``cumulative_length``, where the caller keeps it (a walker resamples its path every step)."""
    cum = cumulative_length(xy) if cum is None else cum
    if cum[-1] <= 0.0:
        return np.repeat(xy[:1], len(s), axis=0)
    s = np.clip(s, 0.0, cum[-1])
    return np.column_stack([np.interp(s, cum, xy[:, 0]), np.interp(s, cum, xy[:, 1])])


def resample_count(xy: np.ndarray, n: int) -> np.ndarray:
    """``n`` points at equal arc-length fractions from the first vertex to the last."""
    total = cumulative_length(xy)[-1]
    return resample_at(xy, np.linspace(0.0, total, n))


def signed_distance(xy: np.ndarray, p: np.ndarray) -> float:
    """Distance from point ``p`` to the polyline, positive when ``p`` lies to its left."""
    a, b = xy[:-1], xy[1:]
    ab = b - a
    ap = p - a
    denom = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    d = np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
    i = int(np.argmin(d))
    cross = ab[i, 0] * ap[i, 1] - ab[i, 1] * ap[i, 0]
    return float(d[i]) if cross >= 0 else -float(d[i])


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray
                ) -> np.ndarray:
    """(A, 4, 2) corners of oriented boxes centred on (x, y)."""
    c, s = np.cos(heading), np.sin(heading)
    half = np.stack([length, width], axis=-1)[:, None, :] / 2 * np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]])
    return np.stack([x[:, None] + c[:, None] * half[..., 0] - s[:, None] * half[..., 1],
                     y[:, None] + s[:, None] * half[..., 0] + c[:, None] * half[..., 1]], axis=-1)
