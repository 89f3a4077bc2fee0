"""How hard a dataset's traffic is to predict: figures over the sampler's own windows.

Every figure is taken over the targets of ``sample``'s training windows (vehicles present on all
55 steps, stride 15; pipeline.sampling.windows), from the staged tracks, so real and simulated data go
through the same code: constant-velocity ADE/FDE at 3 s (the dataset's velocity at t0, as
``evaluate --model cv``), the share of near-stationary targets, and distributions (median, 90th,
99th percentile) of speed at t0, longitudinal and lateral acceleration and jerk over the future,
heading change over the future, and the time gap to the leader at t0.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.config import DT, SampleConfig
from pipeline.sampling.windows import Grid, build_grid, training_windows

#: A target that moves less than this from its first position over its whole window is
#: near-stationary (parked, queued, waiting at a give-way line for 5.5 s).
STATIONARY_M = 0.5
#: The leader of a target at t0: the nearest vehicle ahead (along the target's heading) within
#: this lateral offset and heading difference, at most LEADER_RANGE_M away; time gaps only for
#: targets faster than LEADER_MIN_SPEED.
LEADER_LATERAL_M = 1.75
LEADER_HEADING_RAD = np.pi / 4
LEADER_RANGE_M = 60.0
LEADER_MIN_SPEED = 1.0
#: inD's four places are all intersections (the generated maps and INTERACTION say it in their names).
IND_INTERSECTIONS = ("bendplatz", "frankenburg", "heckstrasse", "aseag")
MAP_TYPES = ("intersection", "roundabout", "merge")
PERCENTILES = (50, 90, 99)


def map_type(location: str) -> str:
    """intersection, roundabout, merge or other, from a location's name."""
    name = location.lower()
    for kind, words in (("roundabout", ("roundabout",)), ("merge", ("merg",)),
                        ("intersection", ("intersection", *IND_INTERSECTIONS))):
        if any(w in name for w in words):
            return kind
    return "other"


@dataclass
class WindowFigures:
    """Per-target figures of a set of windows (one entry per target; acceleration and jerk one
    per target and future step)."""

    cv_ade: list[np.ndarray] = field(default_factory=list)
    cv_fde: list[np.ndarray] = field(default_factory=list)
    stationary: list[np.ndarray] = field(default_factory=list)
    speed: list[np.ndarray] = field(default_factory=list)
    lon_acc: list[np.ndarray] = field(default_factory=list)
    lat_acc: list[np.ndarray] = field(default_factory=list)
    jerk: list[np.ndarray] = field(default_factory=list)
    heading_change: list[np.ndarray] = field(default_factory=list)
    time_gap: list[np.ndarray] = field(default_factory=list)

    def add(self, other: WindowFigures) -> None:
        for f in fields(self):
            getattr(self, f.name).extend(getattr(other, f.name))

    def flat(self, name: str) -> np.ndarray:
        parts = getattr(self, name)
        return np.concatenate([np.ravel(p) for p in parts]) if parts else np.zeros(0)


@dataclass(frozen=True)
class TrafficStats:
    """The figures of one group of windows (a map type, or all)."""

    targets: int
    cv_ade: float
    cv_fde: float
    stationary_share: float
    speed: tuple[float, ...]  # m/s at t0: median, p90, p99
    lon_acc: tuple[float, ...]  # |m/s^2| over the future steps
    lat_acc: tuple[float, ...]
    jerk: tuple[float, ...]  # |longitudinal jerk| m/s^3
    heading_change: tuple[float, ...]  # |rad| from t0 to the end of the future
    time_gap: tuple[float, ...]  # s, targets with a leader
    with_leader_share: float

    @classmethod
    def of(cls, w: WindowFigures) -> TrafficStats:
        def pct(name: str) -> tuple[float, ...]:
            v = w.flat(name)
            v = v[np.isfinite(v)]
            return tuple(float(np.percentile(v, p)) for p in PERCENTILES) if len(v) else (np.nan,) * 3

        n = len(w.flat("cv_fde"))
        gaps = w.flat("time_gap")
        return cls(n, float(w.flat("cv_ade").mean()), float(w.flat("cv_fde").mean()),
                   float(w.flat("stationary").mean()), pct("speed"), pct("lon_acc"), pct("lat_acc"), pct("jerk"),
                   pct("heading_change"), pct("time_gap"), float(np.isfinite(gaps).mean()) if n else np.nan)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def motion_figures(x: np.ndarray, y: np.ndarray, history: int) -> dict[str, np.ndarray]:
    """Accelerations and jerk (T, F - 2: t0 to the fourth-last step) of target paths x, y (T, W),
    from central differences of the positions at 10 Hz; longitudinal along the velocity,
    lateral across it (positive to the left). The window's last 3 steps are left out: their
    differences would be one-sided."""
    vx, vy = np.gradient(x, DT, axis=1), np.gradient(y, DT, axis=1)
    ax, ay = np.gradient(vx, DT, axis=1), np.gradient(vy, DT, axis=1)
    speed = np.hypot(vx, vy)
    ux, uy = vx / np.maximum(speed, 1e-6), vy / np.maximum(speed, 1e-6)
    lon, lat = ax * ux + ay * uy, -ax * uy + ay * ux
    moving = speed > LEADER_MIN_SPEED  # the direction of a standing vehicle is noise
    lat = np.where(moving, lat, 0.0)
    jerk = np.gradient(lon, DT, axis=1)
    future = slice(history - 1, -3)
    return {"lon_acc": np.abs(lon[:, future]), "lat_acc": np.abs(lat[:, future]), "jerk": np.abs(jerk[:, future])}


