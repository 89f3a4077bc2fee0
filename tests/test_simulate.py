"""`starnet simulate`: generated maps, realistic traffic, inD-format output that `prepare` reads."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import lanelet2
import numpy as np
import polars as pl
import pytest
import shapely

from pipeline.simulate import routes
from pipeline.simulate.arrivals import Arrivals
from pipeline.simulate.junction import pairs_at_zones
from pipeline.simulate.mapgen import GENERATED
from pipeline.simulate.realism import _longest_gridlock_s, measure
from pipeline.simulate.routes import Conflicts, DrivenPaths, build_conflicts, build_routes
from pipeline.simulate.simulator import (
    FPS,
    NOISE_CLIP_M,
    NOISE_SIGMA_M,
    OFF_LANE_M,
    _beside_route,
    _smooth_noise,
    build_traffic,
    default_config,
    place_map,
    plan_traffic,
    recording_logs,
    simulate,
    simulate_logs,
    to_ind_tracks,
)
from pipeline.simulate.traffic import OFF_ROAD_TOLERANCE_M, STOP_MARGIN, AgentLog, Traffic, TrafficConfig, Vehicles
from pipeline.staging.datasets.ind_format import IndRecordingMeta, write_ind_recording
from pipeline.staging.prepare import prepare
from pipeline.views.query import connect

REPO = Path(__file__).resolve().parents[1]
LIMIT = default_config("intersection").speed_limit


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_generated_maps_load_in_lanelet2(name: str, tmp_path: Path) -> None:
    sim_map = place_map(name, tmp_path)
    ll2, errors = lanelet2.io.loadRobust(str(sim_map.path),
                                         lanelet2.projection.UtmProjector(lanelet2.io.Origin(50.78, 6.10)))
    assert errors == []
    ours = sim_map.load()
    assert {ll.id for ll in ll2.laneletLayer} == set(ours.lanelets)
    assert ours.right_of_way, "priority rules are written as right_of_way regulatory elements"
    widths = [np.linalg.norm(ll.left.xy[0] - ll.right.xy[0]) for ll in ours.lanelets.values()]
    assert np.allclose(widths, 3.5, atol=0.01)
    assert any(ll.left.inverted for ll in ours.lanelets.values())  # shared centre lines, as in real maps
    assert {b.type for b in ours.boundaries} == {"curbstone"}


@pytest.fixture(scope="module", params=sorted(GENERATED))
def ten_minutes(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    name = request.param
    sim_map = place_map(name, tmp_path_factory.mktemp(name))
    lmap = sim_map.load()
    cfg = default_config(name)
    logs, _ = simulate_logs(lmap, 10.0, cfg, seed=0)
    entries = len(build_traffic(lmap, cfg, 0).entry_routes)
    return name, measure(logs, lmap), cfg.arrivals_per_minute * entries * 10.0


def test_ten_minutes_of_traffic_are_realistic(ten_minutes) -> None:
    name, r, demand = ten_minutes
    assert r.vehicles > 0.6 * demand, "the traffic flows: most of the demand arrives (queues hold the rest back)"
    assert r.overlapping_pairs == 0, f"{name}: vehicle footprints overlap"
    assert r.inside_drivable == 1.0
    assert r.max_abs_lateral_acc < 4.0
    assert r.max_speed <= 1.2 * LIMIT
    assert r.turning_share >= 0.30
    assert r.stop_and_go > 0, "some vehicles stop at a yield point and later move on"
    # Constant velocity fails on turns: the data needs map reasoning. (A roundabout's straight
    # windows are its arms, where vehicles brake for the entry and pull away: 1.97x on seed 0.)
    assert r.cv_fde_turning >= (1.75 if name == "roundabout" else 2.0) * r.cv_fde_straight


def test_round_trip_through_prepare_within_5cm(tmp_path: Path) -> None:
    sim_map = place_map("intersection", tmp_path / "raw")
    lmap = sim_map.load()
    logs, warmup = simulate_logs(lmap, 2.0, default_config("intersection"), seed=5)
    pairs = to_ind_tracks(logs, warmup, 1200, np.random.default_rng(5))
    meta = IndRecordingMeta(2, sim_map.location_id, *sim_map.origin, sim_map.px_to_meter, FPS)
    write_ind_recording(tmp_path / "raw" / "data", meta, [t for t, _ in pairs])
    prepare("inD", tmp_path / "raw", tmp_path / "staged", workers=1)
    staged = connect(tmp_path / "staged").sql("SELECT track_id, step, x, y FROM tracks ORDER BY ALL").pl()
    worst = 0.0
    for (track_id,), rows in staged.group_by(["track_id"]):
        log = pairs[track_id][1]
        k = rows["step"].to_numpy() + warmup - log.first_step
        dx = rows["x"].to_numpy() - np.asarray(log.x)[k]
        dy = rows["y"].to_numpy() - np.asarray(log.y)[k]
        worst = max(worst, float(np.hypot(dx, dy).max()))
    assert 0.0 < worst < 0.05  # tracker noise is there, and stays within 5 cm
    assert staged["track_id"].n_unique() == len(pairs)


def test_official_columns_and_determinism(tmp_path: Path) -> None:
    a = simulate(tmp_path / "a", "merge", minutes=0.5, recordings=2, seed=7)
    seen: dict[int, list] = {}
    b = simulate(tmp_path / "b", "merge", minutes=0.5, recordings=2, seed=7, first_recording=3,
                 observe=lambda rec, logs, lmap: seen.setdefault(rec, logs))
    c = simulate(tmp_path / "c", "merge", minutes=0.5, recordings=1, seed=8)
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    # The observer sees each recording's own traffic: what simulate_logs gives for its seed.
    assert sorted(seen) == [3, 4] and seen[3] != seen[4]
    lmap = place_map("merge", tmp_path / "m").load()
    assert seen[4] == recording_logs(lmap, 0.5, default_config("merge"), 7, 4)[0]
    b = simulate(tmp_path / "b", "merge", minutes=0.5, recordings=2, seed=7, overwrite=True)
    assert [digest(p) for p in a.recordings] == [digest(p) for p in b.recordings]
    assert digest(a.recordings[0]) != digest(c.recordings[0])
    tracks = pl.read_csv(a.recordings[0])
    assert tracks.columns == [
        "recordingId", "trackId", "frame", "trackLifetime", "xCenter", "yCenter", "heading", "width", "length",
        "xVelocity", "yVelocity", "xAcceleration", "yAcceleration", "lonVelocity", "latVelocity",
        "lonAcceleration", "latAcceleration"]
    assert tracks["heading"].min() >= 0 and tracks["heading"].max() < 360
    meta = pl.read_csv(a.recordings[0].with_name("00_tracksMeta.csv"))
    joined = tracks.join(meta.select("trackId", "initialFrame", "numFrames"), on="trackId")
    assert (joined["trackLifetime"] == joined["frame"] - joined["initialFrame"]).all()
    assert joined.group_by("trackId").agg(pl.len(), pl.col("numFrames").first()).filter(
        pl.col("len") != pl.col("numFrames")).height == 0
    assert set(meta["class"]) <= {"car", "truck_bus", "pedestrian", "bicycle"}
    rec = pl.read_csv(a.recordings[0].with_name("00_recordingMeta.csv")).row(0, named=True)
    assert rec["frameRate"] == 25 and rec["locationId"] == 7 and rec["xUtmOrigin"] == 296000.0
    assert abs(rec["orthoPxToMeter"] - 0.00814636) < 1e-6


def test_cli_on_a_real_ind_map_uses_its_utm_origin(ind_maps: Path, tmp_path: Path) -> None:
    src = ind_maps / "01_bendplatz" / "location1.osm"
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "simulate", "--out", str(tmp_path / "sim"),
                           "--map", str(src), "--minutes", "1", "--seed", "2", "--pedestrians", "20"],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rec = pl.read_csv(tmp_path / "sim" / "data" / "00_recordingMeta.csv").row(0, named=True)
    assert (rec["locationId"], rec["xUtmOrigin"], rec["yUtmOrigin"]) == (1, 293487.1224, 5629711.58163)
    classes = set(pl.read_csv(tmp_path / "sim" / "data" / "00_tracksMeta.csv")["class"])
    assert "pedestrian" in classes and "car" in classes  # walkers use the map's walkways
    prepare("inD", tmp_path / "sim", tmp_path / "staged", workers=1)
    con = connect(tmp_path / "staged")
    assert con.execute("SELECT count(DISTINCT location) FROM tracks").fetchone()[0] == 1
    assert con.execute("SELECT count(*) FROM tracks WHERE NOT is_vehicle").fetchone()[0] > 0


def test_bad_map_argument(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "simulate", "--out", str(tmp_path),
                           "--map", "nowhere.osm"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 1 and "not a generated map" in proc.stderr


def test_two_meetings_of_two_routes_are_two_zones() -> None:
    """Close points at 10-14 m and 40-44 m along route a are two contacts (zones), each with
    b's arc lengths of its own points, and so are points of one stretch of a that b passes
    twice; points 4 m apart along both routes stay one contact."""
    from pipeline.simulate.routes import _contacts

    sa, sb = np.arange(0.0, 60.0), np.arange(0.0, 60.0) * 2
    close = np.zeros((60, 60), dtype=bool)
    close[10:15, 20:25] = True  # a at 10-14 m meets b at 40-48 m
    close[40:45, 50:55] = True  # and again later (b at 100-108 m)

    def contacts(close: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        pa, pb = np.nonzero(close)  # the pairs in order of a's point, then b's
        return _contacts(sa[pa], sb[pb])

    (a1, b1), (a2, b2) = contacts(close)
    assert (a1.min(), a1.max(), b1.min(), b1.max()) == (10, 14, 40, 48)
    assert (a2.min(), a2.max(), b2.min(), b2.max()) == (40, 44, 100, 108)
    twice = close.copy()
    twice[10:15, 55:60] = True  # b passes a's 10-14 m again, at 110-118 m: a third meeting
    (a1, b1), (a3, b3), (a2, b2) = contacts(twice)
    assert (a1.min(), a1.max(), b1.min(), b1.max()) == (10, 14, 40, 48)
    assert (a3.min(), a3.max(), b3.min(), b3.max()) == (10, 14, 110, 118)
    close[15:40:4, 24:50] = True  # near all along in between (a every 4 m, b 48-98 m): one contact
    assert len(contacts(close)) == 1
    assert contacts(np.zeros_like(close)) == []
    crossed = np.zeros_like(close)
    crossed[10:15, 30:35] = True  # a at 10-14 m meets b at 60-68 m, then a at 20-22 m meets b at 48-52 m:
    crossed[20:23, 24:27] = True  # crossed orders, within CROSSED_JOIN_M: one zone
    assert len(contacts(crossed)) == 1
    crossed[20:23, 24:27] = False
    crossed[40:43, 10:13] = True  # the second crossed meeting 26 m on along a: two zones
    assert len(contacts(crossed)) == 2
    many = np.zeros_like(close)
    for k in range(routes.MAX_CONTACTS + 2):  # beyond MAX_CONTACTS, the last ones join
        many[6 * k, 6 * k] = True
    assert len(contacts(many)) == routes.MAX_CONTACTS


def test_a_route_round_the_roundabout_meets_each_route_at_each_place_apart(tmp_path: Path) -> None:
    """Every zone of the generated roundabout is one place: a U-turn passes its own arm's entry
    and exit side by side, where a ring route meets it twice (one 98 m zone before, for which
    the U-turn waited at its entry until the ring was clear up to its exit), and a route once
    round meets one entering and leaving beside it four times (with three zones, the last two
    were one of 30 m). Only as many zones per pair are kept as some pair has."""
    lmap = place_map("roundabout", tmp_path).load()
    plan = plan_traffic(lmap, default_config("roundabout"))
    c = plan.conflicts
    assert np.nanmax(c.leave - c.enter) < 20.0
    assert c.enter.shape[2] == 4 == np.isfinite(c.enter).sum(axis=2).max()
    lmap = place_map("intersection", tmp_path / "x").load()
    assert plan_traffic(lmap, default_config("intersection")).conflicts.enter.shape[2] == 1


def test_conflict_candidates_are_every_free_point_pair_within_reach(tmp_path: Path) -> None:
    """The point pairs the conflict query tests (per route pair, skipping pairs whose points
    both lie on lanelets both routes use) are exactly those of a brute-force distance test over
    every pair of points of two routes, on the roundabout's ring and beside it."""
    lmap = place_map("roundabout", tmp_path).load()
    rts = build_routes(lmap, default_config("roundabout").speed_limit)[::3]  # 11 of 32 routes
    points = routes._RoutePoints(rts, None, routes.no_conflicts(rts).lanelet_index)
    i, j = points._candidates()
    d = np.linalg.norm(points.xy[:, None] - points.xy[None, :], axis=2)
    ri, rj = points.route[:, None], points.route[None, :]
    free = ~points.uses[rj, points.lanelet[:, None]] | ~points.uses[ri, points.lanelet[None, :]]
    expected = np.argwhere((ri < rj) & (d <= routes.CONFLICT_REACH_M) & free)
    both_shared = np.argwhere((ri < rj) & (d <= routes.CONFLICT_REACH_M) & ~free)
    assert len(both_shared) > 0.2 * len(expected) > 1000  # the ring's shared points are skipped
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == sorted(map(tuple, expected.tolist()))


