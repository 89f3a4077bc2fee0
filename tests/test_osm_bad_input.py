"""Hostile or broken map files: one clear error naming the file and element, never a crash."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.config import MapConfig
from pipeline.errors import InputError
from pipeline.maps.lanelet_map import build_lanelet_map
from pipeline.maps.osm import read_osm, utm_projector

NODES = "".join(
    f"<node id='{i}' lat='{lat}' lon='{lon}' />"
    for i, (lat, lon) in enumerate([(0.0, 0.0), (0.0, 0.001), (0.00003, 0.0), (0.00003, 0.001), (0.00003, 0.002),
                                    (0.0, 0.002)], start=1)
)
WAYS = (
    "<way id='10'><nd ref='1'/><nd ref='2'/><tag k='type' v='curbstone'/></way>"
    "<way id='11'><nd ref='3'/><nd ref='4'/><tag k='type' v='line_thin'/></way>"
)
LANELET = ("<relation id='20'><member type='way' ref='11' role='left'/><member type='way' ref='10' role='right'/>"
           "<tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>")


def _write(tmp_path: Path, body: str, head: str = "<?xml version='1.0'?>") -> Path:
    path = tmp_path / "map.osm"
    path.write_text(f"{head}\n<osm version='0.6' generator='JOSM'>{body}</osm>")
    return path


def _load(path: Path):
    return build_lanelet_map(read_osm(path, utm_projector(31)), MapConfig())


def test_well_formed_map_loads(tmp_path: Path) -> None:
    lmap = _load(_write(tmp_path, NODES + WAYS + LANELET))
    ll = lmap.lanelets[20]
    assert ll.drivable and ll.centerline.shape[1] == 2
    # The centreline runs between both bounds, from x=0 to x~111 m.
    assert ll.centerline[0, 0] < 1 and ll.centerline[-1, 0] > 100
    assert np.allclose(ll.centerline[:, 1], 0.5 * (ll.left.xy[0, 1] + ll.right.xy[0, 1]), atol=0.01)
    assert [b.way_id for b in lmap.boundaries] == [10]


def test_entity_bomb_is_refused(tmp_path: Path) -> None:
    head = ("<?xml version='1.0'?>\n<!DOCTYPE osm [<!ENTITY a 'aaaaaaaaaa'><!ENTITY b '&a;&a;&a;&a;&a;&a;&a;&a;'>"
            "<!ENTITY c '&b;&b;&b;&b;&b;&b;&b;&b;'>]>")
    path = _write(tmp_path, NODES + WAYS + LANELET.replace("road", "&c;"), head)
    with pytest.raises(InputError, match=r"map\.osm: .*DOCTYPE"):
        _load(path)


def test_external_entity_is_refused(tmp_path: Path) -> None:
    head = "<?xml version='1.0'?>\n<!DOCTYPE osm [<!ENTITY x SYSTEM 'file:///etc/passwd'>]>"
    path = _write(tmp_path, NODES + WAYS + LANELET.replace("road", "&x;"), head)
    with pytest.raises(InputError, match=r"map\.osm: .*DOCTYPE"):
        _load(path)


def test_dangling_node_reference(tmp_path: Path) -> None:
    path = _write(tmp_path, NODES + WAYS.replace("ref='4'", "ref='99'") + LANELET)
    with pytest.raises(InputError, match=r"map\.osm: way 11 references missing node 99"):
        _load(path)


def test_dangling_way_reference(tmp_path: Path) -> None:
    path = _write(tmp_path, NODES + WAYS + LANELET.replace("ref='10'", "ref='77'"))
    with pytest.raises(InputError, match=r"map\.osm: relation 20 references missing way 77"):
        _load(path)


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "map.osm"
    path.write_text("")
    with pytest.raises(InputError, match=r"map\.osm: empty map file"):
        _load(path)


def test_map_without_lanelets(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"map\.osm: map has no lanelets"):
        _load(_write(tmp_path, NODES + WAYS))


def test_not_xml(tmp_path: Path) -> None:
    path = tmp_path / "map.osm"
    path.write_text("<osm><node id='1'")
    with pytest.raises(InputError, match=r"map\.osm: not well-formed XML"):
        _load(path)


def test_lanelet_without_right_border(tmp_path: Path) -> None:
    path = _write(tmp_path, NODES + WAYS + LANELET.replace("role='right'", "role='centre'"))
    with pytest.raises(InputError, match=r"map\.osm: lanelet 20 has no 'right' border"):
        _load(path)


def test_josm_edits_split_borders_and_extras(tmp_path: Path) -> None:
    """action=modify/delete, a split and reversed border, areas, regulatory elements, unknown tags."""
    body = (
        NODES
        + "<node id='50' action='delete' lat='1' lon='1' />"
        + "<way id='10' action='modify'><nd ref='1'/><nd ref='2'/><tag k='type' v='road_border'/></way>"
        + "<way id='12'><nd ref='6'/><nd ref='2'/><tag k='type' v='road_border'/><tag k='foo' v='bar'/></way>"
        + "<way id='11'><nd ref='3'/><nd ref='4'/><nd ref='5'/><tag k='type' v='line_thin'/></way>"
        + "<way id='13'><nd ref='1'/><nd ref='3'/><tag k='type' v='virtual'/></way>"
        + "<relation id='20' action='modify'><member type='way' ref='11' role='left'/>"
        + "<member type='way' ref='12' role='right'/><member type='way' ref='10' role='right'/>"
        + "<member type='relation' ref='30' role='regulatory_element'/>"
        + "<tag k='type' v='lanelet'/><tag k='unknown_tag' v='x'/></relation>"
        + "<relation id='30'><member type='way' ref='13' role='ref_line'/>"
        + "<tag k='type' v='regulatory_element'/><tag k='subtype' v='right_of_way'/></relation>"
        + "<relation id='31'><member type='way' ref='13' role='outer'/><tag k='type' v='multipolygon'/></relation>"
    )
    lmap = _load(_write(tmp_path, body))
    ll = lmap.lanelets[20]
    assert ll.subtype == "road" and ll.drivable  # no subtype tag: lanelet2's default
    assert ll.right.node_ids == (1, 2, 6)  # ways 12 (reversed) and 10 chained through node 2
    assert ll.left.node_ids == (3, 4, 5)
    assert ll.centerline[-1, 0] > 200


def test_split_border_that_does_not_join(tmp_path: Path) -> None:
    body = (NODES + WAYS + "<way id='12'><nd ref='5'/><nd ref='6'/></way>"
            + LANELET.replace("<member type='way' ref='10' role='right'/>",
                              "<member type='way' ref='10' role='right'/><member type='way' ref='12' role='right'/>"))
    with pytest.raises(InputError, match=r"lanelet 20: 'right' border ways \[10, 12\] do not join"):
        _load(_write(tmp_path, body))
