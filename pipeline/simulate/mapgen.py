"""Lanelet2 maps the project generates itself: a four-way intersection, a two-lane roundabout and
a T-junction whose side road merges into the main road.

Geometry is built in a local metric frame and written as lat/lon through the inverse of UTM
zone 32 around an origin near the inD locations, so the simulated recordings exercise exactly
the projection path of real inD data. Lanes are 3.5 m wide; arms end in curbstones; turns are
cubic Bezier curves between the lanes they join (real curvature, tangent at both ends); the
centre line of a two-way arm is one way shared by both directions (so one lanelet uses it
inverted, as in real maps); right_of_way regulatory elements say who yields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lxml import etree
from pyproj import Transformer

from pipeline.staging.datasets.ind import UTM_ZONE

LANE = 3.5
#: Local origin of the generated maps: a point in Aachen (UTM 32N), like the inD locations.
GENERATED_ORIGIN_UTM = (296000.0, 5628600.0)
GENERATED_PX_TO_METER = 0.00814636091724916


@dataclass
class MapBuilder:
    """Nodes, ways and relations in a local metric frame, written as a Lanelet2 OSM file."""

    nodes: dict[int, tuple[float, float]] = field(default_factory=dict)
    ways: dict[int, tuple[list[int], dict[str, str]]] = field(default_factory=dict)
    relations: dict[int, tuple[list[tuple[str, int, str]], dict[str, str]]] = field(default_factory=dict)
    _next: int = 1000

    def _id(self) -> int:
        self._next += 1
        return self._next

    def node(self, x: float, y: float) -> int:
        nid = self._id()  # one id sequence for all element types, as lanelet2 expects
        self.nodes[nid] = (x, y)
        return nid

    def polyline(self, pts: np.ndarray, tags: dict[str, str], start: int | None = None, end: int | None = None) -> int:
        """A way through ``pts``; its first/last node may be existing nodes ``start``/``end``."""
        ids = [self.node(float(x), float(y)) for x, y in pts[1 if start else 0: len(pts) - 1 if end else len(pts)]]
        ids = ([start] if start else []) + ids + ([end] if end else [])
        way = self._id()
        self.ways[way] = (ids, tags)
        return way

    def first(self, way: int) -> int:
        return self.ways[way][0][0]

    def last(self, way: int) -> int:
        return self.ways[way][0][-1]

    def xy(self, node: int) -> np.ndarray:
        return np.array(self.nodes[node])

    def lanelet(self, left: int, right: int, subtype: str = "road", one_way: bool = True) -> int:
        rel = self._id()
        self.relations[rel] = ([("way", left, "left"), ("way", right, "right")], {
            "type": "lanelet", "subtype": subtype, "location": "urban", "region": "de",
            "one_way": "yes" if one_way else "no",
        })
        return rel

    def right_of_way(self, priority: list[int], yielding: list[int]) -> int:
        rel = self._id()
        members = [("relation", i, "right_of_way") for i in priority] + [("relation", i, "yield") for i in yielding]
        self.relations[rel] = (members, {"type": "regulatory_element", "subtype": "right_of_way"})
        for lid in priority + yielding:
            self.relations[lid][0].append(("relation", rel, "regulatory_element"))
        return rel

    def write(self, path: Path, origin_utm: tuple[float, float] = GENERATED_ORIGIN_UTM) -> None:
        inv = Transformer.from_crs(f"EPSG:{32600 + UTM_ZONE}", "EPSG:4326", always_xy=True)
        ids = list(self.nodes)
        xy = np.array([self.nodes[i] for i in ids])
        lon, lat = inv.transform(xy[:, 0] + origin_utm[0], xy[:, 1] + origin_utm[1])
        root = etree.Element("osm", version="0.6", generator="starnet-simulate")
        for i, la, lo in zip(ids, lat, lon, strict=True):
            etree.SubElement(root, "node", id=str(i), visible="true", version="1", lat=f"{la:.11f}", lon=f"{lo:.11f}")
        for wid, (ids, tags) in self.ways.items():
            way = etree.SubElement(root, "way", id=str(wid), visible="true", version="1")
            for n in ids:
                etree.SubElement(way, "nd", ref=str(n))
            for k, v in tags.items():
                etree.SubElement(way, "tag", k=k, v=v)
        for rid, (members, tags) in self.relations.items():
            rel = etree.SubElement(root, "relation", id=str(rid), visible="true", version="1")
            for typ, ref, role in members:
                etree.SubElement(rel, "member", type=typ, ref=str(ref), role=role)
            for k, v in tags.items():
                etree.SubElement(rel, "tag", k=k, v=v)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8"))


CURB = {"type": "curbstone", "subtype": "high"}
LINE = {"type": "line_thin", "subtype": "dashed"}
SOLID = {"type": "line_thin", "subtype": "solid"}
VIRTUAL = {"type": "virtual"}


def bezier(p0: np.ndarray, d0: np.ndarray, p1: np.ndarray, d1: np.ndarray, spacing: float = 1.5) -> np.ndarray:
    """Cubic Bezier from p0 (leaving along unit d0) to p1 (arriving along unit d1)."""
    chord = float(np.linalg.norm(p1 - p0))
    k = chord * 0.42
    c0, c1 = p0 + k * d0, p1 - k * d1
    n = max(3, int(np.ceil(chord * 1.3 / spacing)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * c0 + 3 * (1 - t) * t**2 * c1 + t**3 * p1


def _line(a: np.ndarray, b: np.ndarray, spacing: float = 5.0) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


@dataclass
class _Arm:
    """A two-way road arm; ways stored pointing inwards (towards the junction)."""

    u: np.ndarray  # unit vector from the centre outwards
    major: bool
    centre: int = 0
    curb_in: int = 0  # right bound of the incoming lane
    curb_out: int = 0  # right bound of the outgoing lane (stored inwards: inverted for that lanelet)
    incoming: int = 0
    outgoing: int = 0


def _arm(b: MapBuilder, angle_deg: float, r_start: float, length: float, major: bool) -> _Arm:
    a = np.radians(angle_deg)
    u = np.array([np.cos(a), np.sin(a)])
    n_ccw = np.array([-u[1], u[0]])  # incoming lane lies on the counter-clockwise side
    far, near = u * (r_start + length), u * r_start
    arm = _Arm(u, major)
    arm.centre = b.polyline(_line(far, near), SOLID if major else LINE)
    arm.curb_in = b.polyline(_line(far + LANE * n_ccw, near + LANE * n_ccw), CURB)
    arm.curb_out = b.polyline(_line(far - LANE * n_ccw, near - LANE * n_ccw), CURB)
    arm.incoming = b.lanelet(arm.centre, arm.curb_in)
    arm.outgoing = b.lanelet(arm.centre, arm.curb_out)
    return arm


def junction(angles: list[float], majors: list[bool], r_box: float = 14.0, length: float = 70.0) -> MapBuilder:
    """A priority junction: two-way arms at ``angles``; minor arms yield to major ones."""
    b = MapBuilder()
    arms = [_arm(b, ang, r_box, length, major) for ang, major in zip(angles, majors, strict=True)]
    order = np.argsort(angles)
    nxt = {int(order[k]): int(order[(k + 1) % len(order)]) for k in range(len(order))}
    connectors: dict[int, list[int]] = {i: [] for i in range(len(arms))}
    for i, a in enumerate(arms):
        for j, c in enumerate(arms):
            if i == j:
                continue
            left_pts = bezier(b.xy(b.last(a.centre)), -a.u, b.xy(b.last(c.centre)), c.u)
            right_pts = bezier(b.xy(b.last(a.curb_in)), -a.u, b.xy(b.last(c.curb_out)), c.u)
            right_turn = nxt[i] == j
            left = b.polyline(left_pts, VIRTUAL, b.last(a.centre), b.last(c.centre))
            right = b.polyline(right_pts, CURB if right_turn else VIRTUAL, b.last(a.curb_in), b.last(c.curb_out))
            connectors[i].append(b.lanelet(left, right))
    major = [lid for i, a in enumerate(arms) if a.major for lid in [a.incoming, *connectors[i]]]
    minor = [lid for i, a in enumerate(arms) if not a.major for lid in [a.incoming, *connectors[i]]]
    if major and minor:
        b.right_of_way(major, minor)
    return b


def intersection() -> MapBuilder:
    """Four-way urban intersection; the east-west road has priority."""
    return junction([0.0, 90.0, 180.0, 270.0], [True, False, True, False])


def merge() -> MapBuilder:
    """T-junction: the side road from the south joins (and merges into) the east-west main road."""
    return junction([0.0, 180.0, 270.0], [True, True, False], r_box=12.0, length=80.0)


def _arc(radius: float, a0: float, a1: float, spacing: float = 2.0) -> np.ndarray:
    n = max(2, int(np.ceil(abs(a1 - a0) * radius / spacing)) + 1)
    a = np.linspace(a0, a1, n)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a)])


def _ring_connectors(b: MapBuilder, arm: _Arm, entry_nodes: list[int], entry_cut: float, exit_nodes: list[int],
                     exit_cut: float, outer: bool) -> tuple[int, int]:
    """The lanelets from an arm into one ring lane (its (left, right) nodes at ``entry_cut``) and
    out of it back to the arm (at ``exit_cut``); the outer lane's right bounds are curbs."""
    curb = CURB if outer else VIRTUAL
    tan_e = np.array([-np.sin(entry_cut), np.cos(entry_cut)])
    tan_x = np.array([-np.sin(exit_cut), np.cos(exit_cut)])
    lnode, rnode = entry_nodes
    left = b.polyline(bezier(b.xy(b.last(arm.centre)), -arm.u, b.xy(lnode), tan_e), VIRTUAL, b.last(arm.centre), lnode)
    right = b.polyline(bezier(b.xy(b.last(arm.curb_in)), -arm.u, b.xy(rnode), tan_e), curb, b.last(arm.curb_in), rnode)
    entry = b.lanelet(left, right)
    lnode, rnode = exit_nodes
    left = b.polyline(bezier(b.xy(lnode), tan_x, b.xy(b.last(arm.centre)), arm.u), VIRTUAL, lnode, b.last(arm.centre))
    right = b.polyline(bezier(b.xy(rnode), tan_x, b.xy(b.last(arm.curb_out)), arm.u), curb, rnode,
                       b.last(arm.curb_out))
    return entry, b.lanelet(left, right)


