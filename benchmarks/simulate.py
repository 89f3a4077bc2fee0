"""Benchmark: `starnet simulate` speed (one core) and the realism of its traffic.

Targets (issues 3 and 19): 60 simulated minutes of a busy intersection (~30 vehicles at once)
in under 60 s on one core; a 2-minute recording in under 3 s, as a user runs it (`starnet
simulate`, the import included: the fastest and the median of ``--repeats`` runs per map, on
every generated map and the real inD maps when ../shared has them). Also prints the realism
measures of 10 minutes on every generated map (pipeline.simulate.realism), including the
constant-velocity error at 3 s for turning versus straight vehicles.

    python benchmarks/simulate.py [--minutes 60] [--repeats 3]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from benchmarks._measure import measure as measure_command
from pipeline.simulate.mapgen import GENERATED
from pipeline.simulate.realism import measure
from pipeline.simulate.run import default_config, place_map, simulate, simulate_logs

REPO = Path(__file__).resolve().parents[1]
IND_MAPS = REPO.parent / "shared" / "data" / "inD-maps" / "lanelets"


def cli_seconds(map_spec: str, tmp: Path, repeats: int) -> list[float]:
    """Wall seconds of ``starnet simulate --map map_spec`` (2 minutes, one recording) as a
    fresh process, ``repeats`` times."""
    out = []
    for k in range(repeats):
        target = tmp / f"cli-{k}"
        cmd = [sys.executable, str(REPO / "cli.py"), "simulate", "--out", str(target), "--map", map_spec]
        run = measure_command(cmd, os.environ | {"OMP_NUM_THREADS": "1"})
        if run.returncode:
            sys.exit(f"starnet simulate --map {map_spec} failed ({run.returncode})")
        out.append(run.wall_s)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3, help="CLI runs per map (the machine's speed varies)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (one used), python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        specs = sorted(GENERATED) + sorted(str(p) for p in IND_MAPS.glob("*/location*.osm"))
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
