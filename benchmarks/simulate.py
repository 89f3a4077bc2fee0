"""Benchmark: `starnet simulate` speed (one core) and the realism of its traffic.

Targets: 60 simulated minutes of a busy intersection (~30 vehicles at once)
in under 60 s on one core; a 2-minute recording in under 3 s, as a user runs it (`starnet
simulate`, the import included: the fastest and the median of ``--repeats`` runs per map, on
every generated map and the real inD maps when ../shared has them). Also prints the realism
measures of 10 minutes on every generated map (pipeline.simulate.realism), including the
constant-velocity error at 3 s for turning versus straight vehicles.

``--against DIR`` times another checkout of StarNet (a ``git worktree`` of an older commit)
side by side instead: each CLI run of this checkout at the same time as the same run of DIR's,
one core each, so that the machine's swings in speed (2-3x within minutes on a shared VM) hit
both alike; prints both and the median ratio per map, and nothing else.

    python benchmarks/simulate.py [--minutes 60] [--repeats 3]
    git worktree add /tmp/before HEAD~1 && python benchmarks/simulate.py --against /tmp/before --repeats 5
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import platform
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from benchmarks._measure import measure as measure_command
from pipeline.simulate.mapgen import GENERATED
from pipeline.simulate.realism import measure
from pipeline.simulate.simulator import default_config, place_map, simulate, simulate_logs

REPO = Path(__file__).resolve().parents[1]
IND_MAPS = REPO.parent / "shared" / "data" / "inD-maps" / "lanelets"


def cli_run_seconds(repo: Path, map_spec: str, target: Path) -> float:
    """Wall seconds of ``starnet simulate --map map_spec`` (2 minutes, one recording) of the
    checkout ``repo``, as a fresh process."""
    cmd = [sys.executable, str(repo / "cli.py"), "simulate", "--out", str(target), "--map", map_spec]
    run = measure_command(cmd, os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": str(repo)})
    if run.returncode:
        sys.exit(f"{repo}: starnet simulate --map {map_spec} failed ({run.returncode})")
    return run.wall_s


def cli_seconds(map_spec: str, tmp: Path, repeats: int) -> list[float]:
    """``cli_run_seconds`` of this checkout, ``repeats`` times."""
    return [cli_run_seconds(REPO, map_spec, tmp / f"cli-{Path(map_spec).stem}-{k}") for k in range(repeats)]


def side_by_side(specs: list[str], other: Path, tmp: Path, repeats: int) -> None:
    """Print, per map, the fastest CLI run of ``other`` and of this checkout and the median ratio
    (this / other) over ``repeats`` rounds, the two runs of a round at the same time."""
    print(f"side by side: {other} (A) and {REPO} (B), one core each, {repeats} rounds per map")
    with ThreadPoolExecutor(2) as pool:
        for spec in specs:
            rounds = []
            for k in range(repeats):
                a = pool.submit(cli_run_seconds, other, spec, tmp / f"a-{Path(spec).stem}-{k}")
                b = pool.submit(cli_run_seconds, REPO, spec, tmp / f"b-{Path(spec).stem}-{k}")
                rounds.append((a.result(), b.result()))
            ratio = statistics.median(b / a for a, b in rounds)
            print(f"starnet simulate --map {Path(spec).name}: A fastest {min(a for a, _ in rounds):.2f} s, "
                  f"B fastest {min(b for _, b in rounds):.2f} s, median B/A {ratio:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3, help="CLI runs per map (the machine's speed varies)")
    ap.add_argument("--against", type=Path, help="another StarNet checkout to time side by side")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (one used), python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        specs = sorted(GENERATED) + sorted(str(p) for p in IND_MAPS.glob("*/location*.osm"))
        if args.against is not None:
            if not (args.against / "cli.py").is_file():
                sys.exit(f"{args.against}: not a StarNet checkout (no cli.py)")
            side_by_side(specs, args.against.resolve(), Path(tmp), args.repeats)
            return
        for spec in specs:
            runs = sorted(cli_seconds(spec, Path(tmp), args.repeats))
            print(f"starnet simulate --map {Path(spec).name} (2 minutes, the CLI as a user runs it): fastest "
                  f"{runs[0]:.2f} s, median {runs[len(runs) // 2]:.2f} s wall over {len(runs)} runs")
        sim_map = place_map("intersection", Path(tmp))
        lmap = sim_map.load()
        t0 = time.perf_counter()
        logs, warmup = simulate_logs(lmap, args.minutes, default_config("intersection"), seed=0)
        wall = time.perf_counter() - t0
        steps = np.concatenate([g.first_step + np.arange(len(g.x)) for g in logs if g.agent_class != "pedestrian"])
        counts = np.bincount(steps[steps >= warmup] - warmup)
        print(f"intersection, {args.minutes:.0f} simulated minutes (+{warmup / 600:.0f} min warm-up): {wall:.1f} s "
              f"wall, {len(logs)} vehicles, {counts.mean():.1f} at once on average, {counts.max()} at most")
        t0 = time.perf_counter()
        report = simulate(Path(tmp) / "two", "intersection", minutes=2.0, seed=0)
        print(f"one 2-minute recording, simulated and written as inD CSV: {time.perf_counter() - t0:.2f} s "
              f"({report.rows:,} rows at 25 Hz)")
        for name in sorted(GENERATED):
            sim_map = place_map(name, Path(tmp) / name)
            lmap = sim_map.load()
            logs, _ = simulate_logs(lmap, 10.0, default_config(name), seed=0)
            r = measure(logs, lmap)
            print(f"{name}, 10 min: {r.vehicles} vehicles (max {r.max_concurrent} at once), overlaps "
                  f"{r.overlapping_pairs}, on drivable lanelets {100 * r.inside_drivable:.2f} %, max |lat acc| "
                  f"{r.max_abs_lateral_acc:.2f} m/s2, max speed {r.max_speed:.1f} m/s, turning "
                  f"{100 * r.turning_share:.0f} %, stop-and-go {r.stop_and_go}, CV FDE@3s turning "
                  f"{r.cv_fde_turning:.2f} m vs straight {r.cv_fde_straight:.2f} m "
                  f"({r.cv_fde_turning / r.cv_fde_straight:.1f}x)")


if __name__ == "__main__":
    main()
