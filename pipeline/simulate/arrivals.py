"""The vehicles' arrivals: at each entry of the map, a platoon or exponential gap to the next
arrival, and the checks that keep a new vehicle from appearing where it would not fit.

The arrivals draw from the traffic's random generator at the same points as ever, so a seed
gives the same recordings.
"""

from __future__ import annotations

from dataclasses import fields
from typing import TYPE_CHECKING

import numpy as np

from pipeline.simulate.driving import (
    COMFORT_DECEL,
    DRIVERS,
    ENTRY_CLEARANCE_M,
    SPAWN_CLEARANCE_M,
    VEHICLE_TYPES,
    DriverRanges,
    TrafficConfig,
)

if TYPE_CHECKING:
    from pipeline.simulate.traffic import Traffic


class Arrivals:
    """When each entry (its first lanelet) sends its next vehicle, and onto which route."""

    def __init__(self, cfg: TrafficConfig, rng: np.random.Generator, entry_routes: dict[int, list[int]]) -> None:
        self.cfg, self.rng, self.entry_routes = cfg, rng, entry_routes
        self.next_arrival = {e: self.arrival_gap() for e in entry_routes}

    def spawn(self, t: float, traffic: Traffic) -> None:
        """Each entry's due arrival appears on one of its routes, unless the entry is blocked: by a
        vehicle still near it, one passing its point, or a zone it would appear in that a coming
        vehicle can no longer stop for (then it waits, queueing upstream)."""
        veh = traffic.veh
        for entry, due in list(self.next_arrival.items()):
            if t < due:
                continue
            r = int(self.rng.choice(self.entry_routes[entry]))
            same_entry = np.array([traffic.routes[k].lanelets[0] == entry for k in veh.route], dtype=bool)
            if same_entry.size and (same_entry & (veh.s < ENTRY_CLEARANCE_M)).any():
                continue  # entry blocked: the arrival waits (queues upstream)
            start = traffic.rxy[traffic.offset[r]]
            if (np.hypot(veh.x - start[0], veh.y - start[1]) < SPAWN_CLEARANCE_M).any():
                continue  # a vehicle of another route passes the entry point: the arrival waits too
            k = traffic.offset[r]
            v0 = min(traffic.rspeed[k], max(0.0, self.entry_gap(r, traffic) - 4.0) / 2.0)
            if self.zone_taken_at_entry(r, v0, traffic):
                continue  # ... and while it would appear in a zone that a coming vehicle cannot stop for
            self.next_arrival[entry] = t + self.arrival_gap()
            cls = "truck_bus" if self.rng.random() < self.cfg.truck_share else "car"
            (l0, l1), (w0, w1) = VEHICLE_TYPES[cls]
            if cls == "truck_bus" and not traffic.truck_route[r]:
                cls, ((l0, l1), (w0, w1)) = "car", VEHICLE_TYPES["car"]  # a truck would run wide off the road
            length, width = self.rng.uniform(l0, l1), self.rng.uniform(w0, w1)
            driver = {f.name: self.rng.uniform(*getattr(DRIVERS, f.name)) for f in fields(DriverRanges)}
            veh.append(x=traffic.rxy[k, 0], y=traffic.rxy[k, 1], psi=traffic.rhead[k], v=v0, s=0.0, route=r,
                       length=length, width=width, waited=0.0, ids=traffic.new_agent(cls, length, width), **driver)
            traffic.junction.arrived()

    @staticmethod
    def zone_taken_at_entry(r: int, v0: float, traffic: Traffic) -> bool:
        """Whether an arrival on route ``r`` at ``v0`` would be in, or unable to stop before, a
        zone that a vehicle on the map is in or can no longer stop before (the new one could
        not give way, and the other could not either)."""
        veh = traffic.veh
        if not len(veh):
            return False
        mine = traffic.c.wide_enter[r][veh.route]  # (N, Z): the zones in r's arc length
        theirs_in, theirs_out = traffic.c.wide_enter[veh.route, r], traffic.c.wide_leave[veh.route, r]
        half = veh.length / 2
        mine_near = mine < v0**2 / (2 * COMFORT_DECEL) + 2.0
        their_stop = (veh.v**2 / (2 * COMFORT_DECEL) + 2.0)[:, None]
        with np.errstate(invalid="ignore"):  # NaN: no zone, never near
            theirs_near = (theirs_in - (veh.s + half)[:, None] < their_stop) & (theirs_out > (veh.s - half)[:, None])
        return bool((mine_near & theirs_near).any())

    def arrival_gap(self) -> float:
        """Seconds to an entry's next arrival: a platoon follower (``burst_share`` of them, a
        short gap) or else an exponential gap, so that the mean rate is ``arrivals_per_minute``."""
        cfg = self.cfg
        mean = 60.0 / cfg.arrivals_per_minute
        burst = cfg.burst_share * float(np.mean(cfg.burst_gap_s))
        if burst >= mean or self.rng.random() >= cfg.burst_share:
            return float(self.rng.exponential(max(mean - burst, 1e-3) / (1.0 - cfg.burst_share)))
        return float(self.rng.uniform(*cfg.burst_gap_s))

    @staticmethod
    def entry_gap(r: int, traffic: Traffic) -> float:
        """m from route ``r``'s start to the rear of the nearest vehicle on it (inf: none)."""
        if not len(traffic.veh):
            return np.inf
        gaps = np.fmin(*traffic.rear_distances(np.array([r]), np.array([0.0])))[0]
        return float(np.nanmin(np.where(gaps > 0, gaps, np.nan), initial=np.inf))