def roundabout(r_island: float = 12.5, n_arms: int = 4, spread_deg: float = 24.0, length: float = 70.0,
               lanes: int = 2, jitter_deg: tuple[float, ...] = ()) -> MapBuilder:
    """A roundabout of ``lanes`` ring lanes (counter-clockwise) with single-lane two-way arms, the
    k-th arm at 360 k / n_arms degrees plus ``jitter_deg[k]``; the ring has priority."""
    b = MapBuilder()
    radii = tuple(r_island + LANE * k for k in range(lanes + 1))  # island curb, lane dividers, outer curb
    r_arm = radii[-1] + 7.0
    arm_angles = [360.0 * k / n_arms + (jitter_deg[k] if k < len(jitter_deg) else 0.0) for k in range(n_arms)]
    arms = [_arm(b, ang, r_arm, length, True) for ang in arm_angles]
    delta = np.radians(spread_deg)
    # Ring cut points, counter-clockwise: exit (angle - delta) then entry (angle + delta) of each arm.
    cuts = sorted([np.radians(a) - delta for a in arm_angles] + [np.radians(a) + delta for a in arm_angles])
    cuts = [c % (2 * np.pi) for c in cuts]
    cuts.sort()
    entry_of = {k: (np.radians(a) + delta) % (2 * np.pi) for k, a in enumerate(arm_angles)}
    exit_of = {k: (np.radians(a) - delta) % (2 * np.pi) for k, a in enumerate(arm_angles)}
    # One node per radius per cut, shared by the ring lanelets and the connectors.
    cut_nodes = {i: [b.node(*(r * np.array([np.cos(c), np.sin(c)]))) for r in radii] for i, c in enumerate(cuts)}
    ring: dict[tuple[int, int], int] = {}  # (cut index where it starts, lane 0 innermost) -> lanelet
    outer = lanes  # index of the outer curb in radii
    for i, c0 in enumerate(cuts):
        c1 = cuts[(i + 1) % len(cuts)]
        c1 = c1 + 2 * np.pi if c1 <= c0 else c1
        is_arm_gap = any(abs(((c0 - exit_of[k]) + np.pi) % (2 * np.pi) - np.pi) < 1e-9 for k in exit_of)
        ways = []
        for r_idx, r in enumerate(radii):
            inside = 0 < r_idx < outer
            tags = LINE if inside else (VIRTUAL if (r_idx == outer and is_arm_gap) else CURB)
            ways.append(b.polyline(_arc(r, c0, c1), tags, cut_nodes[i][r_idx], cut_nodes[(i + 1) % len(cuts)][r_idx]))
        for lane in range(lanes):
            ring[(i, lane)] = b.lanelet(ways[lane], ways[lane + 1])
    index = {round(c, 9): i for i, c in enumerate(cuts)}
    entries, exits, inner_exits, ring_priority = [], [], [], []
    for k, arm in enumerate(arms):
        ie, ix = index[round(entry_of[k], 9)], index[round(exit_of[k], 9)]
        for lane in reversed(range(lanes)):  # outer lane first: its right bound is the physical curb
            entry, leave = _ring_connectors(b, arm, cut_nodes[ie][lane:lane + 2], cuts[ie],
                                            cut_nodes[ix][lane:lane + 2], cuts[ix], lane == lanes - 1)
            entries.append(entry)
            exits.append(leave)
            if lane < lanes - 1:
                inner_exits.append(leave)
        before = (ie - 1) % len(cuts)
        ring_priority += [ring[(before, lane)] for lane in range(lanes)] + [ring[(ie, lane)] for lane in range(lanes)]
    # Entering traffic yields to the ring and to leaving traffic; leaving an inner lane yields to
    # the outer lane it crosses.
    b.right_of_way(sorted(set(ring_priority)) + exits, entries + [a.incoming for a in arms])
    if inner_exits:
        b.right_of_way([ll for (_, lane), ll in sorted(ring.items()) if lane == lanes - 1], inner_exits)
    return b


