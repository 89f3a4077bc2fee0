"""Routes through a lanelet graph and the conflicts between them, precomputed once per map.

A route is a sequence of drivable lanelets from an entry (no predecessor) to an exit (no
successor), its centreline resampled every ``DS`` metres with heading, curvature and a speed
profile (speed limit, lateral-acceleration limit on curves, braking ahead of them). Two routes
conflict where their not-shared parts come closer than a vehicle's width (crossings, merges,
tight parallel turns), including just after two routes diverge. Who yields at a
conflict comes from the map's right_of_way regulatory elements, else the straighter approach
has priority, else first come first served.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import cumulative_length, resample_at
from pipeline.lanelet_map import LaneletMap

DS = 0.5  # m between route points
CLEARANCE = 3.3  # m: centrelines closer than this are a conflict (lanes are 3.5 m apart)
#: A long vehicle's swept corners reach further in turns: for pairs with a truck or bus, paths
#: that cross at an angle (not parallel lanes) conflict within this distance.
WIDE_CLEARANCE = 6.0
#: m: near-parallel centrelines (within 20 degrees) closer than this are a conflict (a merge).
PARALLEL_CLEARANCE = 2.2


@dataclass
class Route:
    lanelets: list[int]
    xy: np.ndarray  # (M, 2)
    s: np.ndarray  # (M,)
    heading: np.ndarray
    curvature: np.ndarray
    speed: np.ndarray  # speed profile, m/s
    lanelet_start: dict[int, float]  # lanelet id -> s where it starts on this route
    point_lanelet: np.ndarray  # (M,) index into ``lanelets``

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def turn(self) -> float:
        """Absolute heading change from start to end, rad."""
        return float(abs(np.unwrap(self.heading)[-1] - self.heading[0]))


def _enumerate(lmap: LaneletMap, max_routes_per_entry: int = 40, max_lanelets: int = 40) -> list[list[int]]:
    drivable = {i for i, ll in lmap.lanelets.items() if ll.drivable}
    succ = {i: [j for j in lmap.successors.get(i, []) if j in drivable] for i in drivable}
    has_pred = {j for i in drivable for j in succ[i]}
    out: list[list[int]] = []
    for entry in sorted(drivable - has_pred):
        found: list[list[int]] = []
        stack = [[entry]]
        while stack and len(found) < max_routes_per_entry:
            path = stack.pop()
            nxt = [j for j in succ[path[-1]] if j not in path]
            if not succ[path[-1]]:
                found.append(path)
            elif len(path) < max_lanelets:
                stack.extend([*path, j] for j in reversed(nxt))
        out.extend(found)
    return out


def _smooth(v: np.ndarray, n: int) -> np.ndarray:
    k = np.ones(2 * n + 1) / (2 * n + 1)
    return np.convolve(np.pad(v, n, mode="edge"), k, mode="valid")


def build_route(lmap: LaneletMap, lanelets: list[int], speed_limit: float, lat_acc: float, decel: float) -> Route:
    pieces, starts, owner = [], {}, []
    offset = 0.0
    for k, lid in enumerate(lanelets):
        c = lmap.lanelets[lid].centerline
        if pieces:
            c = c[1:] if np.allclose(c[0], pieces[-1][-1]) else c
        cum = cumulative_length(np.concatenate([pieces[-1][-1:], c])) if pieces else cumulative_length(c)
        starts[lid] = offset
        offset += cum[-1]
        pieces.append(c)
        owner.append((offset, k))
    raw = np.concatenate(pieces)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(raw, axis=0), axis=1) > 1e-6])
    raw = raw[keep]
    total = cumulative_length(raw)[-1]
    s = np.arange(0.0, total, DS)
    xy = resample_at(raw, s)
    d = np.gradient(xy, axis=0)
    heading = np.arctan2(_smooth(d[:, 1], 2), _smooth(d[:, 0], 2))
    curv = _smooth(np.gradient(np.unwrap(heading)) / DS, 4)
    v = np.minimum(speed_limit, np.sqrt(lat_acc / np.maximum(np.abs(curv), 1e-4)))
    for i in range(len(v) - 2, -1, -1):  # brake ahead of curves
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel * DS))
    ends = np.array([e for e, _ in owner])
    point_lanelet = np.searchsorted(ends, s, side="right").clip(0, len(lanelets) - 1)
    return Route(lanelets, xy, s, heading, curv, v, starts, point_lanelet)


def build_routes(lmap: LaneletMap, speed_limit: float, lat_acc: float = 2.2, decel: float = 1.5,
                 min_length: float = 30.0) -> list[Route]:
    routes = [build_route(lmap, r, speed_limit, lat_acc, decel) for r in _enumerate(lmap)]
    return [r for r in routes if r.length >= min_length]


#: Contacts (separate meetings) of one route pair that get a zone each; any further ones join the last.
MAX_CONTACTS = 3


@dataclass
class Conflicts:
    """Per ordered route pair (a, b) and contact k (up to MAX_CONTACTS places where the two
    routes meet, in order along the lower-numbered route, the same k seen from both): a's zone
    [enter, leave] in a's arc length (NaN: none) and whether a has priority over b there."""

    enter: np.ndarray  # (R, R, Z)
    leave: np.ndarray
    priority: np.ndarray  # bool (R, R, Z)
    #: The same for pairs involving a long vehicle (WIDE_CLEARANCE): zones at least as large.
    wide_enter: np.ndarray
    wide_leave: np.ndarray
    wide_priority: np.ndarray
    #: (R, L): where lanelet l starts on route r (NaN if not on it), for car-following.
    lanelet_start: np.ndarray
    lanelet_index: dict[int, int]

    def subset(self, keep: np.ndarray) -> Conflicts:
        """The conflicts among the routes ``keep`` (indices, in order): what ``build_conflicts``
        gives for those routes alone, since every zone depends on its two routes only."""
        pair = np.ix_(keep, keep)
        return Conflicts(self.enter[pair], self.leave[pair], self.priority[pair], self.wide_enter[pair],
                         self.wide_leave[pair], self.wide_priority[pair], self.lanelet_start[keep],
                         self.lanelet_index)


