"""``starnet simulate``: realistic recordings in the official inD format on Lanelet2 maps.

Per recording: warm the traffic up (not recorded), simulate at 10 Hz, then write 25 Hz tracks
as a drone tracker would report them: positions and headings interpolated in time with
centimetre, smooth (low-pass) noise; velocities and accelerations from the noise-free motion
(trackers smooth). The map is read through the same reader and projection as ``prepare inD``,
so simulated positions and staged positions live in one frame.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import MapConfig
from pipeline.errors import InputError
from pipeline.infra.ownership import check_output
from pipeline.infra.store import atomic_path, sweep_dead_temporaries
from pipeline.maps.lanelet_map import LaneletMap
from pipeline.maps.osm import read_osm, utm_projector
from pipeline.simulate.mapgen import GENERATED, GENERATED_ORIGIN_UTM, GENERATED_PX_TO_METER, write_generated
from pipeline.simulate.routes import (
    DS,
    LARGEST_CAR_M,
    Conflicts,
    DrivenPaths,
    Route,
    build_conflicts,
    build_routes,
    no_conflicts,
)
from pipeline.simulate.traffic import OFF_ROAD_TOLERANCE_M, AgentLog, SoloDrive, Traffic, TrafficConfig
from pipeline.staging.datasets.base import MapSource
from pipeline.staging.datasets.ind import LOCATIONS as IND_LOCATIONS
from pipeline.staging.datasets.ind import UTM_ZONE
from pipeline.staging.datasets.ind_format import IndRecordingMeta, IndTrack, write_ind_recording

FPS = 25.0
STEPS_PER_MINUTE = 600
NOISE_SIGMA_M = 0.012
NOISE_CLIP_M = 0.03
HEADING_JITTER_RAD = 0.004
#: Per-frame pole of each of the jitter's three low-pass stages, and the taps that keep 99.99 % of it.
NOISE_POLE = 0.93
NOISE_TAPS = 128


@dataclass(frozen=True)
class SimMap:
    """A map placed in the inD layout, with the UTM origin its recordings use."""

    location_id: int
    path: Path
    origin: tuple[float, float]
    px_to_meter: float

    def load(self) -> LaneletMap:
        return MapSource("inD", self.path.parent.name, self.path, UTM_ZONE, self.origin).load(MapConfig())


def place_map(spec: str, out: Path) -> SimMap:
    """``spec`` is a generated map name or a path to a Lanelet2 .osm file; put it under out/maps."""
    maps_dir = out / "maps" / "lanelets"
    if spec in GENERATED:
        location_id, path = write_generated(spec, maps_dir)
        return SimMap(location_id, path, GENERATED_ORIGIN_UTM, GENERATED_PX_TO_METER)
    src = Path(spec)
    if not src.is_file():
        raise InputError(spec, f"not a generated map ({', '.join(GENERATED)}) nor an existing .osm file")
    match = re.match(r"^location(\d+)$", src.stem)
    location_id = int(match.group(1)) if match else 9
    folder = src.parent.name if re.match(r"^\d\d_", src.parent.name) else f"{location_id:02d}_{src.stem}"
    target = maps_dir / folder / f"location{location_id}.osm"
    target.parent.mkdir(parents=True, exist_ok=True)
    if src.resolve() != target.resolve():
        shutil.copyfile(src, target)
    if location_id in IND_LOCATIONS and match:
        loc = IND_LOCATIONS[location_id]
        return SimMap(location_id, target, (loc.x_utm_origin, loc.y_utm_origin), loc.ortho_px_to_meter)
    # Any other map: the origin is the UTM position of its first node, rounded to a metre.
    data = read_osm(target, utm_projector(UTM_ZONE, offset_xy=(0.0, 0.0)))
    x0, y0 = next(iter(data.node_xy.values()))
    return SimMap(location_id, target, (float(round(x0)), float(round(y0))), GENERATED_PX_TO_METER)


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


@dataclass(frozen=True)
class TrafficPlan:
    """A map's traffic before its first vehicle: the routes a car can drive, their conflict
    zones and the lone truck's drive on each. No seed enters it, so the recordings of one
    ``simulate`` share one plan."""

    lmap: LaneletMap
    cfg: TrafficConfig
    routes: list[Route]
    conflicts: Conflicts
    truck_drive: SoloDrive

    def traffic(self, seed: int) -> Traffic:
        """A fresh traffic on the plan, its arrivals drawn from ``seed``."""
        return Traffic(self.lmap, self.routes, self.conflicts, self.cfg, np.random.default_rng(seed),
                       self.truck_drive)


#: m a lone car's centre may run beside its route's centre line: half of a 3 m lane, the narrowest
#: of the real maps'. A corner sharper than a car can turn (a 2.7 m radius on Aseag) took cars
#: 3-6 m wide, through the lanes beside, onto a walker waiting at the kerb of another lane.
OFF_LANE_M = 1.5


def _beside_route(route: Route, poses: np.ndarray) -> tuple[float, int]:
    """How far a lone vehicle's centre (``poses``: (M, 3) as it passed each route point) ran
    beside the route's centre line at most, and at which route point."""
    dx, dy = poses[:, 0] - route.xy[:, 0], poses[:, 1] - route.xy[:, 1]
    lateral = np.abs(-np.sin(route.heading) * dx + np.cos(route.heading) * dy)
    k = int(np.argmax(lateral))
    return float(lateral[k]), k


