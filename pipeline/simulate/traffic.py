"""Vectorised microscopic traffic: vehicles on routes, pedestrians on walkways and crosswalks.

Vehicles (10 Hz, the grid of the pipeline) are driven by :mod:`pipeline.kinematics`: a path
controller (curvature feed-forward through the bicycle model's slip angle, plus lateral and
heading feedback, bounded steering) tracks the route centreline; IDM keeps distance to the
vehicle ahead (found through shared lanelets, so merges are handled) and to virtual stop lines
where a vehicle must yield at a conflict zone: between cars by gap acceptance, re-decided every
step. Every per-step operation works on arrays of all active vehicles at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import shapely

from pipeline import kinematics
from pipeline.config import DT
from pipeline.geometry import box_corners
from pipeline.maps.lanelet_map import LaneletMap
from pipeline.simulate.routes import DS, LARGEST_CAR_M, LARGEST_TRUCK_M, Conflicts, Route
from pipeline.simulate.walkers import WALKER_AHEAD, WALKER_CLEARANCE_M, WALKER_KERB_M, WALKER_STOP_M, Walkers

MAX_STEER = 0.7  # rad (40 degrees)
STOP_MARGIN = 4.5  # m between a yielding vehicle's front and the conflict zone
#: m: a pair with a long vehicle decides who goes first when both are this close to their zones
#: (and keeps it); the farthest a car looks ahead for gap acceptance.
HORIZON = 50.0
#: s of travel (plus the stopping distance, at least DECIDE_MIN_M) within which a vehicle looks
#: at another's arrival at their zone.
DECIDE_S = 4.0
DECIDE_MIN_M = 15.0
#: m/s^2: a vehicle that would need more than this to stop before its zone goes on.
HARD_DECEL = 6.0
#: s by which a vehicle without the right of way must have cleared a zone before the other arrives.
GAP_MARGIN_S = 1.0
#: Vehicles longer than this sweep the wide conflict zones (trucks and buses swing out in turns).
LONG_VEHICLE_M = 5.5
#: s of travel ahead at which a driver already keeps to the speed profile (slows before a curve).
CURVE_ANTICIPATION_S = 1.0
#: An arrival waits while a vehicle of its entry lanelet is still within this of the entry.
ENTRY_CLEARANCE_M = 14.0
#: m: nor while any vehicle's centre is this close to the entry point (two of the largest
#: footprints, 8.4 m across together, cannot touch).
SPAWN_CLEARANCE_M = 9.0
#: m a lone vehicle's centre may get outside the drivable lanelets on a route it is sent on (a
#: curve too tight for the vehicle takes it metres out; 0.15-0.23 m on a few real inD routes).
OFF_ROAD_TOLERANCE_M = 0.05
#: Deceleration (m/s^2) a vehicle still counts as a comfortable stop before its zone.
COMFORT_DECEL = 3.0
#: Seconds standing still after which a vehicle that must wait may take its turn (deadlock breaker).
PATIENCE_S = 3.0
#: Seconds by which a vehicle must clear a zone before another arrives to go first against priority.
CLEAR_MARGIN_S = 2.0
#: Below this speed (m/s) a vehicle counts as standing.
STANDING = 0.1
#: m before its give-way line by which a minor approach's desired speed is down to its give-way speed.
GIVE_WAY_RUN_IN_M = 4.0
#: A vehicle enters a junction box only if its leader is faster than this (m/s) or leaves it
#: room past the box's exit (don't block the box).
BOX_LEADER_SPEED = 3.0


#: The decisions of Traffic.order and Traffic.gap_order: [i, j] > 0: i goes first, < 0: j does, 0:
#: undecided; the size says how firm. DECIDED: a decision that the next step may change (order:
#: any but a final turn; gap_order: i was let go before j last step). FINAL: a final turn (order:
#: of :meth:`Traffic._turn_round` and the cycle breakers, kept until released; gap_order: the
#: cycle breaker's turn, lapsing once either is committed). LET_PAST: i let past j, which stands
#: in their zone (until released).
DECIDED, FINAL, LET_PAST = 1, 2, 3


def _wait_key(waited: np.ndarray) -> np.ndarray:
    """(N,) the cycle breakers' order: who has waited longest, ties going to the later arrival."""
    return waited + 1e-6 * np.arange(len(waited))


def _first_of_each_cycle(reach: np.ndarray, can: np.ndarray, key: np.ndarray) -> np.ndarray:
    """(N,) the vehicle that goes first in each cycle of waits (``reach`` (N, N): i's waits lead to
    j; i and j share a cycle where both lead to the other): of those that ``can``, the highest key."""
    best = np.where(reach & reach.T & can[None, :], key[None, :], -np.inf).max(axis=1)
    return can & (key >= best)


def _decide_pairs(order: np.ndarray, first: np.ndarray, firmness: int) -> None:
    """Record in ``order`` that each (i, j) of ``first`` (N, N) has i go first, as firm as
    ``firmness`` (its negation: j goes first), and the mirror decision of (j, i)."""
    order[first] = firmness
    order[first.T] = -firmness


#: m, the least room kept between two vehicle bodies (Traffic._would_intrude).
CLEARANCE_M = 0.05
#: m, fronts this much equally near each other's bodies meet head on: both stop.
HEAD_ON_M = 0.1


def _clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """``np.clip``'s result without its per-call overhead (~10 us, which a step pays ~12 times)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class DriverRanges:
    """Drivers differ (uniform ranges, drawn per vehicle at its arrival): real traffic mixes
    calm and brisk drivers, and a model that learns one driver learns an easy problem."""

    speed_factor: tuple[float, float] = (0.85, 1.1)  # desired speed / the route's speed profile
    headway: tuple[float, float] = (0.9, 2.0)  # s, IDM's desired time gap
    accel: tuple[float, float] = (1.0, 2.2)  # m/s^2, IDM's maximum acceleration
    #: m/s at the give-way line of a minor approach, whether or not anything comes: drivers
    #: slow down to look (a rolling stop), the slowest nearly stop.
    give_way_speed: tuple[float, float] = (0.8, 4.0)


DRIVERS = DriverRanges()


@dataclass(frozen=True)
class IDMParams:
    """The intelligent driver model's parameters common to all drivers (the rest: DriverRanges)."""

    b: float = 2.0  # m/s^2, comfortable deceleration
    s0: float = 2.0  # m, standstill gap


