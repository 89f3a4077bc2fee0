"""Measures that say whether simulated traffic is worth learning from.

Computed from the simulator's own 10 Hz states, so tests and the benchmark report the same
figures: footprint overlaps, positions on drivable lanelets, lateral acceleration, speeding,
turning share, stop-and-go at yield points, and the constant-velocity error at 3 s for turning
versus straight vehicles (the data must need map reasoning).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from pipeline.geometry import box_corners
from pipeline.maps.lanelet_map import LaneletMap
from pipeline.simulate.traffic import AgentLog


@dataclass
class Realism:
    vehicles: int
    max_concurrent: int
    overlapping_pairs: int
    inside_drivable: float
    max_abs_lateral_acc: float
    max_speed: float
    turning_share: float
    stop_and_go: int
    cv_fde_turning: float
    cv_fde_straight: float
    #: m, the least distance between a pedestrian or cyclist and a vehicle footprint (inf: no walkers)
    min_walker_gap: float = float("inf")
    #: s, the longest stretch in which every vehicle on the map (three or more) stands: a gridlock
    longest_gridlock_s: float = 0.0


def measure(logs: list[AgentLog], lmap: LaneletMap) -> Realism:
    cars = [g for g in logs if g.agent_class in ("car", "truck_bus") and len(g.x) >= 2]
    steps = np.concatenate([g.first_step + np.arange(len(g.x)) for g in cars])
    owner = np.concatenate([np.full(len(g.x), i) for i, g in enumerate(cars)])
    x = np.concatenate([g.x for g in cars])
    y = np.concatenate([g.y for g in cars])
    psi = np.concatenate([g.psi for g in cars])
    length = np.array([g.length for g in cars])[owner]
    width = np.array([g.width for g in cars])[owner]
    corners = box_corners(x, y, psi, length, width)
    boxes = shapely.polygons(corners)
    pairs: set[tuple[int, int]] = set()
    order = np.argsort(steps, kind="stable")
    bounds = np.flatnonzero(np.diff(steps[order])) + 1
    max_concurrent = 0
    for idx in np.split(order, bounds):
        max_concurrent = max(max_concurrent, len(idx))
        if len(idx) < 2:
            continue
        tree = shapely.STRtree(boxes[idx])
        a, b = tree.query(boxes[idx], predicate="intersects")
        for i, j in zip(a[a < b], b[a < b], strict=True):
            pairs.add((int(owner[idx[i]]), int(owner[idx[j]])))
    walker_gap = _min_walker_gap(logs, steps, corners)
    area = lmap.drivable_area()
    shapely.prepare(area)
    inside = float(shapely.contains_xy(area, x, y).mean())

    lat, vmax, turning, stop_go = 0.0, 0.0, 0, 0
    fde_turn, fde_straight = [], []
    for g in cars:
        v, h = np.asarray(g.v), np.unwrap(np.asarray(g.psi))
        gx, gy = np.asarray(g.x), np.asarray(g.y)
        vmax = max(vmax, float(v.max()))
        if len(v) > 2:
            lat = max(lat, float(np.abs(v[1:] * np.diff(h) / 0.1).max()))
        turning += abs(h[-1] - h[0]) > np.pi / 4
        moving_after = np.flatnonzero(v > 3.0)
        stopped = np.flatnonzero(v < 0.1)
        stop_go += bool(len(stopped) and len(moving_after) and moving_after[-1] > stopped[0])
        for t0 in range(24, len(v) - 30, 15):
            dx = gx[t0 + 30] - (gx[t0] + 3.0 * v[t0] * np.cos(h[t0]))
            dy = gy[t0 + 30] - (gy[t0] + 3.0 * v[t0] * np.sin(h[t0]))
            change = abs(h[t0 + 30] - h[t0])
            if change > np.radians(30):
                fde_turn.append(np.hypot(dx, dy))
            elif change < np.radians(5):
                fde_straight.append(np.hypot(dx, dy))
    return Realism(
        vehicles=len(cars), max_concurrent=max_concurrent, overlapping_pairs=len(pairs), inside_drivable=inside,
        max_abs_lateral_acc=lat, max_speed=vmax, turning_share=turning / max(1, len(cars)), stop_and_go=stop_go,
        cv_fde_turning=float(np.mean(fde_turn)) if fde_turn else float("nan"),
        cv_fde_straight=float(np.mean(fde_straight)) if fde_straight else float("nan"),
        min_walker_gap=walker_gap, longest_gridlock_s=_longest_gridlock_s(cars, steps),
    )


def _longest_gridlock_s(cars: list[AgentLog], steps: np.ndarray) -> float:
    """Seconds of the longest run of 10 Hz steps at which three or more vehicles are on the map
    and all of them stand (``steps``: the step of every vehicle state, as ``cars`` concatenated)."""
    standing = np.concatenate([np.asarray(g.v) < 0.1 for g in cars])
    present = np.bincount(steps)
    still = np.bincount(steps, weights=standing, minlength=len(present))
    locked = np.concatenate([[False], (present >= 3) & (still == present), [False]])
    edges = np.flatnonzero(np.diff(locked.astype(np.int8)))
    return float((edges[1::2] - edges[::2]).max(initial=0)) / 10.0


#: m between the copies of the map that each step's states are moved to, so that one spatial
#: query finds only pairs of the same step (far more than any map is wide).
STEP_SPACING_M = 1.0e5


def _min_walker_gap(logs: list[AgentLog], steps: np.ndarray, corners: np.ndarray) -> float:
    """The least distance between a walker's position and a vehicle footprint at the same step
    (vehicle footprint ``corners`` (S, 4, 2) at ``steps``, one per vehicle state)."""
    walkers = [g for g in logs if g.agent_class in ("pedestrian", "bicycle") and len(g.x)]
    if not walkers:
        return float("inf")
    w_steps = np.concatenate([g.first_step + np.arange(len(g.x)) for g in walkers])
    w_pts = shapely.points(np.concatenate([g.x for g in walkers]) + w_steps * STEP_SPACING_M,
                           np.concatenate([g.y for g in walkers]))
    shifted = corners.copy()
    shifted[..., 0] += steps[:, None] * STEP_SPACING_M
    boxes = shapely.polygons(shifted)
    walker, box = shapely.STRtree(boxes).query(w_pts, predicate="dwithin", distance=20.0)
    if not len(walker):
        return float("inf")
    return float(shapely.distance(w_pts[walker], boxes[box]).min())