def time_gaps(grid: Grid, t0: int, tgt: np.ndarray) -> np.ndarray:
    """Seconds to the leader at t0 (front bumper to rear bumper over the target's speed) of each
    target; NaN without a leader or when the target is slower than LEADER_MIN_SPEED."""
    others = np.flatnonzero(grid.present[:, t0] & grid.is_vehicle)
    px, py, h = grid.x[tgt, t0], grid.y[tgt, t0], grid.heading[tgt, t0]
    dx = grid.x[others, t0][None] - px[:, None]
    dy = grid.y[others, t0][None] - py[:, None]
    ahead = dx * np.cos(h)[:, None] + dy * np.sin(h)[:, None]
    side = -dx * np.sin(h)[:, None] + dy * np.cos(h)[:, None]
    aligned = np.abs(_wrap(grid.heading[others, t0][None] - h[:, None])) < LEADER_HEADING_RAD
    length = np.nan_to_num(grid.length, nan=4.5)
    half = 0.5 * (length[tgt][:, None] + length[others][None])
    ok = (ahead > 0) & (np.abs(side) < LEADER_LATERAL_M) & aligned & (ahead < LEADER_RANGE_M)
    ok &= others[None] != tgt[:, None]
    gap = np.where(ok, ahead - half, np.inf).min(axis=1)
    speed = np.hypot(grid.vx[tgt, t0], grid.vy[tgt, t0])
    return np.where(np.isfinite(gap) & (speed > LEADER_MIN_SPEED), np.maximum(gap, 0.0) / np.maximum(speed, 1e-6),
                    np.nan)


def grid_figures(grid: Grid, cfg: SampleConfig) -> WindowFigures:
    """The figures of every training window's targets in one recording."""
    out = WindowFigures()
    h, f = cfg.history, cfg.future
    t = np.arange(1, f + 1) * DT
    for win in training_windows(grid, cfg):
        tgt, t0 = win.targets, win.t0
        steps = slice(t0 - h + 1, t0 + f + 1)
        x, y = grid.x[tgt, steps], grid.y[tgt, steps]
        cv = np.stack([x[:, h - 1, None] + grid.vx[tgt, t0, None] * t, y[:, h - 1, None] + grid.vy[tgt, t0, None] * t],
                      axis=-1)
        err = np.hypot(cv[..., 0] - x[:, h:], cv[..., 1] - y[:, h:])
        out.cv_ade.append(err.mean(axis=1))
        out.cv_fde.append(err[:, -1])
        out.stationary.append(np.hypot(x - x[:, :1], y - y[:, :1]).max(axis=1) < STATIONARY_M)
        out.speed.append(np.hypot(grid.vx[tgt, t0], grid.vy[tgt, t0]))
        motion = motion_figures(x, y, h)
        for name, v in motion.items():
            getattr(out, name).append(v)
        out.heading_change.append(np.abs(_wrap(grid.heading[tgt, t0 + f] - grid.heading[tgt, t0])))
        out.time_gap.append(time_gaps(grid, t0, tgt))
    return out


def data_figures(data: Path, split: str = "all", cfg: SampleConfig | None = None) -> dict[str, WindowFigures]:
    """Window figures of every staged recording of ``data`` (one split or all), by map type."""
    from pipeline.sampling.sampler import recording_jobs

    cfg = cfg or SampleConfig()
    by_type: dict[str, WindowFigures] = {}
    for job in recording_jobs(Path(data)):
        if split in ("all", job.info.split):
            grid = build_grid(pl.read_parquet(job.tracks, glob=False), job.first_step, job.last_step)
            by_type.setdefault(map_type(job.info.location), WindowFigures()).add(grid_figures(grid, cfg))
    return by_type


def summarize(by_type: dict[str, WindowFigures], groups: Iterable[str] | None = None) -> dict[str, TrafficStats]:
    """TrafficStats per map type present, and "all" over every window."""
    everything = WindowFigures()
    for w in by_type.values():
        everything.add(w)
    out = {k: TrafficStats.of(by_type[k]) for k in (groups or sorted(by_type)) if k in by_type}
    return out | {"all": TrafficStats.of(everything)}
