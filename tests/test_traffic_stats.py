"""The traffic figures (pipeline.views.traffic_stats) on made-up motion with known answers,
and on the real shared INTERACTION recordings against the data README's reference figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.config import DT, SampleConfig
from pipeline.sampling.windows import Grid
from pipeline.views.traffic_stats import data_figures, grid_figures, map_type, motion_figures, summarize, time_gaps

CFG = SampleConfig()


def _grid(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: float = 4.0) -> Grid:
    """Agents (A, S) on a grid, velocities from the positions (central differences)."""
    a, s = x.shape
    return Grid(0, np.arange(a), np.array(["car"] * a), np.ones(a, bool), np.full(a, length), np.full(a, 1.8),
                np.ones((a, s), bool), x, y, heading, np.gradient(x, DT, axis=1), np.gradient(y, DT, axis=1))


def test_constant_speed_leader_and_follower() -> None:
    """Two cars at 10 m/s, 24 m apart on a straight road: cv is exact, no acceleration, jerk or
    heading change, nothing stationary, and the follower's time gap is (24 - 4) / 10 s."""
    t = np.arange(CFG.window) * DT
    x = np.stack([24.0 + 10.0 * t, 10.0 * t])
    grid = _grid(x, np.zeros_like(x), np.zeros_like(x))
    w = grid_figures(grid, CFG)
    assert len(w.flat("cv_fde")) == 2 and w.flat("cv_fde").max() < 1e-9
    assert w.flat("lat_acc").max() < 1e-9 and w.flat("lon_acc").max() < 1e-6 and w.flat("jerk").max() < 1e-4
    assert not w.flat("stationary").any() and w.flat("heading_change").max() == 0.0
    gaps = w.flat("time_gap")
    assert np.isnan(gaps[0]) and gaps[1] == pytest.approx(2.0)
    # Side by side (3 m apart) or facing each other, neither leads.
    assert np.isnan(time_gaps(_grid(x[[1, 1]], np.stack([np.zeros_like(t), np.full_like(t, 3.0)]),
                                    np.zeros_like(x)), 24, np.array([0, 1]))).all()
    assert np.isnan(time_gaps(_grid(x, np.zeros_like(x), np.stack([np.full_like(t, np.pi), np.zeros_like(t)])),
                              24, np.array([1]))).all()


def test_circle_has_its_lateral_acceleration_and_heading_change() -> None:
    """8 m/s on a 20 m circle to the left: lateral acceleration v^2 / R, none longitudinal, and
    the heading turns by v t / R over the 3 s future; constant velocity misses by the chord."""
    v, r = 8.0, 20.0
    t = np.arange(CFG.window) * DT
    theta = v * t / r
    x, y = r * np.sin(theta)[None], r * (1 - np.cos(theta))[None]
    motion = motion_figures(x, y, CFG.history)
    assert motion["lat_acc"].shape == (1, CFG.future - 2)
    np.testing.assert_allclose(motion["lat_acc"], v * v / r, rtol=2e-3)
    assert motion["lon_acc"].max() < 1e-2
    w = grid_figures(_grid(x, y, theta[None]), CFG)
    assert w.flat("heading_change")[0] == pytest.approx(v * CFG.future * DT / r)
    assert w.flat("cv_fde")[0] > 5.0


def test_a_car_waiting_is_stationary_and_map_types_come_from_names() -> None:
    x = np.full((1, CFG.window), 5.0) + np.linspace(0, 0.4, CFG.window)
    w = grid_figures(_grid(x, np.zeros_like(x), np.zeros_like(x)), CFG)
    assert w.flat("stationary").tolist() == [True] and np.isnan(w.flat("time_gap")).all()
    assert [map_type(n) for n in ("DR_USA_Roundabout_FT", "DR_CHN_Merging_ZS", "DR_USA_Intersection_EP0",
                                  "02_frankenburg", "05_intersection", "06_roundabout", "07_merge", "elsewhere")] == [
        "roundabout", "merge", "intersection", "intersection", "intersection", "roundabout", "merge", "other"]


def test_real_val_windows_give_the_reference_constant_velocity(staged_interaction: Path) -> None:
    """The same windows as `sample` (36,443 val targets) and the data README's constant-velocity
    figures on them (ADE 1.342 m, FDE 3.680 m), intersections and roundabouts apart."""
    stats = summarize(data_figures(staged_interaction, "val"))
    assert set(stats) == {"intersection", "roundabout", "all"}
    assert stats["all"].targets == 36_443
    assert stats["intersection"].targets + stats["roundabout"].targets == 36_443
    assert round(stats["all"].cv_ade, 3) == 1.342 and round(stats["all"].cv_fde, 3) == 3.680
    assert stats["roundabout"].cv_fde > stats["intersection"].cv_fde