IDM = IDMParams()
VEHICLE_TYPES = {  # class -> (length range, width range)
    "car": ((4.0, LARGEST_CAR_M[0]), (1.75, LARGEST_CAR_M[1])),
    "truck_bus": ((6.0, LARGEST_TRUCK_M[0]), (2.3, LARGEST_TRUCK_M[1])),
}


@dataclass(frozen=True)
class TrafficConfig:
    """Tunables of one simulated recording."""

    arrivals_per_minute: float = 5.0  # per entry lanelet
    truck_share: float = 0.06
    pedestrians_per_minute: float = 4.0
    bicycles_per_minute: float = 1.0
    speed_limit: float = 13.89  # m/s (50 km/h)
    warmup_s: float = 60.0
    #: Share of arrivals that follow the one before within ``burst_gap_s`` (platoons released
    #: by an upstream signal or a slow leader); the mean rate stays ``arrivals_per_minute``.
    burst_share: float = 0.3
    burst_gap_s: tuple[float, float] = (1.5, 3.5)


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


@dataclass(frozen=True)
class SoloDrive:
    """A lone vehicle on every route (``Traffic.solo_drive``)."""

    excursion: np.ndarray  # (R,) m, the farthest it got outside the drivable lanelets (0: never)
    where: np.ndarray  # (R,) arc length at which it was farthest out
    poses: list[np.ndarray]  # per route (M, 3): x, y, heading as it passed each route point

    def subset(self, keep: np.ndarray) -> SoloDrive:
        """The drive on the routes ``keep`` (indices, in order): each route's lone vehicle
        drives alone, so this is what ``solo_drive`` gives on those routes."""
        return SoloDrive(self.excursion[keep], self.where[keep], [self.poses[k] for k in keep])


