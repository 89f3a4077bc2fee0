"""Windows, prediction targets and joint candidate sets of one recording (docs/design.md §2, §5).

Everything works on a dense (agent x step) grid of the recording, so a window's targets and
their pairwise distances are array operations. Two rules cut windows: training windows
(``sample``: targets present on the whole window, candidates chosen over it, future included)
and inference windows (``predict``: targets present on the past, candidates chosen over the
past alone, since there may be no future).
"""

from __future__ import annotations

from collections.abc import Iterator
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


#: A recording's grid is built whole up to this many (agent, step) cells (about 40 bytes each);
#: beyond, in blocks of windows, so memory follows the agents that can be in a window, not
#: every track times the recording's length (a recording of many short tracks).
MAX_GRID_CELLS = 4_000_000


def training_grids(tracks: pl.DataFrame, first_step: int, last_step: int, cfg: SampleConfig,
                   max_cells: int = MAX_GRID_CELLS) -> Iterator[Grid]:
    """The grids whose training windows are the recording's, in order: one grid of the whole
    recording when it has at most ``max_cells`` cells, else grids of consecutive windows, each
    holding the agents present on its steps, as few windows as keep it under ``max_cells`` (one
    at least). Agents keep their order (by track id), so every window's targets, neighbours and
    candidates are those of the whole grid."""
    steps = last_step - first_step + 1
    n_windows = len(range(0, steps - cfg.window + 1, cfg.stride))
    if n_windows == 0:
        return
    track_steps = tracks["step"].to_numpy().astype(np.int64)
    if tracks["track_id"].n_unique() * steps <= max_cells:
        yield build_grid(tracks, first_step, last_step)
        return
    order = np.argsort(track_steps, kind="stable")
    sorted_steps, ids = track_steps[order], tracks["track_id"].to_numpy()[order]
    k, m = 0, n_windows
    while k < n_windows:
        m = min(m, n_windows - k)
        while True:
            lo, hi = first_step + k * cfg.stride, first_step + (k + m - 1) * cfg.stride + cfg.window
            rows = slice(np.searchsorted(sorted_steps, lo), np.searchsorted(sorted_steps, hi))
            if m == 1 or len(np.unique(ids[rows])) * (hi - lo) <= max_cells:
                break
            m //= 2
        yield build_grid(tracks[np.sort(order[rows])], lo, hi - 1)
        k += m
        m *= 2


def window_starts(grid: Grid, cfg: SampleConfig) -> np.ndarray:
    """Grid indices of every window start (stride from the recording's first step)."""
    return np.arange(0, grid.steps - cfg.window + 1, cfg.stride)


def targets(grid: Grid, start: int, cfg: SampleConfig) -> np.ndarray:
    """Agents that are vehicles present on every step of the window starting at ``start``."""
    full = grid.present[:, start:start + cfg.window].all(axis=1)
    return np.flatnonzero(full & grid.is_vehicle)


def joint_candidates(grid: Grid, steps: slice, tgt: np.ndarray, cfg: SampleConfig) -> list[np.ndarray]:
    """For each virtual ego in ``tgt``: itself plus the targets that come within d_joint of it at
    any of the grid ``steps`` (a training window's, or an inference window's past), ordered by
    that minimum distance, at most K_max (docs/design.md §5)."""
    xy = np.stack([grid.x[tgt, steps], grid.y[tgt, steps]], axis=-1)  # (T, W, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1).min(axis=-1)  # (T, T)
    out = []
    for i in range(len(tgt)):
        close = np.flatnonzero(d[i] <= cfg.joint_distance_m)
        close = close[close != i]
        order = np.concatenate([[i], close[np.argsort(d[i, close], kind="stable")]])[: cfg.joint_max_agents]
        out.append(tgt[order])
    return out


@dataclass(frozen=True)
class Window:
    """One t0 of a recording: its grid index, its targets (agent indices) and the grid steps
    over which joint candidates are chosen."""

    t0: int
    targets: np.ndarray
    candidate_steps: slice


def training_windows(grid: Grid, cfg: SampleConfig) -> Iterator[Window]:
    """``sample``'s windows: every stride, targets on the whole window (docs/design.md §2)."""
    for start in window_starts(grid, cfg):
        tgt = targets(grid, start, cfg)
        if len(tgt):
            yield Window(start + cfg.history - 1, tgt, slice(start, start + cfg.window))


def inference_windows(grid: Grid, cfg: SampleConfig, every: int) -> Iterator[Window]:
    """``predict``'s windows: t0 every ``every`` steps from the first with a whole past (the
    training windows' t0s when ``every`` is the stride); targets are the vehicles present on all
    H past steps, future or not."""
    h = cfg.history
    for t0 in range(h - 1, grid.steps, every):
        past = slice(t0 - h + 1, t0 + 1)
        tgt = np.flatnonzero(grid.present[:, past].all(axis=1) & grid.is_vehicle)
        if len(tgt):
            yield Window(t0, tgt, past)
