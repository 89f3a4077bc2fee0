"""The paper's Table I, end to end: train its five models and the map-less mlp under one budget,
then evaluate them.

Every row gets the same CPU-minutes (`starnet fit ... --cpu-budget`, the default `--recipe cpu`
unless told otherwise), whatever else shares the machine:
- starnet, vectornet, ffw-asp, mlp: the whole budget each, from scratch;
- joint-starnet and joint-starnet-no-mask: `--init` from a StarNet run trained for the first half
  of the budget (RUNS/starnet-half, also a row of the table), then the second half each.
`--jobs N` trains N runs at a time (give each `--threads 1` on a machine of N cores), each joint
run as soon as the half-budget StarNet is done; an interrupted table resumes its runs (a finished
run is left as it is). Then `starnet evaluate --table` writes RUNS/table1.md and RUNS/table1.csv.
`--no-warm-start` trains the joint models from scratch for the whole budget (the first protocol).

    # the shared INTERACTION data (staged and sampled with --joint), two models at a time:
    python benchmarks/table1.py --data STAGED --runs runs/interaction --cpu-minutes 30 --jobs 2 --threads 1

    # on a GPU: a wall-clock budget instead; the paper's sizes and schedule (10 epochs, batch 8,
    # lr 1e-4, plateau) for StarNet and the joint-StarNet warm-started from it, 8 minutes in all:
    python benchmarks/table1.py --data STAGED --runs runs/gpu --minutes 8 --device cuda --recipe paper \
        --threads 0 --models joint-starnet

    # simulated inD recordings over the four real inD maps, staged here first:
    python benchmarks/table1.py --simulate-ind ../shared/data/inD-maps/lanelets --data staged-ind \\
        --runs runs/ind --cpu-minutes 30 --jobs 2 --threads 1
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The rows: the paper's five models and the map-less `mlp` (what a user would pick
#: instead when the map does not pay).
MODELS = ("starnet", "joint-starnet", "joint-starnet-no-mask", "vectornet", "ffw-asp", "mlp")
JOINT = {"joint-starnet", "joint-starnet-no-mask"}
HALF = "starnet-half"  # the StarNet run the joint rows start from


def command(*args: str) -> list[str]:
    print("$ starnet " + " ".join(args), flush=True)
    return [sys.executable, str(REPO / "cli.py"), *args]


def run(*args: str) -> None:
    """One `starnet` command; its own error line is the report when it fails (no traceback here)."""
    code = subprocess.run(command(*args), cwd=REPO).returncode
    if code:
        raise SystemExit(f"failed ({code}): starnet {' '.join(args)}")


@dataclass(frozen=True)
class Job:
    """One `starnet` run: its name (the run folder's), arguments, and the run it starts from (or None)."""

    name: str
    args: list[str]
    after: str | None = None


def run_parallel(jobs: list[Job], at_once: int) -> None:
    """``at_once`` jobs running at a time, each once the job it starts from has finished (in list
    order otherwise); stop on a failure."""
    waiting, running, done = list(jobs), {}, set()
    while waiting or running:
        ready = [j for j in waiting if j.after is None or j.after in done]
        while ready and len(running) < at_once:
            job = ready.pop(0)
            waiting.remove(job)
            running[job.name] = subprocess.Popen(command(*job.args), cwd=REPO)
        time.sleep(1.0)
        for name, proc in [(n, p) for n, p in running.items() if p.poll() is not None]:
            del running[name]
            if proc.returncode:
                for other in running.values():
                    other.terminate()
                raise SystemExit(f"failed ({proc.returncode}): {' '.join(proc.args)}")
            done.add(name)


def table_jobs(args: argparse.Namespace) -> list[Job]:
    """The runs of the table (the half-budget StarNet first where joint rows start from it)."""
    def budget(share: float) -> list[str]:
        return ["--time-budget", str(args.minutes * share)] if args.minutes else \
            ["--cpu-budget", str(args.cpu_minutes * share)]

    chosen = [(flag, value) for flag, value in (("--batch-size", args.batch_size), ("--lr", args.lr),
                                                 ("--epochs", args.epochs)) if value is not None]
    if args.size is not None:
        chosen.append(("--set", f"size={args.size}"))
    common = ["--data", str(args.data), "--recipe", args.recipe, "--threads", str(args.threads),
              "--seed", str(args.seed), "--device", args.device, "--resume", *[str(x) for pair in chosen for x in pair]]

    def fit(name: str, model: str, share: float, *more: str) -> list[str]:
        return ["fit", "--model", model, "--out", str(args.runs / name), *budget(share), *common, *more]

    warm = not args.no_warm_start and any(m in JOINT for m in args.models)
    jobs = [Job(HALF, fit(HALF, "starnet", 0.5))] if warm else []
    for model in args.models:
        if model in JOINT and warm:
            jobs.append(Job(model, fit(model, model, 0.5, "--init", str(args.runs / HALF)), after=HALF))
        else:
            jobs.append(Job(model, fit(model, model, 1.0)))
    return jobs


def simulate_ind(maps: Path, data: Path, minutes: float, seed: int, recordings: int = 2) -> None:
    """Simulated recordings over every real inD map (``recordings`` each), as one inD release,
    staged and sampled."""
    raw = data.with_name(data.name + "-raw")
    for i, osm in enumerate(sorted(maps.glob("*/location*.osm"))):
        # The first map replaces what an earlier run wrote there; the others add after it.
        run("simulate", "--out", str(raw), "--map", str(osm), "--minutes", str(minutes), "--recordings",
            str(recordings), "--first-recording", str(recordings * i), "--seed", str(seed + i),
            *(["--overwrite"] if i == 0 else []))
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
    ap.add_argument("--epochs", type=int, default=None,
                    help="default: the recipe's (cpu: until the budget ends; paper: 10, the paper's schedule)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--models", nargs="+", default=list(MODELS))
    ap.add_argument("--simulate-ind", type=Path, default=None, help="inD maps folder: simulate, stage, sample first")
    ap.add_argument("--sim-minutes", type=float, default=10.0, help="simulated minutes per recording")
    ap.add_argument("--sim-recordings", type=int, default=8,
                    help="simulated recordings per inD map (8 of 10 minutes: 33k training samples, a third "
                         "of the real INTERACTION split's 97k; with 2, StarNet's 10 CPU-minutes see each "
                         "sample ~100 times and its gain over cv is bound by the data)")
    ap.add_argument("--no-warm-start", action="store_true", help="joint models from scratch for the whole budget")
    args = ap.parse_args()
    if args.simulate_ind is not None:
        simulate_ind(args.simulate_ind, args.data, args.sim_minutes, args.seed, args.sim_recordings)
    jobs = table_jobs(args)
    run_parallel(jobs, args.jobs)
    run("evaluate", "--table", *[str(args.runs / j.name) for j in jobs], "--markdown",
        str(args.runs / "table1.md"), "--csv", str(args.runs / "table1.csv"))


if __name__ == "__main__":
    main()
