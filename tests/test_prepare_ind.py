"""`starnet prepare inD` on inD-format files written by the test on the real inD maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from lxml import etree
from pyproj import Transformer

from pipeline.staging.datasets.ind_format import IndRecordingMeta, IndTrack
from pipeline.staging.prepare import prepare
from pipeline.staging.tracks import wrap_angle
from pipeline.views.query import connect
from tests.conftest import IND_ORIGINS
from tests.fakes import circle_track, write_ind_release

OX, OY, PX = IND_ORIGINS[1]
CENTER, RADIUS, SPEED, FIRST_FRAME, N_FRAMES = (50.0, -40.0), 20.0, 10.0, 3, 251
PHASE = 1.2  # heading starts at 1.2 + pi/2 rad (159 deg) and passes 360 deg during the drive


def _meta(rec: int, dx: float = 0.0, dy: float = 0.0) -> IndRecordingMeta:
    return IndRecordingMeta(recording_id=rec, location_id=1, x_utm_origin=OX + dx, y_utm_origin=OY + dy,
                            ortho_px_to_meter=PX)


def _node_xy(ind_maps: Path) -> tuple[int, float, float]:
    """A node of the real map, projected independently: utm32(lon, lat) - origin."""
    node = etree.parse(str(ind_maps / "01_bendplatz" / "location1.osm")).getroot().find("node")
    x, y = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True).transform(
        float(node.get("lon")), float(node.get("lat")))
    return int(node.get("id")), x - OX, y - OY


def _parked(track_id: int, x: float, y: float, cls: str = "car", n: int = 60) -> IndTrack:
    return IndTrack(track_id, cls, 0, np.full(n, x), np.full(n, y), np.full(n, 0.3), 4.2, 1.8)


@pytest.fixture(scope="module")
def staged(ind_maps: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, tuple[float, float]]:
    root = tmp_path_factory.mktemp("ind")
    _, nx, ny = _node_xy(ind_maps)
    circle = circle_track(1, CENTER, RADIUS, SPEED, N_FRAMES, initial_frame=FIRST_FRAME, phase=PHASE)
    recordings = [
        (_meta(7), [circle, _parked(2, nx, ny), _parked(3, 10, -10, "truck_bus"), _parked(4, 12, -12, "pedestrian"),
                    _parked(5, 14, -14, "bicycle"), _parked(6, 16, -16, "truck")]),
        # Same location, another UTM origin: its positions must be shifted into the location's frame.
        (_meta(8, dx=10.0, dy=-5.0), [_parked(1, nx - 10.0, ny + 5.0)]),
        (_meta(11), [_parked(1, 0, 0)]),
    ]
    raw = write_ind_release(root / "raw", ind_maps, recordings)
    out = root / "staged"
    prepare("inD", raw, out, workers=1)
    return out, (nx, ny)


def test_circle_resampled_to_10hz_exactly(staged) -> None:
    out, _ = staged
    df = connect(out).sql("SELECT * FROM tracks WHERE recording = '07' AND track_id = 1 ORDER BY step").pl()
    # Inside the observed span only: frames 3..253 at 25 Hz are t = 0.12 .. 10.12 s -> steps 2 .. 101.
    assert df["step"].to_list() == list(range(2, 102))
    np.testing.assert_allclose(df["time_s"], np.arange(2, 102) / 10)
    ang = PHASE + SPEED * (df["time_s"].to_numpy() - FIRST_FRAME / 25.0) / RADIUS
    # Linear interpolation between 25 Hz samples of a 20 m circle: the chord error is < 1 mm.
    np.testing.assert_allclose(df["x"], CENTER[0] + RADIUS * np.cos(ang), atol=2e-3)
    np.testing.assert_allclose(df["y"], CENTER[1] + RADIUS * np.sin(ang), atol=2e-3)
    # Degrees -> radians through unwrapped angles: no jump where the raw heading wraps 360 -> 0.
    assert np.abs(wrap_angle(df["heading"].to_numpy() - (ang + np.pi / 2))).max() < 1e-3
    assert np.abs(df["heading"].to_numpy()).max() <= np.pi
    np.testing.assert_allclose(df["speed"], SPEED, atol=5e-3)
    assert df["length"][0] == 4.6 and df["agent_class"][0] == "car"


def test_tracks_and_map_share_the_utm_frame(staged, ind_maps: Path) -> None:
    out, (nx, ny) = staged
    con = connect(out)
    node_id, _, _ = _node_xy(ind_maps)
    parked = con.execute("SELECT recording, avg(x), avg(y) FROM tracks WHERE (recording = '07' AND track_id = 2) "
                         "OR recording = '08' GROUP BY 1 ORDER BY 1").fetchall()
    for _, x, y in parked:  # both recordings, despite different origins, sit on the node
        assert abs(x - nx) < 1e-3 and abs(y - ny) < 1e-3
    # The map was projected with the same origin: some lanelet bound vertex is that node.
    lanelets = con.sql("SELECT left_x, left_y, right_x, right_y FROM lanelets").pl()
    xs = np.concatenate(lanelets["left_x"].to_list() + lanelets["right_x"].to_list())
    ys = np.concatenate(lanelets["left_y"].to_list() + lanelets["right_y"].to_list())
    polylines = con.sql("SELECT x, y FROM polylines").pl()
    xs = np.concatenate([xs, *polylines["x"].to_list()])
    ys = np.concatenate([ys, *polylines["y"].to_list()])
    assert np.hypot(xs - nx, ys - ny).min() < 1e-3, f"node {node_id} not found in the staged map"


def test_classes_splits_and_recordings(staged) -> None:
    out, _ = staged
    con = connect(out)
    classes = dict(con.execute("SELECT track_id, agent_class || ':' || is_vehicle FROM tracks "
                               "WHERE recording = '07' GROUP BY ALL").fetchall())
    assert classes == {1: "car:true", 2: "car:true", 3: "truck_bus:true", 4: "pedestrian:false",
                       5: "bicycle:false", 6: "truck_bus:true"}
    recs = con.sql("SELECT * FROM recordings ORDER BY recording").pl()
    assert recs["recording"].to_list() == ["07", "08", "11"]
    assert recs["split"].to_list() == ["train", "test", "val"]  # recordingId % 5 -> cycle
    assert recs["source_frame_rate"].to_list() == [25.0, 25.0, 25.0]
    assert set(recs["location"]) == {"01_bendplatz"}
    assert recs["num_vehicles"].to_list() == [4, 1, 1]
    assert con.execute("SELECT count(*) FROM lanelets").fetchone()[0] == 137


def test_tracks_without_meta_row_is_an_error(ind_maps: Path, tmp_path: Path) -> None:
    from pipeline.errors import InputError

    raw = write_ind_release(tmp_path / "raw", ind_maps, [(_meta(7), [_parked(1, 0, 0), _parked(2, 5, 5)])])
    meta = raw / "data" / "07_tracksMeta.csv"
    pl.read_csv(meta).filter(pl.col("trackId") == 1).write_csv(meta)
    with pytest.raises(InputError, match=r"07_tracksMeta\.csv: no row for track 2 of 07_tracks\.csv"):
        prepare("inD", raw, tmp_path / "out", workers=1)
