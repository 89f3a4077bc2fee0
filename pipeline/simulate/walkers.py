"""Pedestrians and bicycles of the simulated traffic: their arrivals on the map's walkways,
their walks at a constant speed, and their waiting for vehicles that could no longer stop.

The walkers read the vehicles through :class:`pipeline.simulate.traffic.Traffic`'s view of them
(where each vehicle's path comes near a point, how far it needs to stop, what lies beside it);
the vehicles yield to the walkers in their path (``Traffic``'s accelerations). The walkers draw
from the traffic's random generator, at the same points of a step as ever, so a seed gives the
same recordings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from pipeline.config import DT
from pipeline.geometry import cumulative_length, resample_at
from pipeline.maps.lanelet_map import LaneletMap

if TYPE_CHECKING:
    from pipeline.simulate.traffic import Traffic, TrafficConfig

#: Walkers: a vehicle keeps this much room beside its side for a walker on its path, stops this
#: far short of the walker, and looks this far ahead along its path for walkers.
WALKER_CLEARANCE_M = 0.6
WALKER_STOP_M = 2.0
WALKER_LOOKAHEAD_M = 30.0
WALKER_AHEAD = np.arange(0.0, WALKER_LOOKAHEAD_M, 1.0)  # m ahead of a front, where its path is tested
#: m a walker keeps from the side of a vehicle's path when it waits for the vehicle: more than
#: the vehicle's own room, since a turning car's inner corners sweep inside its path.
WALKER_KERB_M = 1.2
#: Walking speeds (m/s) drawn per kind, and the drawn size (m) of each.
SPEEDS = {"pedestrian": (1.0, 1.6), "bicycle": (3.0, 5.0)}
SIZES = {"pedestrian": (0.5, 0.5), "bicycle": (1.8, 0.6)}


@dataclass
class Walker:
    """A pedestrian or cyclist walking a path at a constant speed."""

    id: int
    path: np.ndarray  # (P, 2)
    cum: np.ndarray  # (P,) cumulative length along the path
    speed: float
    s: float = 0.0
    xy: np.ndarray = field(default_factory=lambda: np.zeros(2))  # where it is now


class Walkers:
    """Every walker of a simulation: the ones walking, the ones drawn and waiting to appear, and
    when the next of each kind arrives."""

    def __init__(self, lmap: LaneletMap, cfg: TrafficConfig, rng: np.random.Generator) -> None:
        self.rng = rng
        self.rates = {"pedestrian": cfg.pedestrians_per_minute, "bicycle": cfg.bicycles_per_minute}
        self.walks = walk_paths(lmap)
        #: When the next walker of each kind arrives (s); inf on a map without walkways.
        self.next_arrival = {kind: rng.exponential(60.0 / max(rate, 1e-9)) if self.walks else np.inf
                             for kind, rate in self.rates.items()}
        self.walkers: list[Walker] = []
        #: Walkers drawn but not yet out: (kind, path, speed), waiting for their start to clear.
        self.arriving: list[tuple[str, np.ndarray, float]] = []

    def spawn(self, t: float, traffic: Traffic) -> None:
        """Walkers arrive at the rates of the config; one whose start a vehicle blocks (its
        footprint beside the start, or its path there and too fast to stop) arrives once it is
        clear, in the order drawn."""
        for kind, rate in self.rates.items():
            if t < self.next_arrival[kind]:
                continue
            self.next_arrival[kind] = t + self.rng.exponential(60.0 / max(rate, 1e-9))
            path = self.walks[int(self.rng.integers(len(self.walks)))]
            if self.rng.random() < 0.5:
                path = path[::-1]
            self.arriving.append((kind, path, self.rng.uniform(*SPEEDS[kind])))
        if not self.arriving:
            return
        blocked = self.start_blocked(np.array([walk[0] for _, walk, _ in self.arriving]), traffic)
        waiting = []
        for (kind, path, speed), block in zip(self.arriving, blocked, strict=True):
            if block:
                waiting.append((kind, path, speed))
                continue
            vid = traffic.new_agent(kind, *SIZES[kind])
            self.walkers.append(Walker(vid, path, cumulative_length(path), speed, xy=path[0]))
        self.arriving = waiting

    @staticmethod
    def start_blocked(starts: np.ndarray, traffic: Traffic) -> np.ndarray:
        """(M,) whether a walker may not appear at each start point (M, 2) now: a vehicle's side
        is within WALKER_KERB_M of it, or its path comes that near and it could no longer stop."""
        veh = traffic.veh
        if not len(veh):
            return np.zeros(len(starts), dtype=bool)
        in_path = traffic.path_distances(veh.length / 2, starts, WALKER_KERB_M) < traffic.stopping_m()[:, None]
        return (in_path | traffic.beside(starts)).any(axis=0)

    def move(self, traffic: Traffic) -> None:
        """Advance each walker along its path, except one whose next step would put it in the path
        of a vehicle that could no longer stop for it (it waits at the kerb; once in a path,
        it goes on and the vehicle waits); log where each is."""
        steps = self._steps()
        waits = self._waiting(steps, traffic)
        alive = []
        for w, wait, step in zip(self.walkers, waits, steps, strict=True):
            if not wait:
                w.s += w.speed * DT
            if w.s >= w.cum[-1]:
                continue
            # Walking on, it is where _steps put it (the same arc length, w.s < its end).
            p = resample_at(w.path, np.array([w.s, min(w.s + 0.5, w.cum[-1])]), w.cum) if wait else step
            w.xy = p[0]
            log = traffic.logs[w.id]
            log.x.append(float(p[0, 0]))
            log.y.append(float(p[0, 1]))
            log.psi.append(float(np.arctan2(p[1, 1] - p[0, 1], p[1, 0] - p[0, 0] + 1e-12)))
            log.v.append(0.0 if wait else w.speed)
            alive.append(w)
        self.walkers = alive

    def _steps(self) -> list[np.ndarray]:
        """Per walker (2, 2): where this step's walk would take it, and 0.5 m further on (its
        heading), along its path."""
        steps = []
        for w in self.walkers:
            s1 = min(w.s + w.speed * DT, w.cum[-1])
            steps.append(resample_at(w.path, np.array([s1, min(s1 + 0.5, w.cum[-1])]), w.cum))
        return steps

    def _waiting(self, steps: list[np.ndarray], traffic: Traffic) -> list[bool]:
        """Per walker, whether it waits this step (``steps``: from :meth:`_steps`)."""
        veh = traffic.veh
        if not self.walkers or not len(veh):
            return [False] * len(self.walkers)
        half = veh.length / 2
        here = np.array([w.xy for w in self.walkers])
        nxt = np.array([step[0] for step in steps])
        # In a path: within the room its vehicle keeps (that vehicle stops for the walker). A
        # walker does not step nearer than WALKER_KERB_M to the path of one that could no longer
        # stop, and one already in the path of such a vehicle walks on out of it, whatever else
        # passes: standing there would be the collision.
        m = len(here)
        both = traffic.path_distances(half, np.concatenate([here, nxt]),
                                      np.repeat([WALKER_CLEARANCE_M, WALKER_KERB_M], m))
        now_in, next_in = both[:, :m], both[:, m:]
        stopping = traffic.stopping_m()[:, None]
        cannot_stop = next_in < stopping
        clearing = (now_in < stopping).any(axis=0)
        # ... nor into the side of a vehicle passing by.
        return (((cannot_stop & np.isinf(now_in)) | traffic.beside(nxt)).any(axis=0) & ~clearing).tolist()


def walk_paths(lmap: LaneletMap) -> list[np.ndarray]:
    """Centrelines of the map's walkways, crosswalks and bicycle lanes (none: no walkers)."""
    kinds = {"walkway", "crosswalk", "bicycle_lane", "shared_walkway"}
    return [ll.centerline for ll in lmap.lanelets.values()
            if ll.subtype in kinds and len(ll.centerline) >= 2 and cumulative_length(ll.centerline)[-1] > 5.0]