def test_footprint_test_is_shapely_intersects() -> None:
    """The zones' footprint test (separating axes, one box size) against shapely's polygons."""
    from pipeline.geometry import box_corners
    from pipeline.simulate.routes import FOOTPRINT_MARGIN_M, LARGEST_CAR_M, LARGEST_TRUCK_M, _boxes_touch

    rng = np.random.default_rng(0)
    n = 5000
    for size in (LARGEST_CAR_M, LARGEST_TRUCK_M):
        a = np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
        b = np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
        length, width = np.full(n, size[0] + 2 * FOOTPRINT_MARGIN_M), np.full(n, size[1] + 2 * FOOTPRINT_MARGIN_M)
        boxes = [shapely.polygons(box_corners(p[:, 0], p[:, 1], p[:, 2], length, width)) for p in (a, b)]
        reference = shapely.intersects(*boxes)
        assert 0.2 < reference.mean() < 0.8
        np.testing.assert_array_equal(_boxes_touch(a, b, size), reference)


def test_a_truck_swinging_into_the_oncoming_lane_has_a_zone(ind_maps: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """On Bendplatz a truck leaving a tight right turn (radius 5-8 m) sweeps its corner over a car
    standing in the oncoming lane, whose centreline is 3.3 m from its own: drawn from the path
    the truck drives (not its centreline), their wide zones cover those points."""
    osm = str(ind_maps / "01_bendplatz" / "location1.osm")
    lmap = place_map(osm, tmp_path).load()
    traffic = build_traffic(lmap, default_config(osm), 0, warn=lambda m: None)
    index = {(r.lanelets[0], r.lanelets[-1]): k for k, r in enumerate(traffic.routes)}
    car, truck = index[(1771935, 1771975)], index[(1771971, 1771934)]  # the car's and the truck's routes

    def one_contact_holds(c: Conflicts, at_car: float, at_truck: float) -> bool:
        car_in = (c.wide_enter[car, truck] <= at_car) & (c.wide_leave[car, truck] >= at_car)
        truck_in = (c.wide_enter[truck, car] <= at_truck) & (c.wide_leave[truck, car] >= at_truck)
        return bool((car_in & truck_in).any())

    assert one_contact_holds(traffic.c, 75.0, 136.5)  # where the car stood and the truck swept it
    monkeypatch.setattr(routes, "_boxes_touch", lambda a, b, size: np.zeros(len(a), dtype=bool))
    monkeypatch.setattr(routes, "CROSSED_JOIN_M", 0.0)  # (joined, crossed meetings around it cover it too)
    assert not one_contact_holds(build_conflicts(lmap, traffic.routes), 75.0, 136.5)  # the clearances alone


def test_junction_boxes_merge_overlapping_zones() -> None:
    from pipeline.simulate.traffic import junction_boxes

    nan = np.nan
    enter = np.array([[nan, 10.0, 14.0, 40.0], [nan, nan, nan, nan]])
    leave = np.array([[nan, 16.0, 20.0, 45.0], [nan, nan, nan, nan]])
    box_in, box_out = junction_boxes(enter, leave)
    assert box_in[0].tolist() == [10.0, 40.0] and box_out[0].tolist() == [20.0, 45.0]
    assert np.isinf(box_in[1]).all()


def test_traffic_flows_on_a_real_map_with_narrow_lanes(ind_maps: Path, tmp_path: Path) -> None:
    """Frankenburg's adjacent lanes are 3.0-3.3 m apart: counted as conflicts (and every meeting
    of two routes as one zone spanning all of them), they locked its junction within two minutes,
    with 96 % of the vehicle states standing. Now most vehicles move (at the map's default demand)."""
    osm = str(ind_maps / "02_frankenburg" / "location2.osm")
    logs, _ = simulate_logs(place_map(osm, tmp_path).load(), 3.0, default_config(osm), seed=0)
    cars = [g for g in logs if g.agent_class in ("car", "truck_bus")]
    standing = np.mean(np.concatenate([np.asarray(g.v) < 0.1 for g in cars]))
    assert len(cars) > 20 and standing < 0.5


def test_tracker_jitter_is_smooth_like_a_tracker_output() -> None:
    """The jitter keeps its centimetre size but is slow: its jerk at the pipeline's 10 Hz (third
    differences, as traffic_stats measures it) stays far under the real recordings' median of
    0.35 m/s^3. The first noise (one AR(1) stage, hard clip) gave 2.3 m/s^3 on standing vehicles."""
    noise = _smooth_noise(np.random.default_rng(0), 25 * 600, NOISE_SIGMA_M, NOISE_CLIP_M)
    assert 0.8 * NOISE_SIGMA_M < noise.std() < 1.1 * NOISE_SIGMA_M
    assert np.abs(noise).max() < NOISE_CLIP_M
    at_10hz = np.interp(np.arange(0, 600, 0.1), np.arange(len(noise)) / FPS, noise)
    jerk = np.gradient(np.gradient(np.gradient(at_10hz, 0.1), 0.1), 0.1)
    assert np.median(np.abs(jerk)) < 0.15
    assert abs(np.corrcoef(noise[:-50], noise[50:])[0, 1]) < 0.5  # still jitter, not a drift: gone within 2 s


def test_minor_approaches_slow_at_their_give_way_line(tmp_path: Path) -> None:
    """A vehicle whose route gives way slows to its driver's give-way speed (a rolling stop)
    by its line, with or without traffic; a route that never gives way has no line."""
    lmap = place_map("intersection", tmp_path).load()
    cfg = TrafficConfig(arrivals_per_minute=1.0, pedestrians_per_minute=0.0, bicycles_per_minute=0.0)
    routes = build_routes(lmap, cfg.speed_limit)
    traffic = Traffic(lmap, routes, build_conflicts(lmap, routes), cfg, np.random.default_rng(3))
    assert np.isfinite(traffic.give_way).any() and np.isinf(traffic.give_way).any()
    slowest: dict[int, float] = {}
    for _ in range(3000):
        traffic.step()
        veh = traffic.veh
        to_line = traffic.give_way[veh.route] - STOP_MARGIN - (veh.s + veh.length / 2)
        for vid, v, d, target in zip(veh.ids, veh.v, to_line, veh.give_way_speed, strict=True):
            if -1.0 < d < 1.0:
                slowest[int(vid)] = min(slowest.get(int(vid), np.inf), v - target)
    assert len(slowest) >= 10
    assert max(slowest.values()) < 0.5  # every one was at most 0.5 m/s above its give-way speed


def test_arrivals_keep_their_rate_and_come_in_platoons() -> None:
    cfg = TrafficConfig(arrivals_per_minute=3.0)
    arrivals = Arrivals(cfg, np.random.default_rng(0), {})  # only the arrival process: no map needed
    gaps = np.array([arrivals.arrival_gap() for _ in range(20000)])
    assert abs(gaps.mean() - 20.0) < 0.5
    short = (gaps >= cfg.burst_gap_s[0]) & (gaps <= cfg.burst_gap_s[1])
    assert cfg.burst_share <= short.mean() < cfg.burst_share + 0.05


def test_generated_roundabout_does_not_lock_up(tmp_path: Path) -> None:
    """The ring must not gridlock (99 % of the targets standing, seed 1) from a vehicle in the ring
    waiting for one queued behind it on the same lanelets, or entering vehicles with priority
    waiting at the entry for minor ones stopped at their own give-way lines. With decisions taken
    50 m ahead and kept, 17-42 % of the states stand; gap acceptance re-decided every step
    takes the entries' gaps in the ring (9-25 %)."""
    lmap = place_map("roundabout", tmp_path).load()
    shares = []
    for seed in (0, 1, 2):  # one seed's share swings with its arrival bursts
        logs, _ = simulate_logs(lmap, 5.0, default_config("roundabout"), seed=seed)
        cars = [g for g in logs if g.agent_class in ("car", "truck_bus")]
        assert len(cars) > 25
        shares.append(np.mean(np.concatenate([np.asarray(g.v) < 0.1 for g in cars])))
    assert max(shares) < 0.35 and np.mean(shares) < 0.2


def test_longest_gridlock_counts_only_steps_where_every_vehicle_stands() -> None:
    """Three vehicles all stand at steps 10-29 (2 s); later they stand again while a fourth drives
    by (no gridlock); two standing vehicles alone are never one."""
    def log(first: int, v: list[float]) -> AgentLog:
        return AgentLog("car", 4.5, 1.8, first, [0.0] * len(v), [0.0] * len(v), [0.0] * len(v), v)

    a = log(0, [1.0] * 10 + [0.0] * 80)
    c = log(0, [1.0] * 10 + [0.0] * 20 + [1.0] * 10 + [0.0] * 50)
    passing = log(40, [2.0] * 50)
    cars = [a, a, c, passing]
    steps = np.concatenate([g.first_step + np.arange(len(g.v)) for g in cars])
    assert _longest_gridlock_s(cars, steps) == 2.0
    assert _longest_gridlock_s(cars[:2], steps[:180]) == 0.0


def _place_car(traffic: Traffic, route: int, s: float, v: float, length: float = 4.5, width: float = 1.8) -> None:
    """Add a car (4.5 x 1.8 m unless told) with its centre at arc length ``s`` of ``route``, at
    ``v``, on its path."""
    k = traffic.offset[route] + int(s / 0.5)
    traffic.veh.append(x=traffic.rxy[k, 0], y=traffic.rxy[k, 1], psi=traffic.rhead[k], v=v, s=s, route=route,
                       length=length, width=width, waited=0.0, ids=0, speed_factor=1.0, headway=1.5, accel=1.5,
                       give_way_speed=2.0)


def _two_vehicles(traffic: Traffic, placed: list[tuple[int, float, float]], went: bool = False) -> None:
    """Put cars (route, front's arc length, speed) on ``traffic``'s map, nothing else; ``went``:
    the first was let go before the second last step (gap acceptance's memory)."""
    traffic.veh = Vehicles()
    for route, front, v in placed:
        _place_car(traffic, route, front - 2.25, v)
    traffic.junction.order = np.zeros((2, 2), dtype=np.int8)
    traffic.junction.gap_order = np.array([[0, 1], [-1, 0]], dtype=np.int8) if went else np.zeros((2, 2), dtype=np.int8)


def test_a_minor_car_takes_a_gap_and_a_committed_one_is_let_through(tmp_path: Path) -> None:
    """Gap acceptance, decided afresh each step: a car standing at its give-way line goes when
    the car with priority would arrive after it has crossed (10 s away), waits when that one is
    2.5 s away; once it has gone and can no longer stop comfortably, the other waits for it."""
    lmap = place_map("merge", tmp_path).load()
    traffic = build_traffic(lmap, default_config("merge"), 0, warn=lambda m: None)
    c = traffic.c
    first = traffic.first_conflict  # where each route enters its junction
    # A crossing (not a merge) 5-10 m into the junction for both, the major route's first zone
    # more than 80 m from its start: both cars can be placed outside the junction.
    minor, major, k = next((a, b, k) for a, b, k in zip(*np.nonzero(c.priority.transpose(1, 0, 2)), strict=True)
                           if not traffic.merge[a, b, k] and 5.0 <= c.enter[a, b, k] - first[a] <= 10.0
                           and c.enter[b, a, k] - first[b] <= 10.0 and c.enter[b, a, k] > 82.0)
    zone_major = c.enter[major, minor, k]
    entry = first[minor]

    def minor_waits(major_front: float, v: float, minor_front: float, minor_v: float = 0.0,
                    went: bool = False) -> tuple[bool, bool]:
        _two_vehicles(traffic, [(minor, minor_front, minor_v), (major, major_front, v)], went)
        traffic._accelerations()
        return bool(traffic.junction.gap_order[0, 1] < 0), bool(traffic.junction.gap_order[1, 0] < 0)

    at_line = entry - STOP_MARGIN - 1.0  # outside a junction one waits at its entry
    assert minor_waits(zone_major - 80.0, 8.0, at_line) == (False, False)  # 10 s away: it goes
    assert minor_waits(zone_major - 20.0, 8.0, at_line) == (True, False)  # 2.5 s away: it waits
    # Gone, 2 m short of the junction at 7 m/s (9.2 m from the zone it needs 9.2 m to stop
    # comfortably): the major car, 20 m away, waits for it.
    assert minor_waits(zone_major - 20.0, 8.0, entry - 2.0, 7.0, went=True) == (False, True)
    # The same place and speed without having been let go: it can still brake hard, and does.
    assert minor_waits(zone_major - 20.0, 8.0, entry - 2.0, 7.0) == (True, False)


def test_a_merging_car_goes_when_it_is_ahead_where_the_lanes_join(tmp_path: Path) -> None:
    """Merging, the order where the lanes join decides: a car at its give-way line goes when the
    ring car would reach the join (the zone's exit) 1.5 s after its own rear, although
    that one reaches the start of the zone before its front has left it, and waits when it
    would reach the join 0.5 s after (a ring car 30 m up the generated roundabout's merge held
    entering cars at its zone's start)."""
    lmap = place_map("roundabout", tmp_path).load()
    traffic = build_traffic(lmap, default_config("roundabout"), 0, warn=lambda m: None)
    c, first = traffic.c, traffic.first_conflict
    # An entering car's merge with a ring car, within 8 m of the entry where it gives way: the
    # one where the ring car's zone is longest.
    merges = [(a, b, k) for a, b, k in zip(*np.nonzero(c.priority.transpose(1, 0, 2)), strict=True)
              if traffic.merge[a, b, k] and traffic.merge[b, a, k] and c.enter[a, b, k] - first[a] <= 8.0]
    minor, major, k = max(merges, key=lambda m: c.leave[m[1], m[0], m[2]] - c.enter[m[1], m[0], m[2]])
    minor_front = first[minor] - STOP_MARGIN - 1.0  # standing at its give-way line
    t_front_out = np.sqrt(2 * (c.leave[minor, major, k] - minor_front) / 1.5)  # from a standstill, a = 1.5
    t_rear_out = np.sqrt(2 * (c.leave[minor, major, k] - minor_front + 4.5) / 1.5)

    def minor_waits(after_s: float) -> bool:
        """The ring car at 5 m/s, reaching the zone's exit ``after_s`` after the minor's rear."""
        major_front = c.leave[major, minor, k] - 5.0 * (t_rear_out + after_s)
        assert (c.enter[major, minor, k] - major_front) / 5.0 < t_front_out + 1.0  # at the zone before
        _two_vehicles(traffic, [(minor, minor_front, 0.0), (major, major_front, 5.0)])
        traffic._accelerations()
        return bool(traffic.junction.gap_order[0, 1] < 0)

    assert not minor_waits(1.5)
    assert minor_waits(0.5)


@pytest.mark.parametrize(("spec", "rate", "seed"), [("roundabout", 6.0, 1), ("01_bendplatz", 5.0, 0)])
def test_cycles_of_waits_are_broken_at_any_demand(spec: str, rate: float, seed: int, tmp_path: Path,
                                                  request: pytest.FixtureRequest) -> None:
    """At several times the default demand, cycles of waits resolve within seconds; unbroken they
    gridlock the map for minutes (182 s on the generated roundabout, 186 s on Bendplatz): a
    vehicle at its line waiting for one queued right behind it (held by car following or the box
    rule), or four vehicles each waiting for the next at a zone, round to the first, where the
    pairwise deadlock breaker sees only cycles of two."""
    real = spec not in GENERATED
    osm = str(next((request.getfixturevalue("ind_maps") / spec).glob("location*.osm"))) if real else spec
    lmap = place_map(osm, tmp_path).load()
    logs, _ = simulate_logs(lmap, 7.0, TrafficConfig(arrivals_per_minute=rate), seed, warn=lambda m: None)
    assert measure(logs, lmap).longest_gridlock_s < 30.0


def test_a_car_drives_past_one_standing_in_its_zone_where_its_path_is_clear(ind_maps: Path, tmp_path: Path) -> None:
    """On Frankenburg three cars can stand, each in the zone of the next (its near-parallel lanes
    make long zones), round a cycle, holding every vehicle on the map (41 s, seed 3, 10 minutes).
    The cycle breaker lets one of them drive on where its path keeps clear of the body of the
    car it waits for, which stays where it stands until the other has passed."""
    osm = str(ind_maps / "02_frankenburg" / "location2.osm")
    lmap = place_map(osm, tmp_path).load()
    logs, _ = simulate_logs(lmap, 10.0, default_config(osm), seed=3, warn=lambda m: None)
    r = measure(logs, lmap)
    assert r.overlapping_pairs == 0
    assert r.longest_gridlock_s < 10.0


def test_a_truck_passes_a_standing_car_only_where_its_driven_path_is_clear(ind_maps: Path, tmp_path: Path) -> None:
    """The cycle breaker judges a truck's clearance on the path it drives, not its centre line: a
    6.9 m truck turning off Bendplatz's southern approach past a car standing at its stop line
    keeps its centre line 3.3 m clear of the car's body (0.6 m more than both half-widths), but
    its steering lags the turn, so it runs 0.85 m beside its centre line and would sweep the car
    (3x demand, seed 1). The test reads the lone truck's path."""
    osm = str(ind_maps / "01_bendplatz" / "location1.osm")
    traffic = build_traffic(place_map(osm, tmp_path).load(), default_config(osm), 0)
    route = {tuple(r.lanelets[:10]): k for k, r in enumerate(traffic.routes)}
    turning = route[(1771971, 1771970, 1771845, 1771849, 1771918, 1771907, 1771850, 1771957, 1771929, 1771888)]
    lone = traffic.truck_drive.poses[turning][240:330, :2]  # 120-165 m along the route
    centre = traffic.rxy[traffic.offset[turning] + np.arange(240, 330)]
    assert np.hypot(*(lone - centre).T).max() > 0.5  # the lone truck runs wide of its centre line
    traffic.veh = Vehicles()
    _place_car(traffic, turning, 120.5, 0.0, length=6.9, width=2.4)
    _place_car(traffic, route[(1771935, 1771933, 1771890, 1771940, 1771852, 1771905, 1771930, 1771955, 1771844,
                               1771909)], 73.0, 0.0, length=4.3, width=1.8)
    pairs = pairs_at_zones(traffic, traffic.veh.length / 2, np.zeros(2, dtype=bool))
    assert np.isfinite(pairs.zone[0, 1]) and pairs.d_out[0, 1] > 0  # the truck has its zone with the car ahead
    assert not traffic.junction._passes_clear(0, 1, pairs)


@pytest.mark.parametrize("folder", ["01_bendplatz", "02_frankenburg", "03_heckstrasse", "04_aseag"])
def test_no_collisions_on_the_real_ind_maps(ind_maps: Path, folder: str, tmp_path: Path) -> None:
    """The short version of the benchmark's check (benchmarks/realism.py reports 10 minutes per map):
    no two footprints overlap and vehicles stay on the drivable lanelets (routes no car can drive
    are dropped: Heckstrasse's two would put 1.8 % of its states off them)."""
    osm = str(next((ind_maps / folder).glob("location*.osm")))
    lmap = place_map(osm, tmp_path).load()
    logs, _ = simulate_logs(lmap, 3.0, default_config(osm), seed=1, warn=lambda m: None)
    r = measure(logs, lmap)
    assert r.vehicles >= 20
    assert r.overlapping_pairs == 0
    assert r.inside_drivable > 0.999


def test_no_arrival_appears_in_a_zone_a_coming_vehicle_cannot_stop_for(ind_maps: Path, tmp_path: Path) -> None:
    """On Aseag an entry curve started 1 m from its zone with a passing route: an arrival there
    made the passing car brake into its zone, where the arrival then clipped it (that entry's
    routes are dropped now: a car cannot follow their corner). Arrivals wait while a vehicle on
    the map is in such a zone or can no longer stop before it; here lanelet 1771440's arrivals,
    whose zone with the route along lanelet 1771641 starts where they appear."""
    osm = str(ind_maps / "04_aseag" / "location4.osm")
    lmap = place_map(osm, tmp_path).load()
    traffic = build_traffic(lmap, default_config(osm), 0, warn=lambda m: None)
    index = {(r.lanelets[0], r.lanelets[-1]): k for k, r in enumerate(traffic.routes)}
    passing, entering = index[(1771641, 1771641)], index[(1771440, 1771533)]
    enter = np.nanmin(traffic.c.wide_enter[passing, entering])
    assert np.nanmin(traffic.c.wide_enter[entering, passing]) < 3.0  # the arrival's zone: at its start

    def taken_with_one_at(s: float, v: float) -> bool:
        traffic.veh = Vehicles()
        _place_car(traffic, passing, s, v)
        return traffic.arrivals.zone_taken_at_entry(entering, 2.0, traffic)

    assert taken_with_one_at(enter - 10.0, 8.0)  # 10 m short at 8 m/s: it needs 12.7 m to stop
    assert taken_with_one_at(enter + 1.0, 0.0)  # standing in the zone
    assert not taken_with_one_at(enter - 30.0, 8.0)  # it can still stop: the arrival comes, it waits
    assert not taken_with_one_at(enter - 10.0, 2.0)


def test_routes_no_car_can_drive_are_dropped_with_a_warning(ind_maps: Path, tmp_path: Path) -> None:
    """Heckstrasse has a corner sharper than any car turns (centreline radius 2.1 m): a car
    driving those two routes ran 5 m off the lanelets. They are dropped with a warning naming
    their lanelets; the conflicts of the rest are exactly what building them alone gives."""
    osm = str(ind_maps / "03_heckstrasse" / "location3.osm")
    lmap = place_map(osm, tmp_path).load()
    cfg = default_config(osm)
    said: list[str] = []
    traffic = build_traffic(lmap, cfg, 0, warn=said.append)
    routes, conflicts = traffic.routes, traffic.c
    everything = build_routes(lmap, cfg.speed_limit)
    assert len(everything) - len(routes) == len(said) == 2
    dropped = [r for r in everything if r.lanelets not in [k.lanelets for k in routes]]
    for route, line in zip(dropped, said, strict=True):
        assert f"route from lanelet {route.lanelets[0]} to {route.lanelets[-1]} dropped" in line
        assert "leaves the drivable lanelets by" in line and str(lmap.path) in line
    alone = Traffic(lmap, routes, build_conflicts(lmap, routes), cfg, np.random.default_rng(0))
    driven = DrivenPaths(alone.solo_drive(4.9).poses,
                         [p if ok else None for p, ok in zip(alone.truck_drive.poses, alone.truck_route, strict=True)])
    rebuilt = build_conflicts(lmap, routes, driven)
    for name in ("enter", "leave", "priority", "wide_enter", "wide_leave", "wide_priority"):
        np.testing.assert_array_equal(getattr(conflicts, name), getattr(rebuilt, name))
    assert traffic.solo_drive(4.9).excursion.max() <= OFF_ROAD_TOLERANCE_M
    probe = Traffic(lmap, everything, build_conflicts(lmap, everything), cfg, np.random.default_rng(0))
    assert np.sort(probe.solo_drive(4.9).excursion)[-2] > 3.0  # the two dropped ones: metres off the road


def test_routes_whose_corners_a_car_cannot_follow_are_dropped(ind_maps: Path, tmp_path: Path) -> None:
    """On Aseag a lone car on five routes ran 3.0-5.8 m beside the centre line (a corner of 2.7 m
    radius), through the lanes beside but on drivable lanelets; one ran onto a walker waiting at
    the kerb of another lane. Such routes are dropped with a warning naming their lanelets: a
    car on each route that is kept keeps its centre within OFF_LANE_M of the centre line."""
    osm = str(ind_maps / "04_aseag" / "location4.osm")
    lmap = place_map(osm, tmp_path).load()
    said: list[str] = []
    plan = plan_traffic(lmap, default_config(osm), said.append)
    beside = [line for line in said if "beside its centre line" in line]
    assert len(beside) == 5 and all("through other lanes" in line for line in beside)
    assert {line.split("route from lanelet ")[1].split(" ")[0] for line in beside} == {"1771504", "1771534"}
    probe = Traffic(lmap, plan.routes, plan.conflicts, plan.cfg, np.random.default_rng(0))
    car = probe.solo_drive(4.9)
    assert max(_beside_route(r, poses)[0] for r, poses in zip(plan.routes, car.poses, strict=True)) <= OFF_LANE_M


def test_trucks_only_drive_routes_whose_turns_they_can_follow(ind_maps: Path, tmp_path: Path) -> None:
    """On Aseag a lone 8 m truck runs up to 8 m wide of some tight turns that cars take: half the
    arrivals trucks, none of them leaves the drivable lanelets by more than the tolerance."""
    osm = str(ind_maps / "04_aseag" / "location4.osm")
    lmap = place_map(osm, tmp_path).load()
    cfg = replace(default_config(osm), truck_share=0.5)
    logs, _ = simulate_logs(lmap, 3.0, cfg, seed=1)
    trucks = [g for g in logs if g.agent_class == "truck_bus"]
    assert len(trucks) > 10
    area = lmap.drivable_area()
    off = max(float(shapely.distance(area, shapely.points(np.c_[g.x, g.y])).max()) for g in trucks)
    assert off <= OFF_ROAD_TOLERANCE_M, off


def test_walkers_and_vehicles_keep_apart_on_a_real_map(ind_maps: Path, tmp_path: Path) -> None:
    """Vehicles stop for a walker in their path, and walkers wait at the kerb rather than step in
    front of (or into the side of) a vehicle that cannot stop: on Aseag, with walkers ignoring
    vehicles and vehicles ignoring walkers, a walker touched a vehicle (0.00 m) in these 3 minutes."""
    osm = str(ind_maps / "04_aseag" / "location4.osm")
    lmap = place_map(osm, tmp_path).load()
    cfg = replace(default_config(osm), pedestrians_per_minute=20.0)
    logs, _ = simulate_logs(lmap, 3.0, cfg, seed=1)
    r = measure(logs, lmap)
    walkers = [g for g in logs if g.agent_class in ("pedestrian", "bicycle")]
    assert len(walkers) > 40
    assert r.min_walker_gap > 0.25
    assert any(0.0 in g.v for g in walkers)  # some walker did wait


def test_a_walker_appears_only_where_no_vehicle_blocks_its_start(ind_maps: Path, tmp_path: Path) -> None:
    """An arrival waits until its start is clear, in the order drawn: otherwise on Frankenburg
    (recording 0 of seed 4, default demand) a pedestrian appears at the start of its walk 0.02 m
    from a car's front corner, in the path of a car that can no longer stop, and the walker walks
    through the standing car (0.00 m)."""
    osm = str(ind_maps / "02_frankenburg" / "location2.osm")
    lmap = place_map(osm, tmp_path).load()
    traffic = plan_traffic(lmap, default_config(osm), lambda m: None).traffic(4)
    while len(traffic.veh) < 3:
        traffic.step()
    veh = traffic.veh
    normal = np.array([-np.sin(veh.psi[0]), np.cos(veh.psi[0])])
    beside = np.array([veh.x[0], veh.y[0]]) + (veh.width[0] / 2 + 0.5) * normal
    far = beside + 1000.0
    crowd = traffic.crowd
    assert crowd.start_blocked(np.stack([beside, far]), traffic).tolist() == [True, False]
    walkers, drawn = len(crowd.walkers), len(crowd.arriving)
    crowd.arriving.append(("pedestrian", np.stack([beside, beside + 5 * normal]), 1.2))
    crowd.spawn(-1.0, traffic)  # before any scheduled arrival: only the waiting ones
    assert len(crowd.walkers) == walkers and len(crowd.arriving) == drawn + 1
    veh.x = veh.x + 1000.0  # every vehicle gone from the start
    crowd.spawn(-1.0, traffic)
    assert len(crowd.walkers) == walkers + drawn + 1 and not crowd.arriving
    assert np.allclose(crowd.walkers[-1].xy, beside)


def _overlaps_and_gridlock(spec: str, folder: Path, kind: str, minutes: float, seed: int) -> tuple[int, float]:
    lmap = place_map(spec, folder).load()
    logs, _ = simulate_logs(lmap, minutes, default_config(kind), seed, warn=lambda m: None)
    result = measure(logs, lmap)
    return result.overlapping_pairs, result.longest_gridlock_s


@pytest.mark.parametrize("kind", sorted(GENERATED))
def test_no_two_vehicles_overlap_on_map_variants_never_tuned_on(kind: str, tmp_path: Path) -> None:
    """Collision-freedom is a property of the simulator, not of the maps it was tuned on: generated
    maps with other radii, ring lanes, arm counts and entry angles, each with two seeds."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from pipeline.simulate.mapgen import variant

    @settings(max_examples=3, deadline=None, derandomize=True, database=None)
    @given(shape=st.integers(0, 10**6), seed=st.integers(0, 10**6))
    def check(shape: int, seed: int) -> None:
        osm = tmp_path / f"{kind}-{shape}" / "location9.osm"
        variant(kind, shape).write(osm)
        overlaps, gridlock = _overlaps_and_gridlock(str(osm), tmp_path / f"out-{kind}-{shape}-{seed}", kind, 2.0, seed)
        assert overlaps == 0, f"variant {shape}, seed {seed}: {overlaps} overlapping pairs"
        assert gridlock < 60.0, f"variant {shape}, seed {seed}: {gridlock:.0f} s gridlock"

    check()
    for shape, seed in ((0, 1),):  # a roundabout of five arms where an entering and a leaving car met
        osm = tmp_path / f"{kind}-fixed-{shape}" / "location9.osm"
        variant(kind, shape).write(osm)
        assert _overlaps_and_gridlock(str(osm), tmp_path / f"fixed-{kind}", kind, 3.0, seed)[0] == 0


@pytest.mark.parametrize("location", ["01_bendplatz", "02_frankenburg", "03_heckstrasse", "04_aseag"])
def test_no_two_vehicles_overlap_on_the_real_maps(ind_maps: Path, tmp_path: Path, location: str) -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    osm = next((ind_maps / location).glob("location*.osm"))

    @settings(max_examples=2, deadline=None, derandomize=True, database=None)
    @given(seed=st.integers(0, 10**6))
    def check(seed: int) -> None:
        overlaps, gridlock = _overlaps_and_gridlock(str(osm), tmp_path / f"out-{seed}", str(osm), 2.0, seed)
        assert overlaps == 0 and gridlock < 60.0, f"seed {seed}: {overlaps} overlaps, {gridlock:.0f} s gridlock"

    check()