def plan_traffic(lmap: LaneletMap, cfg: TrafficConfig, warn: Callable[[str], None] = _warn) -> TrafficPlan:
    """The map's traffic plan on the routes that a car can drive without leaving the drivable
    lanelets or running more than OFF_LANE_M beside the route; each other route (a corner sharper
    than any car turns, borders that do not join) is dropped with a warning naming its lanelets
    and where the car left the road or its lane."""
    routes = build_routes(lmap, cfg.speed_limit)
    if not routes:
        raise InputError(lmap.path, "no drivable route from an entry lanelet to an exit lanelet")
    # Lone vehicles meet no one: the routes need no zones to be driven alone.
    traffic = Traffic(lmap, routes, no_conflicts(routes), cfg, np.random.default_rng(0))
    car = traffic.solo_drive(LARGEST_CAR_M[0])
    beside = [_beside_route(route, poses) for route, poses in zip(routes, car.poses, strict=True)]
    for route, metres, s, (wide, at_point) in zip(routes, car.excursion, car.where, beside, strict=True):
        if metres > OFF_ROAD_TOLERANCE_M:
            at = route.lanelets[route.point_lanelet[min(int(s / DS), len(route.s) - 1)]]
            why = f"leaves the drivable lanelets by {metres:.1f} m on lanelet {at}"
        elif wide > OFF_LANE_M:
            why = (f"runs {wide:.1f} m beside its centre line on lanelet "
                   f"{route.lanelets[route.point_lanelet[at_point]]}, through other lanes")
        else:
            continue
        warn(f"{lmap.path}: route from lanelet {route.lanelets[0]} to {route.lanelets[-1]} dropped: "
             f"a car driving it {why}")
    keep = np.flatnonzero((car.excursion <= OFF_ROAD_TOLERANCE_M) & (np.array([w for w, _ in beside]) <= OFF_LANE_M))
    if not len(keep):
        raise InputError(lmap.path, "no route that a car can drive without leaving the drivable lanelets")
    # On tight curves the steering lags the centreline and a truck's corners swing out of its
    # lane: the zones are drawn anew from the paths that the cars and trucks actually sweep.
    kept = [routes[k] for k in keep]
    driven = DrivenPaths(car=[car.poses[k] for k in keep],
                         truck=[traffic.truck_drive.poses[k] if traffic.truck_route[k] else None for k in keep])
    return TrafficPlan(lmap, cfg, kept, build_conflicts(lmap, kept, driven), traffic.truck_drive.subset(keep))


def build_traffic(lmap: LaneletMap, cfg: TrafficConfig, seed: int, warn: Callable[[str], None] = _warn) -> Traffic:
    """The map's traffic (``plan_traffic``), its arrivals drawn from ``seed``."""
    return plan_traffic(lmap, cfg, warn).traffic(seed)


def simulate_logs(lmap: LaneletMap, minutes: float, cfg: TrafficConfig, seed: int,
                  warn: Callable[[str], None] = _warn, plan: TrafficPlan | None = None) -> tuple[list[AgentLog], int]:
    """Run traffic for warm-up + ``minutes``; returns every agent's log and the warm-up steps.
    ``plan``: the map's ``plan_traffic`` for ``cfg``, where the caller has it."""
    traffic = (plan or plan_traffic(lmap, cfg, warn)).traffic(seed)
    warmup = round(cfg.warmup_s * 10)
    for _ in range(warmup + round(minutes * STEPS_PER_MINUTE)):
        traffic.step()
    return list(traffic.logs.values()), warmup


