"""The paper's Table I, end to end: train all five models under one budget, then evaluate them.

Every model gets the same command line (`starnet fit ... --cpu-budget MINUTES --threads T`, the
default `--recipe cpu` unless told otherwise): the same CPU-minutes each,
whatever else shares the machine. `--jobs N` trains N models at a time (give each `--threads 1`
on a machine of N cores); an interrupted table resumes its runs (a finished run is left as it
is). Then `starnet evaluate --table` writes RUNS/table1.md and RUNS/table1.csv.

    # the shared INTERACTION data (staged and sampled with --joint), two models at a time:
    python benchmarks/table1.py --data STAGED --runs runs/interaction --cpu-minutes 30 --jobs 2 --threads 1

    # on a GPU: a wall-clock budget instead
    python benchmarks/table1.py --data STAGED --runs runs/gpu --minutes 60 --device cuda --recipe paper \
        --batch-size 32

    # simulated inD recordings over the four real inD maps, staged here first:
    python benchmarks/table1.py --simulate-ind ../shared/data/inD-maps/lanelets --data staged-ind \\
        --runs runs/ind --cpu-minutes 30 --jobs 2 --threads 1
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODELS = ("starnet", "joint-starnet", "joint-starnet-no-mask", "vectornet", "ffw-asp")


def command(*args: str) -> list[str]:
    print("$ starnet " + " ".join(args), flush=True)
    return [sys.executable, str(REPO / "cli.py"), *args]


def run(*args: str) -> None:
    subprocess.run(command(*args), check=True, cwd=REPO)


def run_parallel(jobs: list[list[str]], at_once: int) -> None:
    """Each job a `starnet` argument list, ``at_once`` of them running at a time; stop on a failure."""
    waiting, running = list(jobs), []
    while waiting or running:
        while waiting and len(running) < at_once:
            running.append(subprocess.Popen(command(*waiting.pop(0)), cwd=REPO))
        time.sleep(1.0)
        for proc in [p for p in running if p.poll() is not None]:
            running.remove(proc)
            if proc.returncode:
                for other in running:
                    other.terminate()
                raise SystemExit(f"failed ({proc.returncode}): {' '.join(proc.args)}")


def simulate_ind(maps: Path, data: Path, minutes: float, seed: int) -> None:
    """Simulated recordings over every real inD map, as one inD release, staged and sampled."""
    raw = data.with_name(data.name + "-raw")
    for i, osm in enumerate(sorted(maps.glob("*/location*.osm"))):
        run("simulate", "--out", str(raw), "--map", str(osm), "--minutes", str(minutes), "--recordings", "2",
            "--first-recording", str(2 * i), "--seed", str(seed + i))
    run("prepare", "inD", "--raw", str(raw), "--out", str(data))
    run("sample", "--data", str(data), "--joint")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--cpu-minutes", type=float, default=30.0, help="training budget per model (CPU minutes)")
    ap.add_argument("--minutes", type=float, default=0.0, help="wall-clock budget per model instead (GPU runs)")
    ap.add_argument("--jobs", type=int, default=1, help="models trained at the same time")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--recipe", default="cpu", help="`starnet fit --recipe` (cpu, or paper for GPU runs)")
    ap.add_argument("--batch-size", type=int, default=None, help="default: the recipe's")
    ap.add_argument("--lr", type=float, default=None, help="default: the recipe's")
    ap.add_argument("--size", default=None, help="default: the recipe's (cpu: fast)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--models", nargs="+", default=list(MODELS))
    ap.add_argument("--simulate-ind", type=Path, default=None, help="inD maps folder: simulate, stage, sample first")
    ap.add_argument("--sim-minutes", type=float, default=10.0, help="simulated minutes per recording")
    args = ap.parse_args()
    if args.simulate_ind is not None:
        simulate_ind(args.simulate_ind, args.data, args.sim_minutes, args.seed)
    budget = ["--time-budget", str(args.minutes)] if args.minutes else ["--cpu-budget", str(args.cpu_minutes)]
    chosen = [(flag, value) for flag, value in (("--batch-size", args.batch_size), ("--lr", args.lr),
                                                 ("--size", args.size)) if value is not None]
    jobs = [["fit", "--data", str(args.data), "--model", name, "--out", str(args.runs / name), "--recipe", args.recipe,
             "--epochs", "100", *budget, "--threads", str(args.threads), "--seed", str(args.seed), "--device",
             args.device, "--resume", *[str(x) for pair in chosen for x in pair]]
            for name in args.models]
    run_parallel(jobs, args.jobs)
    run("evaluate", "--table", *[str(args.runs / n) for n in args.models], "--markdown",
        str(args.runs / "table1.md"), "--csv", str(args.runs / "table1.csv"))


if __name__ == "__main__":
    main()
