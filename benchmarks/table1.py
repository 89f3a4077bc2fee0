"""The paper's Table I, end to end: train all five models under one budget, then evaluate them.

Every model gets the same command line (`starnet fit ... --time-budget MINUTES --threads T`,
cosine schedule), one after another so that none shares the cores with another, then
`starnet evaluate --table` writes RUNS/table1.md and RUNS/table1.csv.

    # the shared INTERACTION data (staged and sampled with --joint):
    python benchmarks/table1.py --data STAGED --runs runs/interaction --minutes 30

    # simulated inD recordings over the four real inD maps, staged here first:
    python benchmarks/table1.py --simulate-ind ../shared/data/inD-maps/lanelets --data staged-ind \\
        --runs runs/ind --minutes 30
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODELS = ("starnet", "joint-starnet", "joint-starnet-no-mask", "vectornet", "ffw-asp")


def run(*args: str) -> None:
    cmd = [sys.executable, str(REPO / "cli.py"), *args]
    print("$ starnet " + " ".join(args), flush=True)
    subprocess.run(cmd, check=True, cwd=REPO)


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
    ap.add_argument("--minutes", type=float, default=30.0, help="training budget per model (wall minutes)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--size", default="paper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--models", nargs="+", default=list(MODELS))
    ap.add_argument("--simulate-ind", type=Path, default=None, help="inD maps folder: simulate, stage, sample first")
    ap.add_argument("--sim-minutes", type=float, default=10.0, help="simulated minutes per recording")
    args = ap.parse_args()
    if args.simulate_ind is not None:
        simulate_ind(args.simulate_ind, args.data, args.sim_minutes, args.seed)
    for name in args.models:
        run("fit", "--data", str(args.data), "--model", name, "--out", str(args.runs / name), "--epochs", "100",
            "--batch-size", str(args.batch_size), "--lr", str(args.lr), "--schedule", "cosine", "--time-budget",
            str(args.minutes), "--threads", str(args.threads), "--size", args.size, "--seed", str(args.seed),
            "--device", args.device, "--max-val-samples", "3000")
    run("evaluate", "--table", *[str(args.runs / n) for n in args.models], "--markdown",
        str(args.runs / "table1.md"), "--csv", str(args.runs / "table1.csv"))


if __name__ == "__main__":
    main()