def _approach_turn(route: Route, s_at: float, window: float = 20.0) -> float:
    i1 = int(np.searchsorted(route.s, s_at))
    i0 = int(np.searchsorted(route.s, s_at - window))
    h = np.unwrap(route.heading[i0: max(i1, i0 + 1) + 1])
    return float(abs(h[-1] - h[0]))


def _lanelets_near(route: Route, s_at: float, back: float = 8.0) -> set[int]:
    """Lanelets of the route at ``s_at`` and up to ``back`` metres before it."""
    i0, i1 = np.searchsorted(route.s, [s_at - back, s_at])
    return {route.lanelets[k] for k in route.point_lanelet[i0: i1 + 1]}


def _priority_from_map(lmap: LaneletMap, a: Route, sa: float, b: Route, sb: float) -> int:
    """+1 if a right_of_way element gives a (on its lanelets at the conflict) priority over b,
    -1 for the reverse, 0 if no element says."""
    la, lb = _lanelets_near(a, sa), _lanelets_near(b, sb)
    for prio, yld in lmap.right_of_way:
        if la & prio and lb & yld and not la & yld:
            return 1
        if lb & prio and la & yld and not lb & yld:
            return -1
    return 0


def build_conflicts(lmap: LaneletMap, routes: list[Route]) -> Conflicts:
    n = len(routes)
    shape = (n, n, MAX_CONTACTS)
    close_zones = [np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(shape, dtype=bool)]
    wide_zones = [np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(shape, dtype=bool)]
    ids = sorted({lid for r in routes for lid in r.lanelets})
    index = {lid: k for k, lid in enumerate(ids)}
    starts = np.full((n, len(ids)), np.nan)
    for i, r in enumerate(routes):
        for lid, s0 in r.lanelet_start.items():
            starts[i, index[lid]] = s0
    step = max(1, round(1.0 / DS))  # compare points 1 m apart
    for a in range(n):
        for b in range(a + 1, n):
            ra, rb = routes[a], routes[b]
            shared = set(ra.lanelets) & set(rb.lanelets)
            ma, mb = _free_mask(ra, shared), _free_mask(rb, shared)
            if not ma.any() or not mb.any():
                continue
            ia, ib = np.arange(0, len(ma), step), np.arange(0, len(mb), step)
            fa, fb = ma[ia], mb[ib]
            # Points both on lanelets the two share are car following's; a shared point meets a
            # free one only where that free one lies far from the shared lanelets (the routes
            # come back past each other), not just after they part.
            far_a, far_b = _far_from_shared(ra, ma)[ia], _far_from_shared(rb, mb)[ib]
            counted = (fa[:, None] & fb[None, :]) | (fa & far_a)[:, None] | (fb & far_b)[None, :]
            d = np.linalg.norm(ra.xy[ia][:, None] - rb.xy[ib][None], axis=2)
            d = np.where(counted, d, np.inf)
            angle = np.abs(np.cos(ra.heading[ia][:, None] - rb.heading[ib][None]))
            crossing = angle < np.cos(np.radians(20))
            # Side by side (same or opposite direction), only centrelines closer than two cars'
            # widths meet: adjacent lanes of 3.0-3.3 m, common on real maps, do not (a truck or
            # bus, up to 2.5 m wide and swinging out, does meet them).
            close = (d < PARALLEL_CLEARANCE) | ((d < CLEARANCE) & crossing)
            wide = (d < CLEARANCE) | ((d < WIDE_CLEARANCE) & crossing)
            for zones, near in ((close_zones, close), (wide_zones, wide)):
                for k, (sa, sb) in enumerate(_contacts(ra.s[ia], rb.s[ib], near)):
                    _set_zone(zones, a, b, k, sa, sb, _priority(lmap, ra, sa.min(), rb, sb.min()))
    return Conflicts(*close_zones, *wide_zones, starts, index)


