"""Vectorised microscopic traffic: vehicles on routes, pedestrians on walkways and crosswalks.

Vehicles (10 Hz, the grid of the pipeline) are driven by :mod:`pipeline.kinematics`: a path
controller (curvature feed-forward through the bicycle model's slip angle, plus lateral and
heading feedback, bounded steering) tracks the route centreline; IDM keeps distance to the
vehicle ahead (found through shared lanelets, so merges are handled) and to virtual stop lines
where a vehicle must yield at a conflict zone: between cars by gap acceptance, re-decided every
step. Every per-step operation works on arrays of all active vehicles at once.
"""

from __future__ import annotations

import numpy as np
import shapely

from pipeline import kinematics
from pipeline.config import DT
from pipeline.geometry import box_corners
from pipeline.maps.lanelet_map import LaneletMap
from pipeline.simulate.arrivals import Arrivals
from pipeline.simulate.driving import (
    CLEARANCE_M,
    COMFORT_DECEL,
    CURVE_ANTICIPATION_S,
    GIVE_WAY_RUN_IN_M,
    IDM,
    MAX_STEER,
    OFF_ROAD_TOLERANCE_M,
    STANDING,
    STOP_MARGIN,
    AgentLog,
    Following,
    SoloDrive,
    TrafficConfig,
    Vehicles,
    clip,
)
from pipeline.simulate.junction import Junction
from pipeline.simulate.lone_drive import drive_alone
from pipeline.simulate.routes import DS, LARGEST_TRUCK_M, Conflicts, Route
from pipeline.simulate.walkers import WALKER_AHEAD, WALKER_CLEARANCE_M, WALKER_KERB_M, WALKER_STOP_M, Walkers


