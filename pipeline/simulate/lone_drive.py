"""The lone drives: one vehicle alone on every route, driven by the traffic's own steering at
the route's speed profile (the fastest driver's). They tell how far a vehicle of a given length
runs outside the drivable lanelets where a curve is tighter than its steering bound allows (a
truck is sent only where it stays on the road), and its pose as it passes each route point.
"""

from __future__ import annotations

from dataclasses import fields
from typing import TYPE_CHECKING

import numpy as np
import shapely

from pipeline import kinematics
from pipeline.config import DT
from pipeline.simulate.driving import DRIVERS, IDM, SoloDrive, Vehicles, clip

if TYPE_CHECKING:
    from pipeline.simulate.traffic import Traffic


def drive_alone(traffic: Traffic, length: float, max_steps: int = 4000) -> SoloDrive:
    """A lone vehicle of ``length`` along every route of ``traffic`` (its own vehicles untouched):
    its worst excursion off the drivable lanelets, where that was, and its poses at the route points."""
    n, start = len(traffic.routes), traffic.offset[:-1]
    solo = Vehicles(**{f.name: np.zeros(n, dtype=getattr(traffic.veh, f.name).dtype) for f in fields(Vehicles)})
    solo.x, solo.y, solo.psi = traffic.rxy[start, 0], traffic.rxy[start, 1], traffic.rhead[start]
    solo.v, solo.route, solo.length = traffic.rspeed[start].copy(), np.arange(n), np.full(n, float(length))
    worst, where = np.zeros(n), np.zeros(n)
    states = [np.stack([solo.s, solo.x, solo.y, solo.psi])]
    for _ in range(max_steps):
        driving = solo.s < traffic.rlen - 1.0
        if not driving.any():
            break
        target = DRIVERS.speed_factor[1] * traffic.rspeed[traffic.index(solo.s, solo.route)]
        acc = clip((target - solo.v) / DT, -IDM.b * 2, DRIVERS.accel[1])
        solo.x, solo.y, solo.psi, solo.v = kinematics.step(solo.x, solo.y, solo.psi, solo.v, acc,
                                                           traffic.steering(solo), solo.length / 2)
        traffic.advance_s(solo)
        states.append(np.stack([solo.s, solo.x, solo.y, solo.psi]))
        out = driving & ~shapely.contains_xy(traffic.drivable, solo.x, solo.y)
        if out.any():
            gone = np.zeros(n)
            gone[out] = shapely.distance(traffic.drivable, shapely.points(solo.x[out], solo.y[out]))
            where = np.where(gone > worst, solo.s, where)
            worst = np.maximum(worst, gone)
    track = np.stack(states)  # (T, 4, R): s, x, y, heading per step and route
    poses = []
    for r, route in enumerate(traffic.routes):
        k = np.searchsorted(track[:, 0, r], route.s).clip(0, len(track) - 1)
        poses.append(track[k, 1:, r])
    return SoloDrive(worst, where, poses)
