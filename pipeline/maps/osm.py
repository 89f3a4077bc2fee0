"""Hardened reading of Lanelet2 OSM files into plain typed elements, and their projection.

Why not lanelet2 itself: it is a heavy C++ dependency that refuses the JOSM-edited inD maps
outright; here it is only a test oracle. Why hardened: map files come from strangers, so the
parser resolves no entities, loads no DTD, touches no network and refuses huge trees; a
document that declares a DOCTYPE is rejected (entity bombs and external entities live there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lxml import etree
from pyproj import Transformer

from pipeline.errors import InputError

#: Maps projecting (lon, lat) arrays to metric (x, y) arrays.
Projector = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Way:
    id: int
    node_ids: tuple[int, ...]
    tags: dict[str, str]


@dataclass(frozen=True)
class Member:
    type: str  # "node" | "way" | "relation"
    ref: int
    role: str


@dataclass(frozen=True)
class Relation:
    id: int
    members: tuple[Member, ...]
    tags: dict[str, str]


@dataclass
class OsmData:
    """The elements of one OSM file; node coordinates already projected to metres."""

    path: Path
    node_xy: dict[int, tuple[float, float]] = field(default_factory=dict)
    ways: dict[int, Way] = field(default_factory=dict)
    relations: dict[int, Relation] = field(default_factory=dict)

    def way_xy(self, way_id: int) -> np.ndarray:
        """The (n, 2) coordinates of a way's nodes, in order."""
        way = self.ways[way_id]
        return np.array([self.node_xy[n] for n in way.node_ids], dtype=np.float64)


def _hardened_parser() -> etree.XMLParser:
    return etree.XMLParser(
        resolve_entities=False,
        no_network=True,
        load_dtd=False,
        dtd_validation=False,
        huge_tree=False,
        remove_comments=True,
        remove_pis=True,
    )


def utm_projector(zone: int, offset_xy: tuple[float, float] | None = None,
                  origin_lonlat: tuple[float, float] | None = None) -> Projector:
    """UTM (WGS84, northern hemisphere) minus an offset.

    The offset is either given in metres (inD: the recordingMeta's xUtmOrigin, yUtmOrigin) or
    as the projection of a lon/lat origin (INTERACTION: utm(0, 0) in zone 31).
    """
    transformer = Transformer.from_crs("EPSG:4326", f"EPSG:{32600 + zone}", always_xy=True)
    if offset_xy is None:
        lon0, lat0 = origin_lonlat if origin_lonlat is not None else (0.0, 0.0)
        ox, oy = transformer.transform(lon0, lat0)
        offset_xy = (float(ox), float(oy))
    ox, oy = offset_xy

    def project(lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = transformer.transform(np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64))
        return np.asarray(x) - ox, np.asarray(y) - oy

    return project


def utm_zone(lon: float) -> int:
    """The UTM zone number of a longitude (as the INTERACTION tools and lanelet2 derive it)."""
    return int(np.floor((lon + 180.0) / 6.0)) + 1


def _int_attr(elem: etree._Element, name: str, path: Path) -> int:
    value = elem.get(name)
    if value is None:
        raise InputError(path, f"line {elem.sourceline}: <{elem.tag}> has no '{name}' attribute")
    try:
        return int(value)
    except ValueError:
        raise InputError(path, f"line {elem.sourceline}: <{elem.tag}> {name}='{value}' is not an integer") from None


def _tags(elem: etree._Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in elem.iterfind("tag")}


def _osm_root(path: Path) -> etree._Element:
    """The <osm> root of the file, parsed by the hardened parser; a missing, empty or malformed
    file, or one that declares a DOCTYPE (entities, DTDs), is one line."""
    if not path.is_file():
        raise InputError(path, "map file not found")
    if path.stat().st_size == 0:
        raise InputError(path, "empty map file")
    with path.open("rb") as fh:
        head = fh.read(1 << 16)
    doctype, root_at = head.find(b"<!DOCTYPE"), head.find(b"<osm")
    if doctype >= 0 and (root_at < 0 or doctype < root_at):
        raise InputError(path, "document declares a DOCTYPE (entities/DTDs are refused for safety)")
    try:
        tree = etree.parse(str(path), _hardened_parser())
    except etree.XMLSyntaxError as exc:
        raise InputError(path, f"not well-formed XML: {exc}") from None
    if tree.docinfo.internalDTD is not None or tree.docinfo.doctype:
        raise InputError(path, "document declares a DOCTYPE (entities/DTDs are refused for safety)")
    root = tree.getroot()
    if root.tag != "osm":
        raise InputError(path, f"root element is <{root.tag}>, expected <osm>")
    return root


def read_osm(path: Path, projector: Projector) -> OsmData:
    """Parse an OSM file, check every reference, project the nodes.

    Elements JOSM marked ``action='delete'`` are dropped; ``action='modify'`` is kept as it is.
    """
    path = Path(path)
    root = _osm_root(path)
    data = OsmData(path=path)
    ids: list[int] = []
    lons: list[float] = []
    lats: list[float] = []
    for elem in root:
        if not isinstance(elem.tag, str) or elem.get("action") == "delete":
            continue
        if elem.tag == "node":
            ids.append(_int_attr(elem, "id", path))
            try:
                lats.append(float(elem.get("lat", "nan")))
                lons.append(float(elem.get("lon", "nan")))
            except ValueError:
                raise InputError(path, f"node {ids[-1]}: lat/lon is not a number") from None
            if not (np.isfinite(lats[-1]) and np.isfinite(lons[-1])):
                raise InputError(path, f"node {ids[-1]}: missing or non-finite lat/lon")
            if not (-90.0 <= lats[-1] <= 90.0 and -180.0 <= lons[-1] <= 180.0):
                raise InputError(path, f"line {elem.sourceline}: node {ids[-1]}: lat {lats[-1]:g} / lon "
                                       f"{lons[-1]:g} is off the globe (lat in [-90, 90], lon in [-180, 180])")
        elif elem.tag == "way":
            way_id = _int_attr(elem, "id", path)
            refs = tuple(_int_attr(nd, "ref", path) for nd in elem.iterfind("nd"))
            data.ways[way_id] = Way(way_id, refs, _tags(elem))
        elif elem.tag == "relation":
            rel_id = _int_attr(elem, "id", path)
            members = tuple(
                Member(m.get("type", ""), _int_attr(m, "ref", path), m.get("role", ""))
                for m in elem.iterfind("member")
            )
            data.relations[rel_id] = Relation(rel_id, members, _tags(elem))

    if ids:
        x, y = projector(np.array(lons), np.array(lats))
        data.node_xy = dict(zip(ids, zip(x.tolist(), y.tolist(), strict=True), strict=True))
    _check_references(data)
    return data


def _check_references(data: OsmData) -> None:
    for way in data.ways.values():
        if not way.node_ids:
            raise InputError(data.path, f"way {way.id} has no nodes")
        for ref in way.node_ids:
            if ref not in data.node_xy:
                raise InputError(data.path, f"way {way.id} references missing node {ref}")
    known = {"node": data.node_xy, "way": data.ways, "relation": data.relations}
    for rel in data.relations.values():
        for m in rel.members:
            if m.type in known and m.ref not in known[m.type]:
                raise InputError(data.path, f"relation {rel.id} references missing {m.type} {m.ref}")