class Traffic:
    def __init__(self, lmap: LaneletMap, routes: list[Route], conflicts: Conflicts, cfg: TrafficConfig,
                 rng: np.random.Generator, truck_drive: SoloDrive | None = None) -> None:
        self.routes, self.c, self.cfg, self.rng = routes, conflicts, cfg, rng
        # All route points in one array, so that per-vehicle lookups are single fancy-indexing ops.
        self.offset = np.concatenate([[0], np.cumsum([len(r.s) for r in routes])])
        self.last_point = np.array([len(r.s) - 1 for r in routes], dtype=np.int64)  # (R,) in-route index
        self.rxy = np.concatenate([r.xy for r in routes])
        self.rhead = np.concatenate([r.heading for r in routes])
        self.rcurv = np.concatenate([r.curvature for r in routes])
        self.rspeed = np.concatenate([r.speed for r in routes])
        self.rlen = np.array([r.length for r in routes])
        self.rlane = np.concatenate([[conflicts.lanelet_index[r.lanelets[k]] for k in r.point_lanelet]
                                     for r in routes])
        self.first_conflict = np.where(np.isfinite(conflicts.enter), conflicts.enter, np.inf).min(axis=(1, 2))
        self.first_conflict_wide = np.where(np.isfinite(conflicts.wide_enter), conflicts.wide_enter,
                                            np.inf).min(axis=(1, 2))
        r = len(routes)
        self.merge, self.wide_merge = self._merges(conflicts.leave), self._merges(conflicts.wide_leave)
        # Each pair's zones as (R, R, Z, 2) entry and exit, and priority and merge: one lookup a
        # step for the close zones (and one for the wide ones, where a long vehicle is about).
        self.close_spans = np.stack([conflicts.enter, conflicts.leave], axis=-1)
        self.close_flags = np.stack([conflicts.priority, self.merge], axis=-1)
        self.wide_spans = np.stack([conflicts.wide_enter, conflicts.wide_leave], axis=-1)
        self.wide_flags = np.stack([conflicts.wide_priority, self.wide_merge], axis=-1)
        self.box_in, self.box_out = junction_boxes(conflicts.wide_enter.reshape(r, -1),
                                                   conflicts.wide_leave.reshape(r, -1))
        entries = sorted({r.lanelets[0] for r in routes})
        self.entry_routes = {e: [i for i, r in enumerate(routes) if r.lanelets[0] == e] for e in entries}
        self.arrivals = Arrivals(cfg, rng, self.entry_routes)  # the first arrivals draw here, in the same order
        self.give_way = _give_way_lines(conflicts)
        self.crowd = Walkers(lmap, cfg, rng)  # the walkers' arrivals draw here, in the same order
        self.drivable = lmap.drivable_area()
        shapely.prepare(self.drivable)
        self.veh = Vehicles()
        #: The largest truck alone on each route: where it can drive without running wide of the
        #: lanelets (elsewhere its arrival is a car), and the path its footprint sweeps (given:
        #: driven before on these routes).
        self.truck_drive = self.solo_drive(LARGEST_TRUCK_M[0]) if truck_drive is None else truck_drive
        self.truck_route = self.truck_drive.excursion <= OFF_ROAD_TOLERANCE_M
        self.junction = Junction(self)
        self.logs: dict[int, AgentLog] = {}
        self.step_index = 0
        self._next_id = 0

    def _merges(self, leave: np.ndarray) -> np.ndarray:
        """(R, R, Z) whether route a, just past its zone with route b (``leave``: its exits),
        drives on a lanelet of b: a merge, after which the two follow each other."""
        r = len(self.routes)
        a = np.broadcast_to(np.arange(r)[:, None, None], leave.shape)
        b = np.broadcast_to(np.arange(r)[None, :, None], leave.shape)
        past = self.index(np.nan_to_num(leave, nan=0.0) + 1.0, a)
        return np.isfinite(leave) & np.isfinite(self.c.lanelet_start[b, self.rlane[past]])

    def new_agent(self, cls: str, length: float, width: float) -> int:
        """A fresh agent id, with its (empty) log."""
        vid = self._next_id
        self._next_id += 1
        self.logs[vid] = AgentLog(cls, length, width, self.step_index)
        return vid

    # ---------------------------------------------------------------- interaction
    def index(self, s: np.ndarray, route: np.ndarray) -> np.ndarray:
        """Global route-point index of arc length ``s`` on ``route`` (clamped to the route)."""
        return self.offset[route] + clip((s / DS).astype(np.int64), 0, self.last_point[route])

    def rear_distances(self, routes: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(len(routes), N) twice: distance along each given route from ``s`` to the rear of
        every active vehicle whose body occupies one of its lanelets, and of every vehicle about
        to merge onto one of them (NaN where none does; the leader is the nearer of the two).

        A vehicle's body occupies the lanelets under its front and under its rear (plus a
        margin), so one that has just turned off a shared lane still holds back the vehicle
        behind it; the lanelet 8 m ahead of its front makes a merging vehicle a leader before
        it arrives.
        """
        veh = self.veh
        st = self.c.lanelet_start
        half = veh.length / 2

        def rear_from(probe: np.ndarray, to_rear: np.ndarray) -> np.ndarray:
            """The rears as seen from the lanelet under ``probe`` (arc length on each vehicle's
            own route; ``to_rear``: from the probe to its rear)."""
            lane = self.rlane[self.index(probe, veh.route)]
            return st[routes[:, None], lane[None, :]] + (probe - st[veh.route, lane] + to_rear)[None, :] - s[:, None]

        body = np.fmin(np.fmin(rear_from(veh.s, -half), rear_from(veh.s - half - 2.0, half + 2.0 - half)),
                       rear_from(veh.s + half, -veh.length))
        return body, rear_from(veh.s + half + 8.0, -veh.length - 8.0)

    def _accelerations(self) -> np.ndarray:
        veh = self.veh
        n = len(veh.s)
        half = veh.length / 2
        body, merging = self.rear_distances(veh.route, veh.s)
        along = np.fmin(body, merging)
        np.fill_diagonal(along, np.nan)
        ahead = along + half[None, :] > 0.0  # the other's centre is ahead of mine
        gap_lead = np.where(ahead, along - half[:, None], np.inf)
        lead = np.argmin(gap_lead, axis=1)
        g = gap_lead[np.arange(n), lead]
        v_lead = np.where(np.isfinite(g), veh.v[lead], 0.0)
        # i follows j: j is i's leader by its body on i's lanelets (not only about to merge).
        rows = np.arange(n)
        follows = np.zeros((n, n), dtype=bool)
        follows[rows, lead] = np.isfinite(g) & (body[rows, lead] == along[rows, lead])
        np.fill_diagonal(body, np.nan)
        following = Following(ahead & np.isfinite(along), follows, body)

        stop = np.fmin(self.junction.yield_stop_gaps(half, g < 10.0, following),
                       self.junction.box_stop_gaps(half, g, v_lead))
        if self.crowd.walkers:  # yield to a walker in my path (on a crosswalk: walkways are off my path)
            here = np.array([w.xy for w in self.crowd.walkers])
            stop = np.fmin(stop, self.path_distances(half, here).min(axis=1) - WALKER_STOP_M)
        use_stop = stop < g
        g = np.where(use_stop, stop, g)
        v_lead = np.where(use_stop, 0.0, v_lead)

        # The desired speed is the profile's here or CURVE_ANTICIPATION_S ahead, whichever is
        # lower: IDM lags behind a falling desired speed, and a driver slows before a curve.
        ahead = self.index(veh.s + CURVE_ANTICIPATION_S * veh.v, veh.route)
        profile = np.fmin(self.rspeed[self.index(veh.s, veh.route)], self.rspeed[ahead])
        v0 = np.maximum(profile * veh.speed_factor, 0.5)
        # A minor approach slows towards its give-way line, then goes on (a rolling stop). The
        # desired speed reaches the give-way speed GIVE_WAY_RUN_IN_M early: IDM lags behind a
        # falling desired speed.
        to_line = self.give_way[veh.route] - STOP_MARGIN - (veh.s + half)
        with np.errstate(invalid="ignore"):
            taper = np.sqrt(veh.give_way_speed**2 + 2 * IDM.b * np.maximum(to_line - GIVE_WAY_RUN_IN_M, 0.0))
            v0 = np.where(to_line > 0, np.fmin(v0, taper), v0)
        a, b, s0, headway = veh.accel, IDM.b, IDM.s0, veh.headway
        s_star = s0 + np.maximum(0.0, veh.v * headway + veh.v * (veh.v - v_lead) / (2 * np.sqrt(a * b)))
        interaction = np.where(np.isfinite(g), (s_star / np.maximum(g, 0.1)) ** 2, 0.0)
        acc = a * (1 - (veh.v / v0) ** 4 - interaction)
        return clip(acc, -8.0, a)

    def path_distances(self, half: np.ndarray, points: np.ndarray,
                       clearance: float | np.ndarray = WALKER_CLEARANCE_M) -> np.ndarray:
        """(N, M): distance from each vehicle's front along its path (up to WALKER_LOOKAHEAD_M)
        to where the path comes within ``clearance`` (a float, or (M,): one per point) of its
        side of each point (M, 2); inf where it does not."""
        veh = self.veh
        ahead = WALKER_AHEAD
        probe = self.index((veh.s + half)[:, None] + ahead[None, :], veh.route[:, None])  # (N, K)
        diff = self.rxy[probe][:, :, None, :] - points[None, None, :, :]  # (N, K, M, 2)
        # On a curve the body's corners swing out of the path's band by about half-length^2 *
        # curvature / 2 (0.6 m for a car on a 5 m radius).
        room = (veh.width / 2)[:, None] + clearance  # (N, 1) or (N, M)
        reach = room[:, None, :] + 0.5 * (half**2)[:, None, None] * np.abs(self.rcurv[probe])[:, :, None]
        hit = np.einsum("nkmd,nkmd->nkm", diff, diff) < reach**2
        return np.where(hit, ahead[None, :, None], np.inf).min(axis=1)


    # ---------------------------------------------------------------- what walkers see
    def stopping_m(self) -> np.ndarray:
        """(N,) how far ahead of its front a vehicle needs a walker's path clear: its comfortable
        stopping distance, the room it keeps, and 1 m."""
        return self.veh.v**2 / (2 * COMFORT_DECEL) + WALKER_STOP_M + 1.0

    def beside(self, points: np.ndarray) -> np.ndarray:
        """(N, M) whether each point (M, 2) is within WALKER_KERB_M of a vehicle's side: its
        distance to the vehicle's centre line, rear to front."""
        return self.side_distances(points) < (self.veh.width / 2 + WALKER_KERB_M)[:, None]

    def side_distances(self, points: np.ndarray) -> np.ndarray:
        """(N, M) distance from each point (M, 2) to each vehicle's centre line, rear to front."""
        veh = self.veh
        half = veh.length / 2
        ux, uy = np.cos(veh.psi), np.sin(veh.psi)
        dx, dy = points[None, :, 0] - veh.x[:, None], points[None, :, 1] - veh.y[:, None]  # (N, M)
        along = clip(dx * ux[:, None] + dy * uy[:, None], -half[:, None], half[:, None])
        return np.hypot(dx - along * ux[:, None], dy - along * uy[:, None])

    # ---------------------------------------------------------------- motion
    def _would_intrude(self, acc: np.ndarray, steer: np.ndarray) -> np.ndarray:
        """Vehicles that must stop now, or their body would come within CLEARANCE_M of another's.

        The last line of safety, under every yield rule: whatever the junction logic decided, no
        vehicle drives into a gap shorter than both bodies plus the clearance. A step moves a
        vehicle at the speed it has (explicit Euler), so braking now shows two steps on: each
        vehicle's pose two steps ahead under this step's plan is checked against the others'.
        Of a pair whose gap would shrink below the clearance, one stops where that keeps the gap
        (the one whose front is nearer the other's body first), else both; a pair already
        touching is left to part.
        """
        veh = self.veh
        n = len(veh)
        if n < 2:
            return np.zeros(n, dtype=bool)
        half = veh.length / 2
        one = kinematics.step(veh.x, veh.y, veh.psi, veh.v, acc, steer, half)  # the same if it stops now
        x, y, psi, _ = kinematics.step(*one, np.zeros(n), steer, half)
        reach = np.hypot(veh.length, veh.width) / 2 + CLEARANCE_M
        d = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
        i, j = np.nonzero(np.triu(d < reach[:, None] + reach[None], 1))
        stop = np.zeros(n, dtype=bool)
        if not len(i):
            return stop
        two = shapely.polygons(box_corners(x, y, psi, veh.length, veh.width))
        held = shapely.polygons(box_corners(one[0], one[1], one[2], veh.length, veh.width))  # stopped now
        now = shapely.polygons(box_corners(veh.x, veh.y, veh.psi, veh.length, veh.width))
        gap_two, gap_now = shapely.distance(two[i], two[j]), shapely.distance(now[i], now[j])
        close = (gap_two < CLEARANCE_M) & (gap_two < gap_now) & (gap_now > 0)
        for a, b, gap in zip(i[close].tolist(), j[close].tolist(), gap_now[close].tolist(), strict=True):
            fronts = shapely.points([x[a] + half[a] * np.cos(psi[a]), x[b] + half[b] * np.cos(psi[b])],
                                    [y[a] + half[a] * np.sin(psi[a]), y[b] + half[b] * np.sin(psi[b])])
            first = (a, b) if shapely.distance(fronts[0], two[b]) <= shapely.distance(fronts[1], two[a]) else (b, a)
            for stopper, other in (first, first[::-1]):
                if shapely.distance(held[stopper], two[other]) >= min(CLEARANCE_M, gap):  # enough alone
                    stop[stopper] = True
                    break
            else:
                stop[a] = stop[b] = True
        return stop

    def steering(self, veh: Vehicles) -> np.ndarray:
        """Steer ``veh`` so that this step's velocity direction (psi + beta) points along the path.

        The slip angle acts within the step, so the target direction is the path heading half a
        step ahead, turned towards the path to remove lateral offset within about a second.
        """
        here = self.index(veh.s, veh.route)
        ahead = self.index(veh.s + 0.5 * veh.v * DT, veh.route)
        h = self.rhead[here]
        dx, dy = veh.x - self.rxy[here, 0], veh.y - self.rxy[here, 1]
        lateral = -np.sin(h) * dx + np.cos(h) * dy  # > 0: left of the path
        target = self.rhead[ahead] - np.arctan(lateral / np.maximum(3.0, veh.v))
        beta = (target - veh.psi + np.pi) % (2 * np.pi) - np.pi
        steer = np.arctan(2.0 * np.tan(clip(beta, -1.2, 1.2)))
        return clip(steer, -MAX_STEER, MAX_STEER)

    def advance_s(self, veh: Vehicles) -> None:
        """Project ``veh``'s positions back onto their routes near the predicted arc length."""
        base = ((veh.s + veh.v * DT) / DS).astype(np.int64)
        window = np.arange(-6, 10)
        cand = base[:, None] + window[None, :]
        cand = clip(cand, 0, self.last_point[veh.route][:, None])
        pts = self.rxy[self.offset[veh.route][:, None] + cand]
        d = np.hypot(pts[..., 0] - veh.x[:, None], pts[..., 1] - veh.y[:, None])
        best = cand[np.arange(len(cand)), np.argmin(d, axis=1)]
        veh.s = np.maximum(veh.s, best * DS)

    def solo_drive(self, length: float, max_steps: int = 4000) -> SoloDrive:
        """A lone vehicle of ``length`` on every route, driven by this traffic's steering
        (:func:`pipeline.simulate.lone_drive.drive_alone`)."""
        return drive_alone(self, length, max_steps)

    def step(self) -> None:
        t = self.step_index * DT
        self.arrivals.spawn(t, self)
        self.crowd.spawn(t, self)
        veh = self.veh
        if len(veh):
            acc = self._accelerations()
            steer = self.steering(veh)
            acc = np.maximum(acc, -veh.v / DT)  # never reverse
            acc = np.where(self._would_intrude(acc, steer), -veh.v / DT, acc)
            veh.x, veh.y, veh.psi, veh.v = kinematics.step(veh.x, veh.y, veh.psi, veh.v, acc, steer, veh.length / 2)
            veh.psi = (veh.psi + np.pi) % (2 * np.pi) - np.pi
            self.advance_s(veh)
            veh.waited = np.where(veh.v < STANDING, veh.waited + DT, 0.0)
            # A vehicle at the end of its route leaves before this state is logged: at speed a
            # step takes it up to 1.4 m on, past the end of the last lanelet.
            done = veh.s >= self.rlen[veh.route] - 1.0
            on = ~done
            logs = self.logs
            for vid, x, y, psi, v in zip(veh.ids[on].tolist(), veh.x[on].tolist(), veh.y[on].tolist(),
                                         veh.psi[on].tolist(), veh.v[on].tolist(), strict=True):
                log = logs[vid]
                log.x.append(x)
                log.y.append(y)
                log.psi.append(psi)
                log.v.append(v)
            if done.any():
                veh.keep(~done)
                self.junction.keep(~done)
        self.crowd.move(self)
        self.step_index += 1