@dataclass
class Vehicles:
    """The active vehicles as parallel arrays, one entry per vehicle (struct of arrays): every
    per-step operation of :class:`Traffic` works on all of them at once."""

    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    psi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    v: np.ndarray = field(default_factory=lambda: np.zeros(0))
    s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # arc length along its route
    route: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    length: np.ndarray = field(default_factory=lambda: np.zeros(0))
    width: np.ndarray = field(default_factory=lambda: np.zeros(0))
    speed_factor: np.ndarray = field(default_factory=lambda: np.zeros(0))  # desired speed / route speed
    headway: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s, desired time gap
    accel: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m/s^2, maximum acceleration
    give_way_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m/s at a give-way line
    waited: np.ndarray = field(default_factory=lambda: np.zeros(0))  # seconds standing still
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # agent id of its log

    def __len__(self) -> int:
        return len(self.s)

    def append(self, **one: float) -> None:
        """Add one vehicle (every field, a scalar each)."""
        for f in fields(self):
            setattr(self, f.name, np.append(getattr(self, f.name), one[f.name]).astype(getattr(self, f.name).dtype))

    def keep(self, mask: np.ndarray) -> None:
        """Drop the vehicles where ``mask`` (N,) is False."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name)[mask])


@dataclass(frozen=True)
class _Pairs:
    """(N, N) arrays over the active vehicle pairs (i, j) at their next shared conflict zone,
    seen from i (the transpose: seen from j), and (N,) ones per vehicle."""

    zone: np.ndarray  # i's zone entry, arc length on its route (NaN: no zone left)
    prio: np.ndarray  # i has priority over j there
    d_in: np.ndarray  # i's front to its zone entry
    d_out: np.ndarray  # i's rear to its zone exit
    valid: np.ndarray  # the pair has a zone left (i != j)
    long: np.ndarray  # one of the two is a long vehicle (wide zones, kept decisions)
    t_arrive: np.ndarray  # s until i reaches the zone at its speed
    t_clear: np.ndarray  # s until i has cleared the zone, accelerating from its speed
    t_ahead: np.ndarray  # ... or, where i merges onto j's lanelets, until its front has left it
    t_start: np.ndarray  # s until i would reach the zone accelerating from a standstill
    t_go: np.ndarray  # s until i would reach the zone accelerating from its speed
    merge: np.ndarray  # i drives on j's lanelets past the zone (the two then follow each other)
    t_exit: np.ndarray  # s until i's front reaches the zone's exit (at its speed, or from a standstill)
    can_stop: np.ndarray  # i can still stop comfortably before the zone
    parked: np.ndarray  # (N,) standing in a queue
    first_zone: np.ndarray  # (N,) arc length of the first zone on i's route (its junction entry)
    inside: np.ndarray  # (N,) i is past its first zone (inside the junction)


@dataclass(frozen=True)
class _Following:
    """(N, N) car following among the active vehicles, from :meth:`Traffic._accelerations`."""

    behind: np.ndarray  # i is behind j on i's lanelets (j's centre ahead of i's)
    follows: np.ndarray  # j is i's leader by its body on i's lanelets (not only about to merge)
    rear: np.ndarray  # along i's route from i's centre to j's rear, j's body on i's lanelets (else NaN)


def _chains(links: np.ndarray) -> np.ndarray:
    """(N, N) bool: a chain of ``links`` (N, N) leads from i to j (of one link or more)."""
    reach = links.astype(np.float32)
    for _ in range(max(1, int(np.ceil(np.log2(max(len(reach), 2)))))):
        reach = np.minimum(reach + reach @ reach, 1.0)
    return reach > 0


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
        self.next_arrival = {e: self._arrival_gap() for e in entries}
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
        #: order[i, j]: who goes first at i's and j's zone (DECIDED, FINAL, LET_PAST for a pair
        #: with a long vehicle): final turns are :meth:`_turn_round`'s (deadlock breaker, inside
        #: over outside, car following) and the cycle breakers'.
        self.order = np.zeros((0, 0), dtype=np.int8)
        #: Gap acceptance's memory between cars (:meth:`_gap_waits`): gap_order[i, j] DECIDED: i
        #: was let go before j last step (-DECIDED: i waited for j), FINAL: the cycle breaker's
        #: turn, LET_PAST: i let past j, which stands in their zone.
        self.gap_order = np.zeros((0, 0), dtype=np.int8)
        self.logs: dict[int, AgentLog] = {}
        self.step_index = 0
        self._next_id = 0

    def _merges(self, leave: np.ndarray) -> np.ndarray:
        """(R, R, Z) whether route a, just past its zone with route b (``leave``: its exits),
        drives on a lanelet of b: a merge, after which the two follow each other."""
        r = len(self.routes)
        a = np.broadcast_to(np.arange(r)[:, None, None], leave.shape)
        b = np.broadcast_to(np.arange(r)[None, :, None], leave.shape)
        past = self._index(np.nan_to_num(leave, nan=0.0) + 1.0, a)
        return np.isfinite(leave) & np.isfinite(self.c.lanelet_start[b, self.rlane[past]])

    # ---------------------------------------------------------------- spawning
    def _spawn_vehicles(self, t: float) -> None:
        veh = self.veh
        for entry, due in list(self.next_arrival.items()):
            if t < due:
                continue
            r = int(self.rng.choice(self.entry_routes[entry]))
            same_entry = np.array([self.routes[k].lanelets[0] == entry for k in veh.route], dtype=bool)
            if same_entry.size and (same_entry & (veh.s < ENTRY_CLEARANCE_M)).any():
                continue  # entry blocked: the arrival waits (queues upstream)
            start = self.rxy[self.offset[r]]
            if (np.hypot(veh.x - start[0], veh.y - start[1]) < SPAWN_CLEARANCE_M).any():
                continue  # a vehicle of another route passes the entry point: the arrival waits too
            k = self.offset[r]
            v0 = min(self.rspeed[k], max(0.0, self._entry_gap(r) - 4.0) / 2.0)
            if self._zone_taken_at_entry(r, v0):
                continue  # ... and while it would appear in a zone that a coming vehicle cannot stop for
            self.next_arrival[entry] = t + self._arrival_gap()
            cls = "truck_bus" if self.rng.random() < self.cfg.truck_share else "car"
            (l0, l1), (w0, w1) = VEHICLE_TYPES[cls]
            if cls == "truck_bus" and not self.truck_route[r]:
                cls, ((l0, l1), (w0, w1)) = "car", VEHICLE_TYPES["car"]  # a truck would run wide off the road
            length, width = self.rng.uniform(l0, l1), self.rng.uniform(w0, w1)
            driver = {f.name: self.rng.uniform(*getattr(DRIVERS, f.name)) for f in fields(DriverRanges)}
            veh.append(x=self.rxy[k, 0], y=self.rxy[k, 1], psi=self.rhead[k], v=v0, s=0.0, route=r, length=length,
                       width=width, waited=0.0, ids=self.new_agent(cls, length, width), **driver)
            self.order = np.pad(self.order, ((0, 1), (0, 1)))
            self.gap_order = np.pad(self.gap_order, ((0, 1), (0, 1)))

    def _zone_taken_at_entry(self, r: int, v0: float) -> bool:
        """Whether an arrival on route ``r`` at ``v0`` would be in, or unable to stop before, a
        zone that a vehicle on the map is in or can no longer stop before (the new one could
        not give way, and the other could not either)."""
        veh = self.veh
        if not len(veh):
            return False
        mine = self.c.wide_enter[r][veh.route]  # (N, Z): the zones in r's arc length
        theirs_in, theirs_out = self.c.wide_enter[veh.route, r], self.c.wide_leave[veh.route, r]
        half = veh.length / 2
        mine_near = mine < v0**2 / (2 * COMFORT_DECEL) + 2.0
        their_stop = (veh.v**2 / (2 * COMFORT_DECEL) + 2.0)[:, None]
        with np.errstate(invalid="ignore"):  # NaN: no zone, never near
            theirs_near = (theirs_in - (veh.s + half)[:, None] < their_stop) & (theirs_out > (veh.s - half)[:, None])
        return bool((mine_near & theirs_near).any())

    def _arrival_gap(self) -> float:
        """Seconds to an entry's next arrival: a platoon follower (``burst_share`` of them, a
        short gap) or else an exponential gap, so that the mean rate is ``arrivals_per_minute``."""
        cfg = self.cfg
        mean = 60.0 / cfg.arrivals_per_minute
        burst = cfg.burst_share * float(np.mean(cfg.burst_gap_s))
        if burst >= mean or self.rng.random() >= cfg.burst_share:
            return float(self.rng.exponential(max(mean - burst, 1e-3) / (1.0 - cfg.burst_share)))
        return float(self.rng.uniform(*cfg.burst_gap_s))

    def _entry_gap(self, r: int) -> float:
        if not len(self.veh):
            return np.inf
        gaps = np.fmin(*self._rear_distances(np.array([r]), np.array([0.0])))[0]
        return float(np.nanmin(np.where(gaps > 0, gaps, np.nan), initial=np.inf))

    def new_agent(self, cls: str, length: float, width: float) -> int:
        """A fresh agent id, with its (empty) log."""
        vid = self._next_id
        self._next_id += 1
        self.logs[vid] = AgentLog(cls, length, width, self.step_index)
        return vid

    # ---------------------------------------------------------------- interaction
    def _index(self, s: np.ndarray, route: np.ndarray) -> np.ndarray:
        """Global route-point index of arc length ``s`` on ``route`` (clamped to the route)."""
        return self.offset[route] + _clip((s / DS).astype(np.int64), 0, self.last_point[route])

    def _rear_distances(self, routes: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
            lane = self.rlane[self._index(probe, veh.route)]
            return st[routes[:, None], lane[None, :]] + (probe - st[veh.route, lane] + to_rear)[None, :] - s[:, None]

        body = np.fmin(np.fmin(rear_from(veh.s, -half), rear_from(veh.s - half - 2.0, half + 2.0 - half)),
                       rear_from(veh.s + half, -veh.length))
        return body, rear_from(veh.s + half + 8.0, -veh.length - 8.0)

    def _accelerations(self) -> np.ndarray:
        veh = self.veh
        n = len(veh.s)
        half = veh.length / 2
        body, merging = self._rear_distances(veh.route, veh.s)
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
        following = _Following(ahead & np.isfinite(along), follows, body)

        stop = np.fmin(self._yield_stop_gaps(half, g < 10.0, following),
                       self._box_stop_gaps(half, g, v_lead))
        if self.crowd.walkers:  # yield to a walker in my path (on a crosswalk: walkways are off my path)
            here = np.array([w.xy for w in self.crowd.walkers])
            stop = np.fmin(stop, self.path_distances(half, here).min(axis=1) - WALKER_STOP_M)
        use_stop = stop < g
        g = np.where(use_stop, stop, g)
        v_lead = np.where(use_stop, 0.0, v_lead)

        # The desired speed is the profile's here or CURVE_ANTICIPATION_S ahead, whichever is
        # lower: IDM lags behind a falling desired speed, and a driver slows before a curve.
        ahead = self._index(veh.s + CURVE_ANTICIPATION_S * veh.v, veh.route)
        profile = np.fmin(self.rspeed[self._index(veh.s, veh.route)], self.rspeed[ahead])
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
        return _clip(acc, -8.0, a)

    def path_distances(self, half: np.ndarray, points: np.ndarray,
                       clearance: float | np.ndarray = WALKER_CLEARANCE_M) -> np.ndarray:
        """(N, M): distance from each vehicle's front along its path (up to WALKER_LOOKAHEAD_M)
        to where the path comes within ``clearance`` (a float, or (M,): one per point) of its
        side of each point (M, 2); inf where it does not."""
        veh = self.veh
        ahead = WALKER_AHEAD
        probe = self._index((veh.s + half)[:, None] + ahead[None, :], veh.route[:, None])  # (N, K)
        diff = self.rxy[probe][:, :, None, :] - points[None, None, :, :]  # (N, K, M, 2)
        # On a curve the body's corners swing out of the path's band by about half-length^2 *
        # curvature / 2 (0.6 m for a car on a 5 m radius).
        room = (veh.width / 2)[:, None] + clearance  # (N, 1) or (N, M)
        reach = room[:, None, :] + 0.5 * (half**2)[:, None, None] * np.abs(self.rcurv[probe])[:, :, None]
        hit = np.einsum("nkmd,nkmd->nkm", diff, diff) < reach**2
        return np.where(hit, ahead[None, :, None], np.inf).min(axis=1)

    def _yield_stop_gaps(self, half: np.ndarray, queued: np.ndarray, following: _Following) -> np.ndarray:
        """Distance to the stop line of every conflict zone where another vehicle goes first.

        Between two cars, gap acceptance decides afresh every step (:meth:`_gap_waits`). A pair
        with a long vehicle, whose wide zones can run along whole approaches (a truck beside
        oncoming lanes), keeps decisions taken once, when both come within ``HORIZON`` of their
        zones, until the first has cleared its zone (:meth:`_decide`, turned round where they
        would make vehicles wait for nothing: :meth:`_turn_round`). One breaker then breaks
        the cycles of waits of both kinds (:meth:`_break_mixed_cycles`). Outside a junction a
        vehicle gives way at its entry, never half-way through it.
        """
        n = len(self.veh.s)
        pairs = self._pairs(half, queued)
        front = (self.veh.s + half)[:, None]
        must = self._gap_waits(pairs, following)
        if pairs.long.any():  # a long vehicle's wide zones run along whole approaches: kept decisions
            self._decide(pairs)
            self._turn_round(pairs, following)
            must = np.where(pairs.long, (self.order < 0) & (pairs.d_in > 0), must)
        must = self._break_mixed_cycles(pairs, must, following.follows)
        # ... except where it has priority (and lets a minor one clear first): it drives on.
        at_zone = pairs.inside[:, None] | (pairs.prio & ~pairs.prio.T)
        stop_at = np.where(at_zone, pairs.zone, np.fmin(pairs.zone, pairs.first_zone[:, None])) - front
        gap = np.where(must, stop_at - STOP_MARGIN, np.inf)
        return gap.min(axis=1) if n else np.zeros(0)

    def _pairs(self, half: np.ndarray, queued: np.ndarray) -> _Pairs:
        veh = self.veh
        n = len(veh.s)
        s_i, h_i, v_i = veh.s[:, None], half[:, None], veh.v[:, None]
        long = (veh.length[:, None] > LONG_VEHICLE_M) | (veh.length[None, :] > LONG_VEHICLE_M)
        zone, leave, prio, merge = self._pair_zones(half, long)
        d_in = zone - (s_i + h_i)
        d_out = leave - (s_i - h_i)
        # Merging, i is ahead of j once its front has passed the exit (j then follows it).
        d_exit = leave - (s_i + h_i)
        d_ahead = np.where(merge, d_exit, d_out)
        a = veh.accel[:, None]
        first_zone = np.where(veh.length > LONG_VEHICLE_M, self.first_conflict_wide[veh.route],
                              self.first_conflict[veh.route])
        v2, two_a, pace = v_i**2, 2 * a, np.maximum(v_i, 1.0)
        to_in, to_exit = np.maximum(d_in, 0.0), np.maximum(d_exit, 0.0)

        def accelerating(d: np.ndarray) -> np.ndarray:  # s to drive d >= 0 accelerating from v_i
            return (np.sqrt(v2 + two_a * d) - v_i) / a

        return _Pairs(zone=zone, prio=prio, d_in=d_in, d_out=d_out,
                      valid=np.isfinite(zone) & ~np.eye(n, dtype=bool), long=long,
                      parked=queued & (veh.v < STANDING),
                      t_arrive=to_in / pace,
                      t_clear=accelerating(np.maximum(d_out, 0.0)),
                      t_ahead=accelerating(np.maximum(d_ahead, 0.0)),
                      t_start=np.sqrt(2 * to_in / a),
                      t_go=accelerating(to_in),
                      merge=merge, t_exit=np.where(v_i < STANDING, np.sqrt(2 * to_exit / a), to_exit / pace),
                      can_stop=d_in > v2 / (2 * COMFORT_DECEL) + 1.0,
                      first_zone=first_zone, inside=veh.s + half > first_zone)

    def _gap_waits(self, p: _Pairs, following: _Following) -> np.ndarray:
        """(N, N) bool: i waits for j at their zone, decided afresh every step (gap acceptance).

        A vehicle that was let go last step and can no longer stop comfortably before the zone
        (or can no longer stop at all, or is in it) is committed: the other waits for it while
        it would still be in the zone on arrival. Otherwise the one without the right of way
        (outside the junction against one inside it, else by the map's priority) waits while
        the other would arrive before it has cleared the zone with ``GAP_MARGIN_S`` to spare;
        between equals the first to arrive goes first. A vehicle looks ``DECIDE_S`` of travel
        plus its stopping distance ahead (at least ``DECIDE_MIN_M``), and does not count one
        queued behind a leader (that one arrives after its leader)."""
        veh = self.veh
        n = len(veh.s)
        standing = veh.v < STANDING
        live = p.valid & (p.d_out > 0) & (p.d_out.T > 0)
        hard_stop = p.d_in > veh.v[:, None] ** 2 / (2 * HARD_DECEL) + 0.5
        committed = live & ((p.d_in <= 0) | ((self.gap_order > 0) & ~p.can_stop) | ~hard_stop)
        inside = p.inside
        over = np.where(inside[:, None] != inside[None, :], inside[:, None], p.prio & ~p.prio.T)  # i over j
        t_arr = np.where(standing[:, None], p.t_start, p.t_arrive)
        horizon = _clip(DECIDE_S * veh.v + veh.v**2 / (2 * COMFORT_DECEL), DECIDE_MIN_M, HORIZON)
        near = live & (p.d_in < horizon[:, None])
        idx = np.arange(n)
        theirs = t_arr.T  # j's arrival at our zone
        first = (theirs < t_arr) | ((theirs == t_arr) & (idx[None, :] < idx[:, None]))  # j arrives first
        # Merging, what matters is the order where the lanes join (the zone's exit): the other's
        # front gets there with GAP_MARGIN_S to spare after my rear, or I wait. (At its zone's
        # entry instead, a ring car 30 m up the merge held an entering car 6 s longer: on the
        # generated roundabout the entering arms queued for a minute.)
        yields = np.where(p.merge, p.t_clear + GAP_MARGIN_S > p.t_exit.T, theirs < p.t_ahead + GAP_MARGIN_S)
        wait = near & ~p.parked[None, :] & np.where(over.T, yields, ~over & first)
        wait |= committed.T & near & (p.t_go < p.t_ahead.T + GAP_MARGIN_S)
        wait &= ~committed & (p.d_in > 0)  # a committed one goes on
        # Turned by the cycle breaker, until the pair is released or one of the two is committed
        # all the same (the one told to wait went on: it may not wait for the other any longer).
        # (3: let past one that stands in the zone, clear of its body: kept until released.)
        firm = np.abs(self.gap_order)
        forced = ((firm == FINAL) & ~committed & ~committed.T) | (firm == LET_PAST)
        wait = np.where(forced, self.gap_order < 0, wait) & live
        wait &= ~following.follows.T  # never wait for one's own follower
        wait &= ~(following.behind.T & inside[:, None])  # inside: nor for one behind on my lanelets
        decided = np.where(forced, self.gap_order, np.where(wait, -DECIDED, DECIDED))
        self.gap_order = np.where(live, decided, 0).astype(np.int8)
        return wait

    def _break_mixed_cycles(self, p: _Pairs, must: np.ndarray, follows: np.ndarray) -> np.ndarray:
        """``must`` (N, N: i waits for j at their zone) with cycles of waits broken: among
        standing vehicles that wait, each for the next (at a zone or behind a leader), round to
        the first, the one that has waited longest past PATIENCE_S goes first where the one it
        waits for could stop before their zone, or stands in it already and i's path keeps clear
        of its body (:meth:`_passes_clear`; it then stays where it stands). Kept until the pair
        is released, in ``gap_order`` (``order`` for a pair with a long vehicle)."""
        veh = self.veh
        standing = veh.v < STANDING
        if not (standing & (veh.waited > PATIENCE_S)).any():
            return must
        both = standing[:, None] & standing[None, :]
        reach = _chains((must | follows) & both)
        on_cycle = must & both & reach.T & (veh.waited > PATIENCE_S)[:, None]
        flippable = on_cycle & p.can_stop.T
        # Vehicles that each stand in the zone of the next, round a cycle: one may drive on where
        # its path keeps clear of the body of the car it waits for (the zones are wider than that).
        past = on_cycle & ~p.can_stop.T
        for i, j in zip(*np.nonzero(past), strict=True):
            past[i, j] = self._passes_clear(int(i), int(j), p)
        can = (flippable | past).any(axis=1)
        if not can.any():
            return must
        chosen = _first_of_each_cycle(reach, can, _wait_key(veh.waited))[:, None]
        flip, past = flippable & chosen, past & chosen & ~flippable
        for order, mine, firmness in ((self.gap_order, flip & ~p.long, FINAL), (self.order, flip & p.long, FINAL),
                                      (self.gap_order, past & ~p.long, LET_PAST),
                                      (self.order, past & p.long, LET_PAST)):
            _decide_pairs(order, mine, firmness)
        flip |= past
        return (must & ~flip) | flip.T

    def _passes_clear(self, i: int, j: int, p: _Pairs) -> bool:
        """Whether vehicle i, driving on until its rear has left its zone with j, keeps its side
        WALKER_CLEARANCE_M clear of j's body where j stands now (along i's path, every metre).
        A truck's path is where the lone truck drove (its steering lags tight turns: turning off
        Bendplatz's southern approach a truck runs 0.85 m beside its centre line, over a car
        standing 0.6 m clear of it), and on a curve the corners swing out of the band by about
        half-length^2 * curvature / 2."""
        veh = self.veh
        route = veh.route[i]
        front = veh.s[i] + veh.length[i] / 2
        at = np.arange(front - veh.length[i], min(front + p.d_out[i, j], front + 60.0) + 1.0, 1.0)
        points = self._index(at, np.full(len(at), route))
        path = self.rxy[points]  # (K, 2) where i's centre runs
        if veh.length[i] > LONG_VEHICLE_M and self.truck_route[route]:
            path = self.truck_drive.poses[route][points - self.offset[route], :2]
        side = self.side_distances(path)[j]
        swing = 0.5 * (veh.length[i] / 2) ** 2 * np.abs(self.rcurv[points])
        return bool((side - swing).min() > (veh.width[i] + veh.width[j]) / 2 + WALKER_CLEARANCE_M)

    def _decide(self, p: _Pairs) -> None:
        """New decisions for pairs that come within HORIZON, and release of settled ones.

        A vehicle that can still stop comfortably gives way to one that cannot; otherwise
        priority (a minor vehicle goes first only if it clears the zone well before the major
        one arrives), else first come first served; a vehicle inside the junction goes before
        those outside it. A vehicle standing in a queue takes part when it leads (its
        decisions lapse meanwhile)."""
        n = len(self.veh.s)
        d_in_t, d_out_t = p.d_in.T, p.d_out.T  # the same seen from the other vehicle
        cand = p.valid & (p.d_out > 0) & (d_out_t > 0) & (p.d_in < HORIZON) & (d_in_t < HORIZON)
        cand &= ~p.parked[:, None] & ~p.parked[None, :]
        prio, t_arrive, t_clear = p.prio, p.t_arrive, p.t_clear
        first = np.where(prio & ~prio.T, t_arrive <= t_clear.T + CLEAR_MARGIN_S,
                         np.where(prio.T & ~prio, t_clear + CLEAR_MARGIN_S < t_arrive.T, t_arrive <= t_arrive.T))
        first = np.where(p.can_stop & ~p.can_stop.T, False, np.where(~p.can_stop & p.can_stop.T, True, first))
        first = np.where(p.d_in <= 0, True, np.where(d_in_t <= 0, False, first))
        inside = p.inside
        first = np.where(inside[:, None] & ~inside[None, :], True,
                         np.where(~inside[:, None] & inside[None, :], False, first))
        new = cand & (self.order == 0) & np.triu(np.ones((n, n), dtype=bool), 1)
        decided = np.where(new, np.where(first, 1, -1), 0).astype(np.int8)
        self.order = self.order + decided - decided.T
        # Release pairs whose first vehicle has cleared its zone, or that are no longer relevant.
        done = ((self.order > 0) & (p.d_out <= 0)) | ((self.order < 0) & (d_out_t <= 0)) | ~p.valid
        done |= (self.order < 0) & p.parked[None, :] & (d_in_t > 0)
        done |= done.T
        self.order[done] = 0

    def _turn_round(self, p: _Pairs, following: _Following) -> None:
        """Turn round the decisions that would make a vehicle wait for nothing. Each flips a pair
        only where the one that must now wait still can (it stands outside the zone, or can stop
        comfortably before its line), so no two vehicles drive in together.

        - A vehicle with priority takes its turn back from a minor one that was let go first
          (it would clear the zone well before) but no longer would, and can still stop
          comfortably before its stop line (it slowed at its give-way line, or waits there).
        - A vehicle does not wait for one without priority over it that stands at another
          give-way line (waiting for a third vehicle) when it clears the zone before that one
          could reach it from a standstill.
        - Deadlock breaker: between two standing vehicles, the one that has waited longer goes
          first. Waiting times order vehicles strictly, so no cycle of waits survives. Final
          until the pair is released: the two rules above never turn it back.

        Then :meth:`_break_cycles` breaks longer cycles, and :meth:`_settle` applies the rules
        that car following and the junction make final.
        """
        veh = self.veh
        standing = veh.v < STANDING
        d_in_t = p.d_in.T
        in_zone = (p.valid & (p.d_in <= 0) & (p.d_out > 0)).any(axis=1)
        may_flip = (d_in_t > 0) & ~in_zone[None, :] & standing[None, :]  # j stands outside the zone
        may_flip &= ~(p.inside[None, :] & ~p.inside[:, None])  # never hold up one inside for one outside
        over_me = p.prio.T & ~p.prio  # j has priority over i
        waiting = (self.order < 0) & may_flip
        soft = waiting & (self.order > -FINAL)
        held = ((self.order < 0) & (p.d_in > 0)).sum(axis=1)  # the zones each vehicle waits at
        held_elsewhere = held[None, :] - ((self.order.T < 0) & (d_in_t > 0))  # ... other than ours
        late = p.t_go <= p.t_clear.T + CLEAR_MARGIN_S
        before_line = veh.v[None, :] ** 2 / (2 * COMFORT_DECEL) + 1.0 < p.d_in.T - STOP_MARGIN
        turn = (self.order == -DECIDED) & p.prio & ~p.prio.T & before_line & late
        turn |= soft & ~over_me & (held_elsewhere > 0) & (p.t_clear < p.t_start.T) & (p.d_in > 0)
        turn &= ~turn.T
        _decide_pairs(self.order, turn, DECIDED)
        key = _wait_key(veh.waited)
        stuck = (self.order < 0) & may_flip & (veh.waited[:, None] > PATIENCE_S) & (key[:, None] > key[None, :])
        stuck &= ~stuck.T
        _decide_pairs(self.order, stuck, FINAL)
        self._break_cycles(p, may_flip, following.follows, key, standing)
        self._settle(p, following, standing)

    def _settle(self, p: _Pairs, following: _Following, standing: np.ndarray) -> None:
        """The last word on each pair, after :meth:`_turn_round`'s rules:

        - A vehicle does not wait for one that queues (a chain of leaders, ``following.follows``)
          behind a standing vehicle that waits for it, where their zone lies beyond that
          vehicle's rear: it cannot arrive before the one it waits for does, which waits in turn.
        - Whatever was decided before, a vehicle inside the junction does not wait for one
          outside it that stands before their zone (the decision was taken before it entered).
        - Inside a junction, a vehicle never waits for one that drives behind it on its own
          lanelets (``following.behind``: i behind j), which could only pass it by driving
          through it. (Outside, the one ahead may itself wait at its line: car following keeps
          order.)
        - Anywhere, a vehicle never waits for the one that follows it (i's leader is j by its
          body on i's lanelets): car following, or the box rule, holds that one behind it, a
          cycle of waits that no rule above sees.
        """
        half = self.veh.length / 2
        waits_for = (self.order < 0) & (p.d_in > 0) & standing[:, None]  # (K, I): k stands, waits for i
        if waits_for.any():
            queues = _chains(following.follows)  # (J, K): j queues behind k
            beyond = p.d_in[:, :, None] > (following.rear - half[:, None])[:, None, :]  # (J, I, K)
            blocked = (queues[:, None, :] & waits_for.T[None, :, :] & beyond).any(axis=2)  # (J, I)
            release = (self.order < 0) & blocked.T & p.can_stop.T
            _decide_pairs(self.order, release, DECIDED)
        d_in_t = p.d_in.T
        entered = (self.order < 0) & p.inside[:, None] & ~p.inside[None, :] & standing[None, :] & (d_in_t > 0)
        _decide_pairs(self.order, entered, FINAL)
        behind = following.behind
        tail = behind & ~behind.T & p.valid & p.inside[None, :]
        _decide_pairs(self.order, tail, -FINAL)
        ahead_waits = following.follows.T & (self.order < 0)
        _decide_pairs(self.order, ahead_waits, FINAL)

    def _break_cycles(self, p: _Pairs, may_flip: np.ndarray, follows: np.ndarray, key: np.ndarray,
                      standing: np.ndarray) -> None:
        """Deadlock breaker for cycles of any length: standing vehicles that wait, each for the
        next, at a zone or behind their leader (``follows``), round to the first. In each such
        cycle the vehicle that has waited longest of those that may go first (they wait at a
        zone for one that stands outside it, past PATIENCE_S) goes first, final until released.
        The pairwise rule of :meth:`_turn_round` sees only cycles of two, and its final
        decisions, kept while the vehicles move up, can close longer ones."""
        veh = self.veh
        if not (standing & (veh.waited > PATIENCE_S)).any():
            return
        at_zone = (self.order < 0) & (p.d_in > 0)
        waits = (at_zone | follows) & standing[:, None] & standing[None, :]
        reach = _chains(waits)
        flippable = at_zone & waits & reach.T & may_flip & (veh.waited > PATIENCE_S)[:, None]
        can = flippable.any(axis=1)
        if not can.any():
            return
        chosen = _first_of_each_cycle(reach, can, key)
        flip = flippable & chosen[:, None]
        _decide_pairs(self.order, flip, FINAL)

    def _pair_zones(self, half: np.ndarray, long: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(N, N) zone entry, exit and priority of every vehicle pair at the next contact of
        their routes that neither has cleared yet, and whether i merges onto j's lanelets past
        it (wide zones where ``long``, (N, N): a pair with a long vehicle; NaN / False where none
        is left)."""
        veh = self.veh
        ri, rj = veh.route[:, None], veh.route[None, :]
        spans, flags = self.close_spans[ri, rj], self.close_flags[ri, rj]  # (N, N, Z, 2)
        if long.any():
            spans = np.where(long[..., None, None], self.wide_spans[ri, rj], spans)
            flags = np.where(long[..., None, None], self.wide_flags[ri, rj], flags)
        enter, leave, prio, merge = spans[..., 0], spans[..., 1], flags[..., 0], flags[..., 1]
        with np.errstate(invalid="ignore"):
            d_out = leave - (veh.s - half)[:, None, None]
            live = np.isfinite(enter) & (d_out > 0) & (d_out.transpose(1, 0, 2) > 0)
            d_in = enter - (veh.s + half)[:, None, None]
            # Of the contacts both still have to clear, the one the later of the two reaches
            # first: where two routes meet twice, the order along one route is not the other's.
            later = np.where(live, np.fmax(d_in, d_in.transpose(1, 0, 2)), np.inf)
        k = np.argmin(later, axis=2)
        some = live.any(axis=2)
        rows = np.arange(len(k))[:, None]
        cols = rows.T
        pick = [a[rows, cols, k] for a in (enter, leave, prio, merge)]
        return np.where(some, pick[0], np.nan), np.where(some, pick[1], np.nan), some & pick[2], some & pick[3]

    def _box_stop_gaps(self, half: np.ndarray, gap: np.ndarray, v_lead: np.ndarray) -> np.ndarray:
        """Distance to the entry of the next junction box of every vehicle whose leader (at
        ``gap``, slower than BOX_LEADER_SPEED) leaves it no room past the box's exit: it waits
        outside instead of stopping inside, where it would block crossing traffic (and the
        crossing traffic, in turn, its own leader: a gridlock). inf where it may go on."""
        veh = self.veh
        n = len(veh.s)
        front = veh.s + half
        box_in, box_out = self.box_in[veh.route], self.box_out[veh.route]  # (N, B)
        ahead = box_in > front[:, None]
        k = np.argmax(ahead, axis=1)
        b_in, b_out = box_in[np.arange(n), k], box_out[np.arange(n), k]
        with np.errstate(invalid="ignore"):  # inf - inf where there is no leader or no box: not blocked
            room = front + gap - b_out  # from the box exit to the leader rear
        blocked = ahead.any(axis=1) & np.isfinite(gap) & (room < 2 * half + IDM.s0) & (v_lead < BOX_LEADER_SPEED)
        return np.where(blocked & (b_in - front < HORIZON), b_in - front - 1.0, np.inf)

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
        along = _clip(dx * ux[:, None] + dy * uy[:, None], -half[:, None], half[:, None])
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

    def _steering(self, veh: Vehicles) -> np.ndarray:
        """Steer ``veh`` so that this step's velocity direction (psi + beta) points along the path.

        The slip angle acts within the step, so the target direction is the path heading half a
        step ahead, turned towards the path to remove lateral offset within about a second.
        """
        here = self._index(veh.s, veh.route)
        ahead = self._index(veh.s + 0.5 * veh.v * DT, veh.route)
        h = self.rhead[here]
        dx, dy = veh.x - self.rxy[here, 0], veh.y - self.rxy[here, 1]
        lateral = -np.sin(h) * dx + np.cos(h) * dy  # > 0: left of the path
        target = self.rhead[ahead] - np.arctan(lateral / np.maximum(3.0, veh.v))
        beta = (target - veh.psi + np.pi) % (2 * np.pi) - np.pi
        steer = np.arctan(2.0 * np.tan(_clip(beta, -1.2, 1.2)))
        return _clip(steer, -MAX_STEER, MAX_STEER)

    def _advance_s(self, veh: Vehicles) -> None:
        """Project ``veh``'s positions back onto their routes near the predicted arc length."""
        base = ((veh.s + veh.v * DT) / DS).astype(np.int64)
        window = np.arange(-6, 10)
        cand = base[:, None] + window[None, :]
        cand = _clip(cand, 0, self.last_point[veh.route][:, None])
        pts = self.rxy[self.offset[veh.route][:, None] + cand]
        d = np.hypot(pts[..., 0] - veh.x[:, None], pts[..., 1] - veh.y[:, None])
        best = cand[np.arange(len(cand)), np.argmin(d, axis=1)]
        veh.s = np.maximum(veh.s, best * DS)

    def solo_drive(self, length: float, max_steps: int = 4000) -> SoloDrive:
        """A lone vehicle of ``length`` driven along every route by this simulator's own steering,
        at the route's speed profile (the fastest driver's): how far it gets outside the drivable
        lanelets (where a curve is tighter than its steering bound allows, it runs wide by
        metres), and its pose as it passes each route point."""
        n, start = len(self.routes), self.offset[:-1]
        solo = Vehicles(**{f.name: np.zeros(n, dtype=getattr(self.veh, f.name).dtype) for f in fields(Vehicles)})
        solo.x, solo.y, solo.psi = self.rxy[start, 0], self.rxy[start, 1], self.rhead[start]
        solo.v, solo.route, solo.length = self.rspeed[start].copy(), np.arange(n), np.full(n, float(length))
        worst, where = np.zeros(n), np.zeros(n)
        states = [np.stack([solo.s, solo.x, solo.y, solo.psi])]
        for _ in range(max_steps):
            driving = solo.s < self.rlen - 1.0
            if not driving.any():
                break
            target = DRIVERS.speed_factor[1] * self.rspeed[self._index(solo.s, solo.route)]
            acc = _clip((target - solo.v) / DT, -IDM.b * 2, DRIVERS.accel[1])
            solo.x, solo.y, solo.psi, solo.v = kinematics.step(solo.x, solo.y, solo.psi, solo.v, acc,
                                                               self._steering(solo), solo.length / 2)
            self._advance_s(solo)
            states.append(np.stack([solo.s, solo.x, solo.y, solo.psi]))
            out = driving & ~shapely.contains_xy(self.drivable, solo.x, solo.y)
            if out.any():
                gone = np.zeros(n)
                gone[out] = shapely.distance(self.drivable, shapely.points(solo.x[out], solo.y[out]))
                where = np.where(gone > worst, solo.s, where)
                worst = np.maximum(worst, gone)
        track = np.stack(states)  # (T, 4, R): s, x, y, heading per step and route
        poses = []
        for r, route in enumerate(self.routes):
            k = np.searchsorted(track[:, 0, r], route.s).clip(0, len(track) - 1)
            poses.append(track[k, 1:, r])
        return SoloDrive(worst, where, poses)

    def step(self) -> None:
        t = self.step_index * DT
        self._spawn_vehicles(t)
        self.crowd.spawn(t, self)
        veh = self.veh
        if len(veh):
            acc = self._accelerations()
            steer = self._steering(veh)
            acc = np.maximum(acc, -veh.v / DT)  # never reverse
            acc = np.where(self._would_intrude(acc, steer), -veh.v / DT, acc)
            veh.x, veh.y, veh.psi, veh.v = kinematics.step(veh.x, veh.y, veh.psi, veh.v, acc, steer, veh.length / 2)
            veh.psi = (veh.psi + np.pi) % (2 * np.pi) - np.pi
            self._advance_s(veh)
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
                self.order = self.order[np.ix_(~done, ~done)]
                self.gap_order = self.gap_order[np.ix_(~done, ~done)]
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