def recording_logs(lmap: LaneletMap, minutes: float, cfg: TrafficConfig, seed: int, rec_id: int,
                   warn: Callable[[str], None] = _warn,
                   plan: TrafficPlan | None = None) -> tuple[list[AgentLog], int, np.random.Generator]:
    """The traffic of recording ``rec_id`` of ``simulate(..., seed=seed)``: every agent's log,
    the warm-up steps, and the generator that then draws the recording's tracker noise."""
    rng = np.random.default_rng([seed, rec_id])
    logs, warmup = simulate_logs(lmap, minutes, cfg, int(rng.integers(2**31)), warn, plan)
    return logs, warmup, rng


def _smooth_noise(rng: np.random.Generator, n: int, sigma: float, clip: float) -> np.ndarray:
    """(n,) stationary tracker jitter of standard deviation ``sigma``, softly bounded by ``clip``.

    White noise through three first-order low-pass stages (NOISE_POLE per frame, a time constant
    of about half a second each): drone trackers smooth their tracks, so the jitter is slow and
    its third differences (jerk) stay near the real recordings' (a single stage's kinks made the
    jerk of standing vehicles 6x the real median). tanh, not a hard clip, so no kinks either.
    """
    kernel = NOISE_POLE ** np.arange(NOISE_TAPS)
    kernel = np.convolve(np.convolve(kernel, kernel), kernel)
    white = rng.normal(0.0, 1.0, n + len(kernel) - 1)
    out = np.convolve(white, kernel, mode="valid") * (sigma / np.linalg.norm(kernel))
    return clip * np.tanh(out / clip)


def to_ind_tracks(logs: list[AgentLog], warmup: int, steps: int,
                  rng: np.random.Generator) -> list[tuple[IndTrack, AgentLog]]:
    """Cut the logs to the recorded window and resample them to 25 Hz with tracker noise.

    Returns each written track with the log it came from (track ids are 0, 1, ... in order).
    """
    tracks: list[tuple[IndTrack, AgentLog]] = []
    for log in logs:
        k = log.first_step + np.arange(len(log.x)) - warmup  # recording steps
        keep = (k >= 0) & (k < steps)
        if keep.sum() < 2:
            continue
        k = k[keep]
        x, y = np.asarray(log.x)[keep], np.asarray(log.y)[keep]
        psi, _v = np.unwrap(np.asarray(log.psi)[keep]), np.asarray(log.v)[keep]
        t = k / 10.0
        frames = np.arange(int(np.ceil(t[0] * FPS - 1e-9)), int(np.floor(t[-1] * FPS + 1e-9)) + 1)
        if len(frames) < 2:
            continue
        tf = frames / FPS
        xs, ys, hs = np.interp(tf, t, x), np.interp(tf, t, y), np.interp(tf, t, psi)
        vx, vy = np.gradient(xs, 1 / FPS), np.gradient(ys, 1 / FPS)
        n = len(frames)
        xs = xs + _smooth_noise(rng, n, NOISE_SIGMA_M, NOISE_CLIP_M)
        ys = ys + _smooth_noise(rng, n, NOISE_SIGMA_M, NOISE_CLIP_M)
        hs = hs + _smooth_noise(rng, n, HEADING_JITTER_RAD, 3 * HEADING_JITTER_RAD)
        tracks.append((IndTrack(len(tracks), log.agent_class, int(frames[0]), xs, ys, hs, round(log.length, 2),
                                round(log.width, 2), vx, vy), log))
    return tracks


@dataclass
class SimulateReport:
    location_id: int
    recordings: list[Path]
    tracks: int
    rows: int


#: Vehicles per minute per entry lanelet that keep each generated map busy but flowing: the
#: real recordings' intersections and roundabouts have 3-10 % of their targets standing for a
#: whole window, and demand near a map's capacity makes queues of most of them.
DEFAULT_ARRIVALS = {"intersection": 2.5, "roundabout": 1.5, "merge": 3.0}
#: The same for any other map (a real one): per entry lanelet, of which real maps have many.
OTHER_MAP_ARRIVALS = 2.0


def default_config(map_spec: str) -> TrafficConfig:
    return TrafficConfig(arrivals_per_minute=DEFAULT_ARRIVALS.get(map_spec, OTHER_MAP_ARRIVALS))


#: Called with each recording's id, its agents' noise-free logs and the map it ran on.
RecordingObserver = Callable[[int, list[AgentLog], LaneletMap], None]


def existing_recordings(out: Path) -> list[int]:
    """Ids of the inD recordings (XX_tracks.csv) a folder already holds."""
    data = Path(out) / "data"
    ids = [p.name.split("_", 1)[0] for p in data.glob("*_tracks.csv")] if data.is_dir() else []
    return sorted(int(i) for i in ids if i.isdigit())


#: What a simulate output folder holds; --overwrite replaces only such a folder.
OUTPUT_ENTRIES = frozenset({"data", "maps"})


