"""Map reading against the official lanelet2 library (test oracle) on every shared map."""

from __future__ import annotations

import re
from pathlib import Path

import lanelet2
import numpy as np
import pytest
import shapely
from pyproj import Transformer

from pipeline.config import MapConfig
from pipeline.maps.lanelet_map import build_lanelet_map
from pipeline.maps.osm import read_osm, utm_projector
from tests.conftest import IND_MAPS, IND_ORIGINS, INTERACTION, need

INTERACTION_MAPS = sorted((INTERACTION / "maps").glob("*.osm")) if INTERACTION.exists() else []
IND_MAP_FILES = sorted(IND_MAPS.glob("*/*.osm")) if IND_MAPS.exists() else []
LL2_ORIGIN_IND = (50.78, 6.10)  # any zone-32 origin; lanelet2's frame is shifted back onto ours


def _load_both(path: Path):
    """(our OSM data, our map, lanelet2 map, lanelets lanelet2 found no single border for, shift)."""
    if path.parent.name[:2].isdigit():
        ox, oy, _ = IND_ORIGINS[int(path.stem[-1])]
        data = read_osm(path, utm_projector(32, offset_xy=(ox, oy)))
        origin = lanelet2.io.Origin(*LL2_ORIGIN_IND)
        tx, ty = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True).transform(
            LL2_ORIGIN_IND[1], LL2_ORIGIN_IND[0])
        shift = np.array([tx - ox, ty - oy])
    else:
        data = read_osm(path, utm_projector(31))
        origin = lanelet2.io.Origin(0.0, 0.0)
        shift = np.zeros(2)
    ll2, errors = lanelet2.io.loadRobust(str(path), lanelet2.projection.UtmProjector(origin))
    bad = {int(i) for e in errors if "border" in e for i in re.findall(r"primitive (\d+)", e)}
    return data, build_lanelet_map(data, MapConfig()), ll2, bad, shift


def _xy(linestring, shift: np.ndarray) -> np.ndarray:
    return np.array([[p.x, p.y] for p in linestring]) + shift


#: The real maps, or one skipped case that says why there are none (not pytest's bare "empty parameter set").
REAL_MAPS = INTERACTION_MAPS + IND_MAP_FILES or [
    pytest.param(None, marks=pytest.mark.skip(reason="no real maps: ../shared/data (registration-only) is absent"))]


@pytest.mark.parametrize("path", REAL_MAPS, ids=lambda p: p.stem if p else "no-real-maps")
def test_map_matches_lanelet2(path: Path) -> None:
    data, ours, ll2, bad, shift = _load_both(need(path))
    # The same lanelet ids (lanelet2 keeps ids even of lanelets it cannot parse).
    assert {ll.id for ll in ll2.laneletLayer} == set(ours.lanelets)
    # The same projected node coordinates, to a millimetre.
    ids = [p.id for p in ll2.pointLayer]
    ref = np.array([[p.x, p.y] for p in ll2.pointLayer]) + shift
    mine = np.array([data.node_xy[i] for i in ids])
    assert np.abs(ref - mine).max() < 1e-3
    checked = 0
    for ll in ll2.laneletLayer:
        if ll.id in bad:
            continue
        lanelet = ours.lanelets[ll.id]
        # Bounds oriented as lanelet2 orients them.
        np.testing.assert_allclose(_xy(ll.leftBound, shift), lanelet.left.xy, atol=1e-3)
        np.testing.assert_allclose(_xy(ll.rightBound, shift), lanelet.right.xy, atol=1e-3)
        centre = _xy(ll.centerline, shift)
        ours_c = lanelet.centerline
        assert shapely.hausdorff_distance(shapely.LineString(centre), shapely.LineString(ours_c)) < 0.3
        assert np.linalg.norm(centre[0] - ours_c[0]) < np.linalg.norm(centre[0] - ours_c[-1])
        checked += 1
    assert checked >= 0.85 * len(ours.lanelets)


def test_split_borders_are_exactly_the_lanelets_lanelet2_refuses(ind_maps: Path) -> None:
    """JOSM-edited inD maps split some borders over several ways; we chain them, lanelet2 errors."""
    cases = ((ind_maps / "04_aseag" / "location4.osm", 24), (ind_maps / "01_bendplatz" / "location1.osm", 7))
    for path, expected in cases:
        _, ours, _, bad, _ = _load_both(path)
        split = {i for i, ll in ours.lanelets.items() if len(ll.left.way_ids) > 1 or len(ll.right.way_ids) > 1}
        assert len(split) == expected
        assert split == bad
        for i in split:  # chained bounds run side by side in one direction and enclose the lane
            ll = ours.lanelets[i]
            assert np.linalg.norm(ll.left.xy[0] - ll.right.xy[0]) < np.linalg.norm(ll.left.xy[0] - ll.right.xy[-1])
            assert ll.polygon().is_valid and ll.polygon().area > 5.0


def test_inverted_bounds_of_ep1(interaction_raw: Path) -> None:
    """lanelet2 inverts the right bound of 32 and the left bound of 34 of EP1's 76 lanelets."""
    _, ours, _, _, _ = _load_both(interaction_raw / "maps" / "DR_USA_Intersection_EP1.osm")
    assert len(ours.lanelets) == 76
    assert sum(ll.right.inverted for ll in ours.lanelets.values()) == 32
    assert sum(ll.left.inverted for ll in ours.lanelets.values()) == 34
