"""Windows, prediction targets and joint candidate sets of one recording (DESIGN 2, 5).

Everything works on a dense (agent x step) grid of the recording, so a window's targets and
their pairwise distances are array operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from pipeline.config import SampleConfig


@dataclass
class Grid:
    """One recording on a dense grid: agent a at step first_step + s."""

    first_step: int
    track_id: np.ndarray  # (A,)
    agent_class: np.ndarray  # (A,) str
    is_vehicle: np.ndarray  # (A,) bool
    length: np.ndarray  # (A,) m (NaN for unknown)
    width: np.ndarray
    present: np.ndarray  # (A, S) bool
    x: np.ndarray  # (A, S) float64, 0 where absent
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray

    @property
    def steps(self) -> int:
        return self.present.shape[1]


def build_grid(tracks: pl.DataFrame, first_step: int, last_step: int) -> Grid:
    ids, inverse = np.unique(tracks["track_id"].to_numpy(), return_inverse=True)
    s = tracks["step"].to_numpy().astype(np.int64) - first_step
    shape = (len(ids), last_step - first_step + 1)
    present = np.zeros(shape, dtype=bool)
    present[inverse, s] = True
    cols = {}
    for name in ("x", "y", "heading", "vx", "vy"):
        arr = np.zeros(shape)
        arr[inverse, s] = tracks[name].to_numpy()
        cols[name] = arr
    first_row = np.unique(inverse, return_index=True)[1]

    def per_agent(name: str) -> np.ndarray:
        return tracks[name].to_numpy()[first_row]

    def size(name: str) -> np.ndarray:  # NULL (unknown size) becomes NaN
        return tracks[name].cast(pl.Float64).fill_null(float("nan")).to_numpy()[first_row]

    return Grid(first_step, ids, per_agent("agent_class"), per_agent("is_vehicle").astype(bool), size("length"),
                size("width"), present, **cols)


def window_starts(grid: Grid, cfg: SampleConfig) -> np.ndarray:
    """Grid indices of every window start (stride from the recording's first step)."""
    return np.arange(0, grid.steps - cfg.window + 1, cfg.stride)


def targets(grid: Grid, start: int, cfg: SampleConfig) -> np.ndarray:
    """Agents that are vehicles present on every step of the window starting at ``start``."""
    full = grid.present[:, start:start + cfg.window].all(axis=1)
    return np.flatnonzero(full & grid.is_vehicle)


def joint_candidates(grid: Grid, start: int, tgt: np.ndarray, cfg: SampleConfig) -> list[np.ndarray]:
    """For each virtual ego in ``tgt``: itself plus the targets that come within d_joint of it at
    any step of the window, ordered by that minimum distance, at most K_max (DESIGN 5)."""
    sl = slice(start, start + cfg.window)
    xy = np.stack([grid.x[tgt, sl], grid.y[tgt, sl]], axis=-1)  # (T, W, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1).min(axis=-1)  # (T, T)
    out = []
    for i in range(len(tgt)):
        close = np.flatnonzero(d[i] <= cfg.joint_distance_m)
        close = close[close != i]
        order = np.concatenate([[i], close[np.argsort(d[i, close], kind="stable")]])[: cfg.joint_max_agents]
        out.append(tgt[order])
    return out
