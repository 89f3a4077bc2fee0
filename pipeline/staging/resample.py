"""Resampling of fixed-rate tracks onto the common 10 Hz grid (docs/design.md §2).

inD is 25 Hz: 2.5 raw frames per grid step, so frames cannot be dropped; every quantity is
interpolated linearly in time, headings through unwrapped angles, only inside each track's
observed span (never extrapolated). Vectorised over all tracks of a recording at once.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import DT
from pipeline.staging.tracks import wrap_angle

_EPS = 1e-9


def unwrap_per_track(track: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """np.unwrap applied within each block of equal ``track`` values (rows grouped by track)."""
    if len(angle) < 2:
        return angle.astype(np.float64)
    d = wrap_angle(np.diff(angle))
    d[track[1:] != track[:-1]] = 0.0
    start = np.concatenate([[True], track[1:] != track[:-1]])
    block = np.cumsum(start) - 1
    base = angle[start]
    csum = np.concatenate([[0.0], np.cumsum(d)])
    return base[block] + csum - csum[start][block]


def resample_tracks(
    track: np.ndarray, frame: np.ndarray, frame_rate: float, columns: dict[str, np.ndarray],
    angle_columns: tuple[str, ...] = (),
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Interpolate rows grouped by track with contiguous frames onto t = step * DT.

    Returns (track id per output row, step per output row, interpolated columns). The time of
    raw frame f is f / frame_rate.
    """
    start = np.flatnonzero(np.concatenate([[True], track[1:] != track[:-1]]))
    end = np.concatenate([start[1:], [len(track)]]) - 1
    f0, f1 = frame[start].astype(np.float64), frame[end].astype(np.float64)
    per_step = DT * frame_rate  # raw frames per grid step
    k0 = np.ceil(f0 / per_step - _EPS).astype(np.int64)
    k1 = np.floor(f1 / per_step + _EPS).astype(np.int64)
    counts = np.maximum(k1 - k0 + 1, 0)
    owner = np.repeat(np.arange(len(start)), counts)
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    steps = k0[owner] + offsets
    pos = steps * per_step - f0[owner]  # fractional row offset within the track
    pos = np.clip(pos, 0.0, (f1 - f0)[owner])
    i0 = np.floor(pos + _EPS).astype(np.int64)
    w = pos - i0
    w[w < _EPS] = 0.0
    row0 = start[owner] + i0
    row1 = np.minimum(row0 + 1, end[owner])
    out: dict[str, np.ndarray] = {}
    for name, values in columns.items():
        v = unwrap_per_track(track, values) if name in angle_columns else values.astype(np.float64)
        res = v[row0] * (1.0 - w) + v[row1] * w
        out[name] = wrap_angle(res) if name in angle_columns else res
    return track[start][owner], steps, out
