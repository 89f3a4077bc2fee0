"""Lanelets, centrelines, successors and road boundaries from parsed OSM elements.

Bounds are oriented exactly as lanelet2's loader does (``geometry::align``: invert the left
bound when the right bound's middle point is not on its right, then the right bound when the
left's middle point is not on its left). JOSM-edited maps split a border over several ways;
those are chained end to end through their shared nodes first, which lanelet2 cannot do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Polygon

from pipeline.config import MapConfig
from pipeline.errors import InputError
from pipeline.geometry import signed_distance
from pipeline.maps.centerline import lanelet_centerline
from pipeline.maps.osm import OsmData, Relation


@dataclass(frozen=True)
class Bound:
    """One lanelet border in driving direction."""

    way_ids: tuple[int, ...]
    node_ids: tuple[int, ...]
    xy: np.ndarray  # (n, 2) metres, map frame
    inverted: bool  # True when the stored way order runs against the driving direction


@dataclass(frozen=True)
class Lanelet:
    id: int
    subtype: str
    drivable: bool
    one_way: bool
    left: Bound
    right: Bound
    centerline: np.ndarray  # (n, 2), from the start of the lanelet to its end

    def polygon(self) -> Polygon:
        """The lanelet's area: left bound forward, right bound backward."""
        ring = np.concatenate([self.left.xy, self.right.xy[::-1]])
        poly = Polygon(ring)
        return poly if poly.is_valid else shapely.make_valid(poly)


@dataclass(frozen=True)
class Boundary:
    """A physical road boundary linestring (curbstone, guard rail, ...)."""

    way_id: int
    type: str
    xy: np.ndarray


@dataclass
class LaneletMap:
    path: Path
    lanelets: dict[int, Lanelet] = field(default_factory=dict)
    boundaries: list[Boundary] = field(default_factory=list)
    successors: dict[int, list[int]] = field(default_factory=dict)
    #: right_of_way regulatory elements as (lanelets with priority, lanelets that yield).
    right_of_way: list[tuple[frozenset[int], frozenset[int]]] = field(default_factory=list)

    def drivable_area(self) -> shapely.Geometry:
        """Union of every drivable lanelet's polygon."""
        polys = [ll.polygon() for ll in self.lanelets.values() if ll.drivable]
        return shapely.union_all(polys) if polys else shapely.Polygon()


def _chain(data: OsmData, rel: Relation, role: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Join the ways of one border role end to end; returns (way ids, node ids in chain order)."""
    way_ids = [m.ref for m in rel.members if m.type == "way" and m.role == role]
    if not way_ids:
        raise InputError(data.path, f"lanelet {rel.id} has no '{role}' border")
    nodes = list(data.ways[way_ids[0]].node_ids)
    order = [way_ids[0]]
    rest = way_ids[1:]
    while rest:
        for wid in rest:
            w = list(data.ways[wid].node_ids)
            if w[0] == nodes[-1]:
                nodes += w[1:]
            elif w[-1] == nodes[-1]:
                nodes += w[::-1][1:]
            elif w[-1] == nodes[0]:
                nodes = w[:-1] + nodes
            elif w[0] == nodes[0]:
                nodes = w[::-1][:-1] + nodes
            else:
                continue
            order.append(wid)
            rest.remove(wid)
            break
        else:
            raise InputError(
                data.path, f"lanelet {rel.id}: '{role}' border ways {way_ids} do not join end to end"
            )
    return tuple(order), tuple(nodes)


def _middle(xy: np.ndarray) -> np.ndarray:
    return xy[len(xy) // 2] if len(xy) > 2 else 0.5 * (xy[0] + xy[-1])


def _align(left: np.ndarray, right: np.ndarray) -> tuple[bool, bool]:
    """Which bounds lanelet2 inverts (same heuristic, same order)."""
    if len(left) <= 1 and len(right) <= 1:
        return False, False
    inv_left = len(left) > 1 and not signed_distance(left, _middle(right)) < 0
    if inv_left:
        left = left[::-1]
    inv_right = len(right) > 1 and not signed_distance(right, _middle(left)) > 0
    return inv_left, inv_right


def build_lanelet_map(data: OsmData, cfg: MapConfig) -> LaneletMap:
    """Every ``type=lanelet`` relation as a :class:`Lanelet`, plus boundaries and successors."""
    out = LaneletMap(path=data.path)
    for rel in data.relations.values():
        if rel.tags.get("type") != "lanelet":
            continue
        lw, ln = _chain(data, rel, "left")
        rw, rn = _chain(data, rel, "right")
        lxy = np.array([data.node_xy[n] for n in ln])
        rxy = np.array([data.node_xy[n] for n in rn])
        inv_l, inv_r = _align(lxy, rxy)
        if inv_l:
            lxy, ln = lxy[::-1], ln[::-1]
        if inv_r:
            rxy, rn = rxy[::-1], rn[::-1]
        centre_ways = [m.ref for m in rel.members if m.type == "way" and m.role == "centerline"]
        centre = data.way_xy(centre_ways[0]) if centre_ways else lanelet_centerline(lxy, rxy)
        subtype = rel.tags.get("subtype", "road")
        out.lanelets[rel.id] = Lanelet(
            id=rel.id,
            subtype=subtype,
            drivable=subtype in cfg.drivable_subtypes,
            one_way=rel.tags.get("one_way", "yes") != "no",
            left=Bound(lw, ln, lxy, inv_l),
            right=Bound(rw, rn, rxy, inv_r),
            centerline=centre,
        )
    if not out.lanelets:
        raise InputError(data.path, "map has no lanelets (no relation with type=lanelet)")

    starts: dict[tuple[int, int], list[int]] = {}
    for ll in out.lanelets.values():
        starts.setdefault((ll.left.node_ids[0], ll.right.node_ids[0]), []).append(ll.id)
    for ll in out.lanelets.values():
        key = (ll.left.node_ids[-1], ll.right.node_ids[-1])
        out.successors[ll.id] = sorted(s for s in starts.get(key, []) if s != ll.id)

    for rel in data.relations.values():
        if rel.tags.get("type") == "regulatory_element" and rel.tags.get("subtype") == "right_of_way":
            refs = {role: frozenset(m.ref for m in rel.members if m.role == role and m.ref in out.lanelets)
                    for role in ("right_of_way", "yield")}
            if refs["right_of_way"] and refs["yield"]:
                out.right_of_way.append((refs["right_of_way"], refs["yield"]))

    for way in data.ways.values():
        wtype = way.tags.get("type", "")
        if wtype in cfg.boundary_types and len(way.node_ids) >= 2:
            out.boundaries.append(Boundary(way.id, wtype, data.way_xy(way.id)))
    return out