def junction_boxes(enter: np.ndarray, leave: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each route's conflict zones (R, K) (against every route and contact, in its own arc
    length; NaN: none) merged where they overlap into boxes: (R, B) entries and exits, in order
    along the route, padded with inf."""
    boxes = []
    for r in range(len(enter)):
        have = np.isfinite(enter[r]) & np.isfinite(leave[r])
        merged: list[list[float]] = []
        for a, b in sorted(zip(enter[r, have].tolist(), leave[r, have].tolist(), strict=True)):
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        boxes.append(merged)
    width = max((len(b) for b in boxes), default=0) or 1
    box_in, box_out = np.full((len(boxes), width), np.inf), np.full((len(boxes), width), np.inf)
    for r, merged in enumerate(boxes):
        for k, (a, b) in enumerate(merged):
            box_in[r, k], box_out[r, k] = a, b
    return box_in, box_out


def _give_way_lines(c: Conflicts) -> np.ndarray:
    """(R,) where each route's first zone lies at which another route has priority over it (its
    give-way line, in its arc length); inf on a route that never has to give way."""
    yields = c.priority.transpose(1, 0, 2) & np.isfinite(c.enter)  # [r, b, k]: b has priority over r
    return np.where(yields, c.enter, np.inf).min(axis=(1, 2))
