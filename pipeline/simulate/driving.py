"""The vehicles of the simulated traffic: their state (one struct of arrays), the drivers'
ranges, IDM's parameters, the settings of a simulation, and the constants the parts share.

:mod:`pipeline.simulate.traffic` moves the vehicles (IDM, steering, spawning);
:mod:`pipeline.simulate.junction` decides who goes first where routes meet;
:mod:`pipeline.simulate.walkers` moves the pedestrians and bicycles.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from pipeline.simulate.routes import LARGEST_CAR_M, LARGEST_TRUCK_M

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


#: m, the least room kept between two vehicle bodies (Traffic._would_intrude).
CLEARANCE_M = 0.05




def clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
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
class Following:
    """(N, N) car following among the active vehicles, from :meth:`Traffic._accelerations`."""

    behind: np.ndarray  # i is behind j on i's lanelets (j's centre ahead of i's)
    follows: np.ndarray  # j is i's leader by its body on i's lanelets (not only about to merge)
    rear: np.ndarray  # along i's route from i's centre to j's rear, j's body on i's lanelets (else NaN)
