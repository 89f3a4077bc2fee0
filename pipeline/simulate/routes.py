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

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import shapely

from pipeline.geometry import cumulative_length, resample_at
from pipeline.maps.lanelet_map import LaneletMap

DS = 0.5  # m between route points
CLEARANCE = 3.3  # m: centrelines closer than this are a conflict (lanes are 3.5 m apart)
#: A long vehicle's swept corners reach further in turns: for pairs with a truck or bus, paths
#: that cross at an angle (not parallel lanes) conflict within this distance.
WIDE_CLEARANCE = 6.0
#: m: near-parallel centrelines (within 20 degrees) closer than this are a conflict (a merge).
PARALLEL_CLEARANCE = 2.2
#: m, the longest and widest truck or bus (length, width): on curves its corners swing out of its
#: lane, so for the wide zones two routes also meet where two such footprints on them would touch
#: (and for the close zones, where two of the largest cars' would).
LARGEST_TRUCK_M = (8.0, 2.5)
#: m, the longest and widest car: on the routes' tightest curves its steering lags the centreline.
LARGEST_CAR_M = (4.9, 1.95)
#: m added to each footprint's half-width and half-length for the steering's tracking error.
FOOTPRINT_MARGIN_M = 0.25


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


#: Contacts (separate meetings) of one route pair that get a zone each; any further ones join the
#: last. A route once round the generated roundabout meets one that enters and leaves beside it
#: four times (a merge and a split at each); with three, the last two were one zone of 30 m, for
#: which entering cars waited until the ring car had left it. The Conflicts keep only as many as
#: some pair has (one on the generated intersection).
MAX_CONTACTS = 6
#: The same for the wide zones (pairs with a truck or bus, whose decisions are taken once and
#: kept): split along the first route only and three at most, as before the car zones' split
#: along both routes, which was measured on gap acceptance (car pairs) only.
WIDE_MAX_CONTACTS = 3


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


@dataclass(frozen=True)
class DrivenPaths:
    """Where the largest car and the largest truck drive each route (``Traffic.solo_drive``): per
    route (M, 3) its centre's x, y and heading as it passes each route point; None where that
    vehicle does not drive the route (then its centreline stands in)."""

    car: list[np.ndarray | None]
    truck: list[np.ndarray | None]


def build_conflicts(lmap: LaneletMap, routes: list[Route], driven: DrivenPaths | None = None) -> Conflicts:
    """The zones of every route pair, from their points 1 m apart that come near each other:
    centrelines closer than a clearance, or footprints that touch where the vehicles drive
    (``driven``; without it, on the centrelines)."""
    none = no_conflicts(routes)
    close_zones = [none.enter, none.leave, none.priority]
    wide_zones = [none.wide_enter, none.wide_leave, none.wide_priority]
    points = _RoutePoints(routes, driven, none.lanelet_index)
    for a, b, pa, pb, close, wide in points.near_pairs():
        ra, rb = routes[a], routes[b]
        shared = set(ra.lanelets) & set(rb.lanelets)
        ma, mb = _free_mask(ra, shared), _free_mask(rb, shared)
        if not ma.any() or not mb.any():
            continue
        # Points both on lanelets the two share are car following's; a shared point meets a
        # free one only where that free one lies far from the shared lanelets (the routes come
        # back past each other), not just after they part.
        fa, fb = ma[pa], mb[pb]
        counted = (fa & fb) | (fa & _far_from_shared(ra, ma)[pa]) | (fb & _far_from_shared(rb, mb)[pb])
        for zones, near, car_pair in ((close_zones, close & counted, True), (wide_zones, wide & counted, False)):
            for k, (sa, sb) in enumerate(_contacts(ra.s[pa[near]], rb.s[pb[near]], car_pair)):
                _set_zone(zones, a, b, k, sa, sb, _priority(lmap, ra, sa.min(), rb, sb.min()))
    used = max(1, int(np.isfinite(close_zones[0]).any(axis=(0, 1)).sum()),
               int(np.isfinite(wide_zones[0]).any(axis=(0, 1)).sum()))
    return Conflicts(*(z[..., :used] for z in (*close_zones, *wide_zones)), none.lanelet_start, none.lanelet_index)


