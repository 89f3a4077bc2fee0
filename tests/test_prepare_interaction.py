"""`starnet prepare interaction` on the real shared INTERACTION recordings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
import shapely

from pipeline.views.query import connect

N_ROWS = 2_833_814


def _raw_rows(raw: Path) -> dict[tuple[str, str], int]:
    """Data rows per (scenario, NNN), counted from the text (five files lack a final newline)."""
    out = {}
    for path in sorted((raw / "recorded_trackfiles").glob("*/*_tracks_*.csv")):
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
        key = (path.parent.name, path.stem.split("_")[-1])
        out[key] = out.get(key, 0) + len(lines) - 1
    return out


def test_one_track_row_per_raw_row(staged_interaction: Path, interaction_raw: Path) -> None:
    raw = _raw_rows(interaction_raw)
    assert sum(raw.values()) == N_ROWS
    con = connect(staged_interaction)
    staged = dict(
        ((loc, rec), n) for loc, rec, n in
        con.execute("SELECT location, recording, count(*) FROM tracks GROUP BY ALL").fetchall()
    )
    assert staged == raw
    n_rec = con.execute("SELECT sum(num_rows)::BIGINT, count(*) FROM recordings").fetchone()
    assert n_rec == (N_ROWS, 109)
    assert con.execute("SELECT count(DISTINCT location) FROM tracks").fetchone()[0] == 7
    # Every map is staged, the one without recordings (DR_CHN_Merging_ZS) too.
    assert con.execute("SELECT count(DISTINCT location) FROM lanelets").fetchone()[0] == 8


def test_validation_split_is_exactly_the_list(staged_interaction: Path, interaction_raw: Path) -> None:
    listed, scenario = set(), None
    for line in (interaction_raw / "recorded_trackfiles" / "validation-set-list_INTERACTION-dataset_v1.txt"
                 ).read_text().splitlines():
        item = line.strip()
        if item.startswith("vehicle_tracks_"):
            listed.add((scenario, item[-3:]))
        elif item:
            scenario = item
    present = set(_raw_rows(interaction_raw))
    con = connect(staged_interaction)
    val = set(con.execute("SELECT location, recording FROM recordings WHERE split = 'val'").fetchall())
    assert val == listed & present
    assert con.execute("SELECT count(*) FROM recordings WHERE split NOT IN ('train', 'val')").fetchone()[0] == 0


def test_track_values_match_raw(staged_interaction: Path, interaction_raw: Path) -> None:
    raw = pl.read_csv(interaction_raw / "recorded_trackfiles" / "DR_USA_Intersection_EP1" / "vehicle_tracks_003.csv")
    con = connect(staged_interaction)
    staged = con.sql(
        "SELECT track_id, step, time_s, x, y, heading, vx, vy, length, width, agent_class, is_vehicle FROM tracks "
        "WHERE location = 'DR_USA_Intersection_EP1' AND recording = '003' ORDER BY track_id, step"
    ).pl()
    assert staged["track_id"].to_list() == raw["track_id"].to_list()
    assert staged["step"].to_list() == raw["frame_id"].to_list()
    np.testing.assert_allclose(staged["time_s"], raw["timestamp_ms"] / 1000.0)
    for ours, theirs in (("x", "x"), ("y", "y"), ("heading", "psi_rad"), ("vx", "vx"), ("length", "length")):
        np.testing.assert_array_equal(staged[ours], raw[theirs])
    assert set(staged["agent_class"]) == {"car"} and staged["is_vehicle"].all()


def _polygons(lanelets: pl.DataFrame, naive: bool) -> shapely.Geometry:
    polys = []
    for row in lanelets.iter_rows(named=True):
        left = np.column_stack([row["left_x"], row["left_y"]])
        right = np.column_stack([row["right_x"], row["right_y"]])
        if naive:  # undo the orientation fix: the bounds as stored in the file
            left = left[::-1] if row["left_inverted"] else left
            right = right[::-1] if row["right_inverted"] else right
        poly = shapely.Polygon(np.concatenate([left, right[::-1]]))
        polys.append(poly if poly.is_valid else shapely.make_valid(poly))
    return shapely.union_all(polys)


def _inside_fraction(con, location: str, naive: bool = False) -> float:
    lanelets = con.sql(f"SELECT * FROM lanelets WHERE location = '{location}' AND drivable").pl()
    xy = con.execute(f"SELECT x, y FROM tracks WHERE location = '{location}'").fetchnumpy()
    area = _polygons(lanelets, naive)
    shapely.prepare(area)
    return float(shapely.contains_xy(area, xy["x"], xy["y"]).mean())


@pytest.mark.parametrize("location", [
    "DR_CHN_Roundabout_LN", "DR_USA_Intersection_EP0", "DR_USA_Intersection_EP1", "DR_USA_Intersection_GL",
    "DR_USA_Intersection_MA", "DR_USA_Roundabout_EP", "DR_USA_Roundabout_FT",
])
def test_positions_fall_inside_drivable_lanelets(staged_interaction: Path, location: str) -> None:
    assert _inside_fraction(connect(staged_interaction), location) >= 0.97


def test_orientation_fix_matters_on_ep1(staged_interaction: Path) -> None:
    con = connect(staged_interaction)
    assert _inside_fraction(con, "DR_USA_Intersection_EP1") > 0.99
    assert _inside_fraction(con, "DR_USA_Intersection_EP1", naive=True) < 0.75


def test_lanelet_successors_are_consistent(staged_interaction: Path) -> None:
    con = connect(staged_interaction)
    # Every successor starts where its predecessor ends, and the relation is mirrored.
    bad = con.execute("""
        WITH s AS (SELECT location, lanelet_id, unnest(successors) AS succ,
                          left_x[-1] AS lx, left_y[-1] AS ly FROM lanelets)
        SELECT count(*) FROM s JOIN lanelets l ON l.location = s.location AND l.lanelet_id = s.succ
        WHERE abs(l.left_x[1] - s.lx) > 1e-6 OR abs(l.left_y[1] - s.ly) > 1e-6
           OR NOT list_contains(l.predecessors, s.lanelet_id)
    """).fetchone()[0]
    assert bad == 0
    assert con.execute("SELECT count(*) FROM lanelets WHERE len(successors) > 0").fetchone()[0] > 300
