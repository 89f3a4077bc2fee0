"""Vectorised microscopic traffic: vehicles on routes, pedestrians on walkways and crosswalks.

Vehicles (10 Hz, the grid of the pipeline) are driven by :mod:`pipeline.kinematics`: a path
controller (curvature feed-forward through the bicycle model's slip angle, plus lateral and
heading feedback, bounded steering) tracks the route centreline; IDM keeps distance to the
vehicle ahead (found through shared lanelets, so merges are handled) and to virtual stop lines
where a vehicle must yield at a conflict zone. Every per-step operation works on arrays of all
active vehicles at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline import kinematics
from pipeline.config import DT
from pipeline.geometry import cumulative_length, resample_at
from pipeline.lanelet_map import LaneletMap
from pipeline.simulate.routes import DS, Conflicts, Route

MAX_STEER = 0.7  # rad (40 degrees)
STOP_MARGIN = 4.5  # m between a yielding vehicle's front and the conflict zone
HORIZON = 50.0  # m: two vehicles decide who goes first when both are this close to their zones
IDM = {"a": 1.5, "b": 2.0, "s0": 2.0, "T": 1.2}
VEHICLE_TYPES = {  # class -> (length range, width range)
    "car": ((4.0, 4.9), (1.75, 1.95)),
    "truck_bus": ((6.0, 8.0), (2.3, 2.5)),
}


@dataclass
class TrafficConfig:
    """Tunables of one simulated recording."""

    arrivals_per_minute: float = 5.0  # per entry lanelet
    truck_share: float = 0.06
    pedestrians_per_minute: float = 4.0
    bicycles_per_minute: float = 1.0
    speed_limit: float = 13.89  # m/s (50 km/h)
    warmup_s: float = 60.0


@dataclass
class AgentLog:
    """What the writer needs of one agent: class, size and its 10 Hz states."""

    agent_class: str
    length: float
    width: float
    first_step: int
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    psi: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)


class Traffic:
    def __init__(self, lmap: LaneletMap, routes: list[Route], conflicts: Conflicts, cfg: TrafficConfig,
                 rng: np.random.Generator) -> None:
        self.routes, self.c, self.cfg, self.rng = routes, conflicts, cfg, rng
        # All route points in one array, so that per-vehicle lookups are single fancy-indexing ops.
        self.offset = np.concatenate([[0], np.cumsum([len(r.s) for r in routes])])
        self.rxy = np.concatenate([r.xy for r in routes])
        self.rhead = np.concatenate([r.heading for r in routes])
        self.rcurv = np.concatenate([r.curvature for r in routes])
        self.rspeed = np.concatenate([r.speed for r in routes])
        self.rlen = np.array([r.length for r in routes])
        self.rlane = np.concatenate([[conflicts.lanelet_index[r.lanelets[k]] for k in r.point_lanelet]
                                     for r in routes])
        self.first_conflict = np.where(np.isfinite(conflicts.enter), conflicts.enter, np.inf).min(axis=1)
        self.first_conflict_wide = np.where(np.isfinite(conflicts.wide_enter), conflicts.wide_enter,
                                            np.inf).min(axis=1)
        entries = sorted({r.lanelets[0] for r in routes})
        self.entry_routes = {e: [i for i, r in enumerate(routes) if r.lanelets[0] == e] for e in entries}
        self.next_arrival = {e: rng.exponential(60.0 / cfg.arrivals_per_minute) for e in entries}
        self.walks = _walk_paths(lmap)
        self.next_walker = rng.exponential(60.0 / max(cfg.pedestrians_per_minute, 1e-9)) if self.walks else np.inf
        self.next_bike = rng.exponential(60.0 / max(cfg.bicycles_per_minute, 1e-9)) if self.walks else np.inf
        n = 0
        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self.psi = np.zeros(n)
        self.v = np.zeros(n)
        self.s = np.zeros(n)
        self.route = np.zeros(n, dtype=np.int64)
        self.length = np.zeros(n)
        self.width = np.zeros(n)
        self.factor = np.zeros(n)
        self.waited = np.zeros(n)
        self.order = np.zeros((0, 0), dtype=np.int8)  # order[i, j] = 1: i goes first at our zone
        self.ids: list[int] = []
        self.logs: dict[int, AgentLog] = {}
        self.walkers: list[dict] = []
        self.step_index = 0
        self._next_id = 0

    # ---------------------------------------------------------------- spawning
    def _spawn_vehicles(self, t: float) -> None:
        for entry, due in list(self.next_arrival.items()):
            if t < due:
                continue
            r = int(self.rng.choice(self.entry_routes[entry]))
            same_entry = np.array([self.routes[k].lanelets[0] == entry for k in self.route], dtype=bool)
            if same_entry.size and (same_entry & (self.s < 14.0)).any():
                continue  # entry blocked: the arrival waits (queues upstream)
            self.next_arrival[entry] = t + self.rng.exponential(60.0 / self.cfg.arrivals_per_minute)
            cls = "truck_bus" if self.rng.random() < self.cfg.truck_share else "car"
            (l0, l1), (w0, w1) = VEHICLE_TYPES[cls]
            length, width = self.rng.uniform(l0, l1), self.rng.uniform(w0, w1)
            k = self.offset[r]
            leader_gap = self._entry_gap(r)
            v0 = min(self.rspeed[k], max(0.0, leader_gap - 4.0) / 2.0)
            self._append(self.rxy[k, 0], self.rxy[k, 1], self.rhead[k], v0, 0.0, r, length, width,
                         self.rng.uniform(0.9, 1.05), cls)

    def _entry_gap(self, r: int) -> float:
        if not len(self.s):
            return np.inf
        gaps = self._rear_distances(np.array([r]), np.array([0.0]))[0]
        return float(np.nanmin(np.where(gaps > 0, gaps, np.nan), initial=np.inf))

    def _append(self, x, y, psi, v, s, r, length, width, factor, cls) -> None:
        self.x = np.append(self.x, x)
        self.y = np.append(self.y, y)
        self.psi = np.append(self.psi, psi)
        self.v = np.append(self.v, v)
        self.s = np.append(self.s, s)
        self.route = np.append(self.route, r)
        self.length = np.append(self.length, length)
        self.width = np.append(self.width, width)
        self.factor = np.append(self.factor, factor)
        self.waited = np.append(self.waited, 0.0)
        self.order = np.pad(self.order, ((0, 1), (0, 1)))
        self.ids.append(self._next_id)
        self.logs[self._next_id] = AgentLog(cls, length, width, self.step_index)
        self._next_id += 1

    # ---------------------------------------------------------------- interaction
    def _index(self, s: np.ndarray, route: np.ndarray) -> np.ndarray:
        """Global route-point index of arc length ``s`` on ``route`` (clamped to the route)."""
        last = self.offset[route + 1] - self.offset[route] - 1
        return self.offset[route] + np.clip((s / DS).astype(np.int64), 0, last)

    def _rear_distances(self, routes: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(len(routes), N): distance along each given route from ``s`` to the rear of every
        active vehicle that occupies one of its lanelets (NaN where none does).

        A vehicle occupies the lanelets under its front and under its rear (plus a margin), so
        one that has just turned off a shared lane still holds back the vehicle behind it.
        """
        st = self.c.lanelet_start
        out = np.full((len(routes), len(self.s)), np.nan)
        half = self.length / 2
        # (probe arc length on the vehicle's own route, offset from the probe to its rear); the
        # probe 8 m ahead of the front makes a merging vehicle a leader before it arrives.
        probes = ((self.s, -half), (self.s - half - 2.0, half + 2.0 - half),
                  (self.s + half, -self.length), (self.s + half + 8.0, -self.length - 8.0))
        for probe, to_rear in probes:
            lane = self.rlane[self._index(probe, self.route)]
            here = st[routes[:, None], lane[None, :]] + (probe - st[self.route, lane] + to_rear)[None, :]
            out = np.fmin(out, here - s[:, None])
        return out

    def _accelerations(self) -> np.ndarray:
        n = len(self.s)
        half = self.length / 2
        along = self._rear_distances(self.route, self.s)
        np.fill_diagonal(along, np.nan)
        ahead = along + half[None, :] > 0.0  # the other's centre is ahead of mine
        gap_lead = np.where(ahead, along - half[:, None], np.inf)
        lead = np.argmin(gap_lead, axis=1)
        g = gap_lead[np.arange(n), lead]
        v_lead = np.where(np.isfinite(g), self.v[lead], 0.0)

        stop = self._yield_stop_gaps(half, queued=g < 10.0)
        use_stop = stop < g
        g = np.where(use_stop, stop, g)
        v_lead = np.where(use_stop, 0.0, v_lead)

        v0 = np.maximum(self.rspeed[self._index(self.s, self.route)] * self.factor, 0.5)
        a, b, s0, headway = IDM["a"], IDM["b"], IDM["s0"], IDM["T"]
        s_star = s0 + np.maximum(0.0, self.v * headway + self.v * (self.v - v_lead) / (2 * np.sqrt(a * b)))
        interaction = np.where(np.isfinite(g), (s_star / np.maximum(g, 0.1)) ** 2, 0.0)
        acc = a * (1 - (self.v / v0) ** 4 - interaction)
        return np.clip(acc, -8.0, a)

    def _yield_stop_gaps(self, half: np.ndarray, queued: np.ndarray) -> np.ndarray:
        """Distance to the stop line of every conflict zone where another vehicle goes first.

        Who goes first is decided once per pair of vehicles, when both come within
        ``HORIZON`` of their zones, and kept until the first has cleared its zone: a vehicle
        that can still stop comfortably gives way to one that cannot; otherwise priority (a
        minor vehicle goes first only if it clears the zone well before the major one
        arrives), else first come first served. A decision never flips back and forth, so
        vehicles never both drive into a zone; if the one going first is itself stuck for
        long outside the zone, the waiting one gets the turn (no deadlock).
        """
        n = len(self.s)
        ri, rj = self.route[:, None], self.route[None, :]
        long_pair = (self.length[:, None] > 5.5) | (self.length[None, :] > 5.5)
        zone = np.where(long_pair, self.c.wide_enter[ri, rj], self.c.enter[ri, rj])
        leave = np.where(long_pair, self.c.wide_leave[ri, rj], self.c.leave[ri, rj])
        prio = self.c.priority[ri, rj]
        s_i, h_i, v_i = self.s[:, None], half[:, None], self.v[:, None]
        d_in = zone - (s_i + h_i)  # my front to my zone entry
        d_out = leave - (s_i - h_i)  # my rear to my zone exit
        valid = np.isfinite(zone) & ~np.eye(n, dtype=bool)
        d_in_t, d_out_t = d_in.T, d_out.T  # the same seen from the other vehicle
        cand = valid & (d_out > 0) & (d_out_t > 0) & (d_in < HORIZON) & (d_in_t < HORIZON)
        # A vehicle standing in a queue takes part when it leads (decisions lapse meanwhile).
        parked = queued & (self.v < 0.1)
        cand &= ~parked[:, None] & ~parked[None, :]
        a = IDM["a"]
        t_arrive = np.maximum(d_in, 0.0) / np.maximum(v_i, 1.0)
        t_clear = (np.sqrt(v_i**2 + 2 * a * np.maximum(d_out, 0.0)) - v_i) / a
        can_stop = d_in > v_i**2 / (2 * 3.0) + 1.0
        t_arrive_t, t_clear_t, can_stop_t = t_arrive.T, t_clear.T, can_stop.T
        first = np.where(prio & ~prio.T, ~(t_clear_t + 2.0 < t_arrive),
                         np.where(prio.T & ~prio, t_clear + 2.0 < t_arrive_t, t_arrive <= t_arrive_t))
        first = np.where(can_stop & ~can_stop_t, False, np.where(~can_stop & can_stop_t, True, first))
        first = np.where(d_in <= 0, True, np.where(d_in_t <= 0, False, first))
        # Inside a junction (past my route's first conflict zone) I go before those outside it.
        first_zone = np.where(self.length > 5.5, self.first_conflict_wide[self.route], self.first_conflict[self.route])
        inside = self.s + half > first_zone
        first = np.where(inside[:, None] & ~inside[None, :], True,
                         np.where(~inside[:, None] & inside[None, :], False, first))
        new = cand & (self.order == 0) & np.triu(np.ones((n, n), dtype=bool), 1)
        decided = np.where(new, np.where(first, 1, -1), 0).astype(np.int8)
        self.order = self.order + decided - decided.T
        # Release pairs whose first vehicle has cleared its zone, or that are no longer relevant.
        done = ((self.order == 1) & (d_out <= 0)) | ((self.order == -1) & (d_out_t <= 0)) | ~valid
        done |= (self.order == -1) & parked[None, :] & (d_in_t > 0)
        done |= done.T
        self.order[done] = 0
        # Deadlock breaker: between two standing vehicles (the first outside its zone), the one
        # that has waited longer goes first. Waiting times order vehicles strictly, so no cycle
        # of vehicles waiting for each other survives.
        key = self.waited + 1e-6 * np.arange(n)
        stuck = (self.order == -1) & (self.waited[:, None] > 3.0) & (self.v[None, :] < 0.1)
        in_zone = (valid & (d_in <= 0) & (d_out > 0)).any(axis=1)
        stuck &= (key[:, None] > key[None, :]) & (d_in_t > 0) & ~in_zone[None, :]
        stuck &= ~(inside[None, :] & ~inside[:, None])  # never hold up one inside for one outside
        stuck &= ~stuck.T
        self.order[stuck] = 1
        self.order[stuck.T] = -1
        # Outside a junction a vehicle gives way at its entry, never half-way through it.
        entry = first_zone[:, None]
        stop_at = np.where(inside[:, None], zone, np.fmin(zone, entry)) - (s_i + h_i)
        must = (self.order == -1) & (d_in > 0)
        gap = np.where(must, stop_at - STOP_MARGIN, np.inf)
        return gap.min(axis=1) if n else np.zeros(0)

    # ---------------------------------------------------------------- motion
    def _steering(self) -> np.ndarray:
        """Steer so that this step's velocity direction (psi + beta) points along the path.

        The slip angle acts within the step, so the target direction is the path heading half a
        step ahead, turned towards the path to remove lateral offset within about a second.
        """
        here = self._index(self.s, self.route)
        ahead = self._index(self.s + 0.5 * self.v * DT, self.route)
        h = self.rhead[here]
        dx, dy = self.x - self.rxy[here, 0], self.y - self.rxy[here, 1]
        lateral = -np.sin(h) * dx + np.cos(h) * dy  # > 0: left of the path
        target = self.rhead[ahead] - np.arctan(lateral / np.maximum(3.0, self.v))
        beta = (target - self.psi + np.pi) % (2 * np.pi) - np.pi
        steer = np.arctan(2.0 * np.tan(np.clip(beta, -1.2, 1.2)))
        return np.clip(steer, -MAX_STEER, MAX_STEER)

    def _advance_s(self) -> None:
        """Project positions back onto the route near the predicted arc length."""
        base = ((self.s + self.v * DT) / DS).astype(np.int64)
        window = np.arange(-6, 10)
        cand = base[:, None] + window[None, :]
        n_pts = (self.offset[self.route + 1] - self.offset[self.route])[:, None]
        cand = np.clip(cand, 0, n_pts - 1)
        pts = self.rxy[self.offset[self.route][:, None] + cand]
        d = np.hypot(pts[..., 0] - self.x[:, None], pts[..., 1] - self.y[:, None])
        best = cand[np.arange(len(cand)), np.argmin(d, axis=1)]
        self.s = np.maximum(self.s, best * DS)

    def step(self) -> None:
        t = self.step_index * DT
        self._spawn_vehicles(t)
        self._spawn_walkers(t)
        if len(self.s):
            acc = self._accelerations()
            steer = self._steering()
            acc = np.maximum(acc, -self.v / DT)  # never reverse
            self.x, self.y, self.psi, self.v = kinematics.step(self.x, self.y, self.psi, self.v, acc, steer,
                                                               self.length / 2)
            self.psi = (self.psi + np.pi) % (2 * np.pi) - np.pi
            self._advance_s()
            stopped = self.v < 0.1
            self.waited = np.where(stopped, self.waited + DT, 0.0)
            for i, vid in enumerate(self.ids):
                log = self.logs[vid]
                log.x.append(float(self.x[i]))
                log.y.append(float(self.y[i]))
                log.psi.append(float(self.psi[i]))
                log.v.append(float(self.v[i]))
            done = self.s >= self.rlen[self.route] - 1.0
            if done.any():
                keep = ~done
                for name in ("x", "y", "psi", "v", "s", "route", "length", "width", "factor", "waited"):
                    setattr(self, name, getattr(self, name)[keep])
                self.order = self.order[np.ix_(keep, keep)]
                self.ids = [vid for vid, k in zip(self.ids, keep, strict=True) if k]
        self._move_walkers()
        self.step_index += 1

    # ---------------------------------------------------------------- pedestrians and bicycles
    def _spawn_walkers(self, t: float) -> None:
        for kind, attr, rate, speed in (("pedestrian", "next_walker", self.cfg.pedestrians_per_minute, (1.0, 1.6)),
                                        ("bicycle", "next_bike", self.cfg.bicycles_per_minute, (3.0, 5.0))):
            if t < getattr(self, attr):
                continue
            setattr(self, attr, t + self.rng.exponential(60.0 / max(rate, 1e-9)))
            path = self.walks[int(self.rng.integers(len(self.walks)))]
            if self.rng.random() < 0.5:
                path = path[::-1]
            length, width = (0.5, 0.5) if kind == "pedestrian" else (1.8, 0.6)
            vid = self._next_id
            self._next_id += 1
            self.logs[vid] = AgentLog(kind, length, width, self.step_index)
            self.walkers.append({"id": vid, "path": path, "cum": cumulative_length(path), "s": 0.0,
                                 "speed": self.rng.uniform(*speed)})

    def _move_walkers(self) -> None:
        alive = []
        for w in self.walkers:
            w["s"] += w["speed"] * DT
            if w["s"] >= w["cum"][-1]:
                continue
            p = resample_at(w["path"], np.array([w["s"], min(w["s"] + 0.5, w["cum"][-1])]))
            log = self.logs[w["id"]]
            log.x.append(float(p[0, 0]))
            log.y.append(float(p[0, 1]))
            log.psi.append(float(np.arctan2(p[1, 1] - p[0, 1], p[1, 0] - p[0, 0] + 1e-12)))
            log.v.append(w["speed"])
            alive.append(w)
        self.walkers = alive


def _walk_paths(lmap: LaneletMap) -> list[np.ndarray]:
    """Centrelines of the map's walkways, crosswalks and bicycle lanes (none: no walkers)."""
    kinds = {"walkway", "crosswalk", "bicycle_lane", "shared_walkway"}
    return [ll.centerline for ll in lmap.lanelets.values()
            if ll.subtype in kinds and len(ll.centerline) >= 2 and cumulative_length(ll.centerline)[-1] > 5.0]