def no_conflicts(routes: list[Route]) -> Conflicts:
    """The routes' lanelet starts with no zone at all: what lone vehicles need
    (``Traffic.solo_drive``), which meet no one."""
    n = len(routes)
    shape = (n, n, MAX_CONTACTS)
    ids = sorted({lid for r in routes for lid in r.lanelets})
    index = {lid: k for k, lid in enumerate(ids)}
    starts = np.full((n, len(ids)), np.nan)
    for i, r in enumerate(routes):
        for lid, s0 in r.lanelet_start.items():
            starts[i, index[lid]] = s0
    zones = [np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(shape, dtype=bool)]
    wide = [np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(shape, dtype=bool)]
    return Conflicts(*zones, *wide, starts, index)


#: m between the route points compared for conflicts.
CONFLICT_STEP_M = 1.0
#: m, the farthest two compared points can be and still conflict: two of the largest trucks'
#: footprints touching, with 0.5 m each for their centres being off the centreline.
CONFLICT_REACH_M = float(np.hypot(*LARGEST_TRUCK_M)) + 2 * FOOTPRINT_MARGIN_M + 1.0


class _RoutePoints:
    """Every route's points ``CONFLICT_STEP_M`` apart in one array, with the largest car's and
    truck's poses at each, and the pairs of them on different routes within ``CONFLICT_REACH_M``."""

    def __init__(self, routes: list[Route], driven: DrivenPaths | None, column: dict[int, int]) -> None:
        self.step = max(1, round(CONFLICT_STEP_M / DS))
        picked = [np.arange(0, len(r.s), self.step) for r in routes]
        self.route = np.concatenate([np.full(len(k), r) for r, k in enumerate(picked)])
        self.local = np.concatenate(picked)  # index into its route's points
        self.first = np.concatenate([[0], np.cumsum([len(k) for k in picked])])
        self.xy = np.concatenate([r.xy[k] for r, k in zip(routes, picked, strict=True)])
        self.heading = np.concatenate([r.heading[k] for r, k in zip(routes, picked, strict=True)])
        centreline = [np.column_stack([r.xy, r.heading]) for r in routes]

        def at_points(paths: list[np.ndarray | None] | None) -> np.ndarray:
            chosen = [p if p is not None else c for p, c in zip(paths or centreline, centreline, strict=True)]
            return np.concatenate([p[k] for p, k in zip(chosen, picked, strict=True)])

        self.car = at_points(driven.car if driven else None)  # (P, 3)
        self.truck = at_points(driven.truck if driven else None)
        # Which lanelet each point lies on (``column``: the Conflicts' lanelet index), and which
        # lanelets each route uses (to tell the points two routes share from the free ones).
        self.uses = np.zeros((len(routes), len(column)), dtype=bool)
        lane = []
        for r, (route, k) in enumerate(zip(routes, picked, strict=True)):
            cols = np.array([column[lid] for lid in route.lanelets])
            self.uses[r, cols] = True
            lane.append(cols[route.point_lanelet[k]])
        self.lanelet = np.concatenate(lane)

    def near_pairs(self) -> Iterator[tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """(a, b, pa, pb, close, wide) for each route pair a < b with points too near each other
        (``_too_near``), at least one of each pair on a lanelet the other route does not use:
        pairwise indices into a's and b's points, in order of a's point, then b's, and which
        pairs are too near for two cars (close) and for a pair with a long vehicle (wide)."""
        i, j = self._candidates()
        close, wide = self._too_near(i, j)
        keep = close | wide
        i, j, close, wide = i[keep], j[keep], close[keep], wide[keep]
        order = np.lexsort((j, i, self.route[j], self.route[i]))
        i, j, close, wide = i[order], j[order], close[order], wide[order]
        pair = self.route[i] * len(self.first) + self.route[j]
        for part in np.split(np.arange(len(i)), np.flatnonzero(np.diff(pair)) + 1):
            if len(part):
                pi, pj = i[part], j[part]
                yield (int(self.route[pi[0]]), int(self.route[pj[0]]), self.local[pi], self.local[pj], close[part],
                       wide[part])

    def _candidates(self) -> tuple[np.ndarray, np.ndarray]:
        """(P,) twice: the points i of route a and j of route b > a within CONFLICT_REACH_M of
        each other, at least one of the two on a lanelet the other route does not use.

        A pair whose two points both lie on lanelets both routes use is car following's, never a
        conflict (build_conflicts counts none of them). On a roundabout's ring those are many
        (420,000 of the 1.1 million pairs within reach on the generated one), so they are never
        queried: per route pair, a's free points against all of b's, then b's free points
        against a's others (route pairs whose bounding boxes lie farther apart are skipped)."""
        pts = shapely.points(self.xy)
        n = len(self.first) - 1
        spans = [slice(self.first[r], self.first[r + 1]) for r in range(n)]
        trees = [shapely.STRtree(pts[span]) for span in spans]
        lo = np.array([self.xy[span].min(axis=0) for span in spans]) - CONFLICT_REACH_M
        hi = np.array([self.xy[span].max(axis=0) for span in spans])
        boxes_near = np.all((lo[:, None] <= hi[None, :]) & (lo[None, :] <= hi[:, None]), axis=2)  # (R, R)
        found_i, found_j = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
        for a, b in zip(*np.nonzero(np.triu(boxes_near, 1)), strict=True):
            free_a = ~self.uses[b, self.lanelet[spans[a]]]
            free_b = ~self.uses[a, self.lanelet[spans[b]]]
            from_a = np.flatnonzero(free_a)
            qa, qb = trees[b].query(pts[spans[a]][from_a], predicate="dwithin", distance=CONFLICT_REACH_M)
            from_b = np.flatnonzero(free_b)
            rb, ra = trees[a].query(pts[spans[b]][from_b], predicate="dwithin", distance=CONFLICT_REACH_M)
            shared = ~free_a[ra]  # b's free points against a's points on lanelets both use
            found_i += [self.first[a] + from_a[qa], self.first[a] + ra[shared]]
            found_j += [self.first[b] + qb, self.first[b] + from_b[rb[shared]]]
        return np.concatenate(found_i), np.concatenate(found_j)

    def _too_near(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P,) twice: whether points ``i`` and ``j`` (pairwise, of different routes) are too near
        for two cars (close) and for a pair with a long vehicle (wide)."""
        d = np.linalg.norm(self.xy[i] - self.xy[j], axis=1)
        cos = np.cos(self.heading[i] - self.heading[j])
        crossing = np.abs(cos) < np.cos(np.radians(20))
        # Side by side (same or opposite direction), only centrelines closer than two cars'
        # widths meet: adjacent lanes of 3.0-3.3 m, common on real maps, do not. A truck or bus,
        # up to 2.5 m wide, meets them. Where the steering lags a tight curve, or a truck's corners
        # swing into the oncoming lane, the footprints' test on the paths they drive finds more.
        close = (d < PARALLEL_CLEARANCE) | ((d < CLEARANCE) & crossing)
        test = np.flatnonzero(~close & _within_touch(self.car[i], self.car[j], LARGEST_CAR_M))
        close[test] = _boxes_touch(self.car[i[test]], self.car[j[test]], LARGEST_CAR_M)
        wide = close | (d < CLEARANCE) | ((d < WIDE_CLEARANCE) & crossing)
        # Trucks beside oncoming lanes only: beside traffic of their own direction (merges,
        # adjacent lanes) car following and the merge zones keep them apart.
        test = np.flatnonzero(~wide & (cos < 0) & _within_touch(self.truck[i], self.truck[j], LARGEST_TRUCK_M))
        wide[test] = _boxes_touch(self.truck[i[test]], self.truck[j[test]], LARGEST_TRUCK_M)
        return close, wide


def _within_touch(a: np.ndarray, b: np.ndarray, size: tuple[float, float]) -> np.ndarray:
    """(P,) whether poses ``a`` and ``b`` (P, 3) are near enough for footprints of ``size`` (with
    FOOTPRINT_MARGIN_M) to touch: centres within two half-diagonals. Only these need
    ``_boxes_touch``, which gives False for all others (the slack covers its rounding)."""
    reach = float(np.hypot(*(np.array(size) + 2 * FOOTPRINT_MARGIN_M))) + 1e-6
    return np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]) <= reach


def _boxes_touch(a: np.ndarray, b: np.ndarray, size: tuple[float, float]) -> np.ndarray:
    """(P,) whether footprints of ``size`` (length, width, plus FOOTPRINT_MARGIN_M all round) at
    poses ``a`` and ``b`` (P, 3: centre x, y, heading) overlap: the separating axis test. Two
    boxes of one size project onto either box's long axis with the same radius (and lateral)."""
    half_l, half_w = np.array(size) / 2 + FOOTPRINT_MARGIN_M
    c, s = np.abs(np.cos(a[:, 2] - b[:, 2])), np.abs(np.sin(a[:, 2] - b[:, 2]))
    reach_long = half_l * (1 + c) + half_w * s
    reach_lat = half_w * (1 + c) + half_l * s
    gx, gy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    touch = np.ones(len(a), dtype=bool)
    for h in (a[:, 2], b[:, 2]):
        cos, sin = np.cos(h), np.sin(h)
        touch &= (np.abs(gx * cos + gy * sin) <= reach_long) & (np.abs(gy * cos - gx * sin) <= reach_lat)
    return touch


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


#: m within which two meetings crossed in opposite orders along the two routes are one zone (a
#: vehicle pair looks at one zone at a time; on a roundabout crossed meetings lie 30 m and more
#: apart and are passed one after the other).
CROSSED_JOIN_M = 15.0
#: Close points of two routes further apart than this along the first route are separate contacts.
CONTACT_GAP_M = 5.0


def _contacts(at_a: np.ndarray, at_b: np.ndarray, car_pair: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """Arc lengths on routes a and b of the close point pairs (pairwise ``at_a``, ``at_b``, in
    order of a's point, then b's) of each contact of a with b, in order along a (at most
    MAX_CONTACTS, WIDE_MAX_CONTACTS for the wide zones; further ones join the last). Where two
    routes meet twice (touch at a roundabout's entry and again at its exit, or cross and later
    merge) each meeting is its own zone: one zone spanning both would make a wait for b along
    everything in between. For a pair of cars (``car_pair``) that holds seen along either route;
    the wide zones of a pair with a truck, whose decisions are kept, split along a only."""
    if not len(at_a):
        return []
    meetings = _gaps_apart(at_a, np.arange(len(at_a)))
    if car_pair:
        # ... and apart along b: a route that passes one place twice (a U-turn round a roundabout
        # passes its own arm's entry and exit, side by side) meets a route there twice. As one
        # zone, the U-turn waited at its entry for the ring to be clear of that route all the
        # way round to its exit (100 m), and the arm behind it queued.
        meetings = sorted((m for along_a in meetings for m in _gaps_apart(at_b, along_a)),
                          key=lambda m: (at_a[m].min(), at_b[m].min()))
    meetings = _in_one_order(meetings, at_a, at_b)
    limit = MAX_CONTACTS if car_pair else WIDE_MAX_CONTACTS
    if len(meetings) > limit:
        meetings[limit - 1:] = [np.sort(np.concatenate(meetings[limit - 1:]))]
    return [(at_a[m], at_b[m]) for m in meetings]


def _in_one_order(meetings: list[np.ndarray], at_a: np.ndarray, at_b: np.ndarray) -> list[np.ndarray]:
    """``meetings`` (index arrays, in order along a), two of them joined where a meets them in one
    order and b in the other, within CROSSED_JOIN_M along both: a pair of vehicles looks at one
    zone at a time, the next that both still have to clear, so each of two such meetings
    (Frankenburg: a at 91-103 m meets b at 192-204 m, a at 108 m meets b at 183 m) was the other's
    blind spot, and two cars collided there."""
    out = list(meetings)
    k = 0
    while k < len(out):
        for j in range(k + 1, len(out)):
            m, n = out[k], out[j]
            a_first = at_a[m].max() < at_a[n].min() or at_a[n].max() < at_a[m].min()
            b_first = at_b[m].max() < at_b[n].min() or at_b[n].max() < at_b[m].min()
            crossed = a_first and b_first and (at_a[m].max() < at_a[n].min()) != (at_b[m].max() < at_b[n].min())
            if crossed and _apart(at_a[m], at_a[n]) < CROSSED_JOIN_M and _apart(at_b[m], at_b[n]) < CROSSED_JOIN_M:
                out[k] = np.sort(np.concatenate([m, n]))
                del out[j]
                k = -1  # join again from the start: the joined one may cross another
                break
        k += 1
    return out


def _apart(x: np.ndarray, y: np.ndarray) -> float:
    """m between two sets of arc lengths on one route (0 where they overlap)."""
    return float(max(0.0, x.min() - y.max(), y.min() - x.max()))


def _gaps_apart(at: np.ndarray, part: np.ndarray) -> list[np.ndarray]:
    """The indices ``part`` (in ascending order) split where their arc lengths ``at[part]``, in
    order, lie more than CONTACT_GAP_M apart; each piece in ascending order."""
    order = part[np.argsort(at[part], kind="stable")]
    pieces = np.split(order, np.flatnonzero(np.diff(at[order]) > CONTACT_GAP_M) + 1)
    return [np.sort(piece) for piece in pieces]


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
    on_shared = np.isin(np.asarray(route.lanelets), list(shared))
    return ~on_shared[route.point_lanelet]