def variant(kind: str, seed: int) -> MapBuilder:
    """A generated map of ``kind`` (intersection, roundabout or merge) with its shape drawn from
    ``seed``: radii, lane counts, arm counts and entry angles the simulator has not been tuned on
    (the safety property test and benchmarks/safety.py --variants run these)."""
    rng = np.random.default_rng(seed)
    if kind == "roundabout":
        n_arms = int(rng.integers(3, 6))
        return roundabout(r_island=float(rng.uniform(8.0, 22.0)), n_arms=n_arms,
                          spread_deg=float(rng.uniform(16.0, 30.0)) * 4 / n_arms, lanes=int(rng.integers(1, 3)),
                          jitter_deg=tuple(rng.uniform(-12.0, 12.0, n_arms)))
    base = [0.0, 90.0, 180.0, 270.0] if kind == "intersection" else [0.0, 180.0, 270.0]
    angles = [a + float(rng.uniform(-18.0, 18.0)) for a in base]
    majors = [True, False, True, False] if kind == "intersection" else [True, True, False]
    return junction(angles, majors, r_box=float(rng.uniform(10.0, 18.0)), length=float(rng.uniform(60.0, 90.0)))


GENERATED = {"intersection": (5, intersection), "roundabout": (6, roundabout), "merge": (7, merge)}


def write_generated(name: str, maps_dir: Path) -> tuple[int, Path]:
    """Write generated map ``name`` as maps/lanelets/0N_<name>/locationN.osm; returns (N, path)."""
    location_id, build = GENERATED[name]
    path = maps_dir / f"{location_id:02d}_{name}" / f"location{location_id}.osm"
    build().write(path)
    return location_id, path