def _set_zone(zones: list[np.ndarray], a: int, b: int, k: int, sa: np.ndarray, sb: np.ndarray, rule: int) -> None:
    """Contact k of routes a and b: a's zone from a's arc lengths ``sa``, b's from ``sb``."""
    enter, leave, priority = zones
    enter[a, b, k], leave[a, b, k] = sa.min(), sa.max()
    enter[b, a, k], leave[b, a, k] = sb.min(), sb.max()
    priority[a, b, k], priority[b, a, k] = rule > 0, rule < 0


def _priority(lmap: LaneletMap, ra: Route, sa: float, rb: Route, sb: float) -> int:
    """+1: a goes first at the contact reached at ``sa`` / ``sb``; -1: b; 0: neither. The map's
    right_of_way elements decide, else the straighter approach (the one turning less)."""
    rule = _priority_from_map(lmap, ra, sa, rb, sb)
    if rule == 0:
        ta, tb = _approach_turn(ra, sa), _approach_turn(rb, sb)
        rule = 1 if ta + 0.25 < tb else (-1 if tb + 0.25 < ta else 0)
    return rule


#: Close points of two routes further apart than this along the first route are separate contacts.
CONTACT_GAP_M = 5.0


def _contacts(sa: np.ndarray, sb: np.ndarray, close: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Arc lengths on routes a and b of the close point pairs (``close`` (A, B) over sampled
    points at ``sa``, ``sb``) of each contact of a with b, in order along a (at most
    MAX_CONTACTS; further ones join the last). Where two routes meet twice (touch at a
    roundabout's entry and again at its exit, or cross and later merge) each meeting is its
    own zone: one zone spanning both would make a wait for b along everything in between."""
    pa, pb = np.nonzero(close)
    if not len(pa):
        return []
    at_a = sa[pa]
    order = np.argsort(at_a, kind="stable")
    breaks = np.flatnonzero(np.diff(at_a[order]) > CONTACT_GAP_M)[: MAX_CONTACTS - 1] + 1
    return [(at_a[part], sb[pb[part]]) for part in np.split(order, breaks)]


#: m along a route from the lanelets it shares with another beyond which it meets that one anew.
REMEET_M = 30.0


def _far_from_shared(route: Route, free: np.ndarray) -> np.ndarray:
    """(M,) the route's points more than REMEET_M along it from any of its shared points."""
    shared_s = route.s[~free]
    if not len(shared_s):
        return np.ones(len(free), dtype=bool)
    k = np.searchsorted(shared_s, route.s)
    left, right = shared_s[np.clip(k - 1, 0, len(shared_s) - 1)], shared_s[np.clip(k, 0, len(shared_s) - 1)]
    return np.minimum(np.abs(route.s - left), np.abs(route.s - right)) > REMEET_M


def _free_mask(route: Route, shared: set[int]) -> np.ndarray:
    """Points not on lanelets both routes share (car following handles those)."""
    return np.array([route.lanelets[k] not in shared for k in route.point_lanelet])