def _output_folder(out: Path, first_recording: int, overwrite: bool) -> Path:
    """Where this run writes: a new folder beside ``out`` that replaces it whole at the end (a
    new or --overwrite output: a kill leaves the old folder, or none, never a mixture), or
    ``out`` itself when the run adds recordings after the ones it holds (--first-recording)."""
    held = existing_recordings(out)
    if held and not overwrite and first_recording <= held[-1]:
        raise InputError(out, f"holds recordings {held[0]:02d}-{held[-1]:02d}: --overwrite replaces them, "
                              f"--first-recording {held[-1] + 1} adds to them, or choose another --out")
    if held and not overwrite:
        return out
    if out.is_dir() and overwrite:
        others = sorted(p.name for p in out.iterdir() if p.name not in OUTPUT_ENTRIES)
        if others:
            raise InputError(out, f"holds {others[0]!r}, which no simulate wrote: --overwrite replaces only a "
                                  "simulate output folder")
    elif out.is_dir() and any(out.iterdir()):
        return out  # a folder of the user's that holds no recording: data/ and maps/ go beside the rest
    sweep_dead_temporaries(out)
    work = atomic_path(out)
    shutil.rmtree(work, ignore_errors=True)
    return work


def _land(work: Path, out: Path) -> None:
    """Put a finished output folder in the place of ``out`` (and of its old contents)."""
    if work == out:
        return
    old = None
    if out.exists():
        old = out.with_name(atomic_path(out).name + ".old")
        out.rename(old)
    work.rename(out)
    if old is not None:
        shutil.rmtree(old)


def simulate(out: Path, map_spec: str = "intersection", minutes: float = 2.0, recordings: int = 1,
             seed: int = 0, first_recording: int = 0, cfg: TrafficConfig | None = None,
             observe: RecordingObserver | None = None, warn: Callable[[str], None] = _warn,
             overwrite: bool = False) -> SimulateReport:
    """Write ``recordings`` recordings of ``minutes`` each on one map into ``out`` (inD layout);
    ``observe`` sees each recording's traffic as simulated (a benchmark measures it without
    simulating it again); ``warn`` gets each dropped route once. A folder that holds
    recordings is refused unless ``overwrite`` (replaced whole) or ``first_recording`` comes
    after them (added to it).

    >>> report = starnet.simulate(tmp / "sim", "roundabout", minutes=0.2, seed=1)
    >>> sorted(p.name for p in (tmp / "sim" / "data").glob("*_tracks.csv"))
    ['00_tracks.csv']
    """
    said: set[str] = set()

    def warn_once(message: str) -> None:
        if message not in said:
            said.add(message)
            warn(message)

    cfg = cfg or default_config(map_spec)
    if minutes <= 0 or recordings < 1:
        raise InputError("simulate", "--minutes must be > 0 and --recordings >= 1")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "is a file, not a folder (--out names the folder to write)")
    check_output(out, "--out", "raw")
    final, out = out, _output_folder(out, first_recording, overwrite)
    try:
        report = _simulate_into(out, map_spec, minutes, recordings, seed, first_recording, cfg, observe, warn_once)
        _land(out, final)
    finally:
        if out != final:
            shutil.rmtree(out, ignore_errors=True)
    return dataclasses.replace(report, recordings=[final / p.relative_to(out) for p in report.recordings])


def _simulate_into(out: Path, map_spec: str, minutes: float, recordings: int, seed: int, first_recording: int,
                   cfg: TrafficConfig, observe: RecordingObserver | None, warn_once: Callable[[str], None]
                   ) -> SimulateReport:
    sim_map = place_map(map_spec, out)
    lmap = sim_map.load()
    plan = plan_traffic(lmap, cfg, warn_once)
    written, n_tracks, n_rows = [], 0, 0
    steps = round(minutes * STEPS_PER_MINUTE)
    for r in range(recordings):
        rec_id = first_recording + r
        logs, warmup, rng = recording_logs(lmap, minutes, cfg, seed, rec_id, warn_once, plan)
        if observe is not None:
            observe(rec_id, logs, lmap)
        tracks = [t for t, _ in to_ind_tracks(logs, warmup, steps, rng)]
        meta = IndRecordingMeta(rec_id, sim_map.location_id, sim_map.origin[0], sim_map.origin[1],
                                sim_map.px_to_meter, FPS, cfg.speed_limit)
        paths = write_ind_recording(out / "data", meta, tracks)
        written.append(paths[0])
        n_tracks += len(tracks)
        n_rows += sum(len(t.x) for t in tracks)
    return SimulateReport(sim_map.location_id, written, n_tracks, n_rows)
