"""Benchmark: generalisation to a scenario the model has never seen. StarNet (the default recipe,
``--cpu-budget B``, one thread) trains on every shared INTERACTION scenario but one, then is
evaluated on the val split of the scenarios it trained on and on every recording (train and val
splits) of the held-out one, which no stage of its training saw.

The raw folders are symbolic links into ``--raw`` under ``--work``; rerunning resumes (prepare,
sample and fit skip what is current).

    python benchmarks/leave_one_out.py --hold-out DR_USA_Roundabout_FT --budget 10 --work /tmp/loso
    python benchmarks/leave_one_out.py --hold-out DR_USA_Roundabout_FT --budget 10 --work /tmp/loso \
        --set context_warmup=0.2   # a lever of `starnet fit --set`, in a run of its own beside the default's
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._measure import SHARED_INTERACTION

REPO = Path(__file__).resolve().parents[1]
VAL_LIST = "validation-set-list_INTERACTION-dataset_v1.txt"


def _cli(*args: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, str(REPO / "cli.py"), *args], check=True, env=env, stdout=subprocess.DEVNULL)


def _linked_release(raw: Path, out: Path, scenarios: list[str]) -> Path:
    """A release layout under ``out`` holding only ``scenarios`` (links to ``raw``'s files)."""
    for sub in ("maps", "recorded_trackfiles"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for name in scenarios:
        for link, target in ((out / "maps" / f"{name}.osm", raw / "maps" / f"{name}.osm"),
                             (out / "recorded_trackfiles" / name, raw / "recorded_trackfiles" / name)):
            if not link.exists():
                link.symlink_to(target)
    val_list = out / "recorded_trackfiles" / VAL_LIST
    if not val_list.exists():
        val_list.symlink_to(raw / "recorded_trackfiles" / VAL_LIST)
    return out


def _overall(path: Path) -> dict:
    return next(iter(json.loads(path.read_text())["results"].values()))["overall"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--raw", type=Path, default=SHARED_INTERACTION)
    ap.add_argument("--hold-out", required=True, help="the scenario left out of training")
    ap.add_argument("--budget", type=float, default=10.0, help="CPU-minutes of training")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a `starnet fit --set` lever")
    args = ap.parse_args()
    scenarios = sorted(p.name for p in (args.raw / "recorded_trackfiles").iterdir() if p.is_dir())
    if args.hold_out not in scenarios:
        sys.exit(f"{args.hold_out}: not a scenario of {args.raw} (one of {', '.join(scenarios)})")
    seen = [s for s in scenarios if s != args.hold_out]
    work = args.work
    for name, chosen in (("seen", seen), ("held_out", [args.hold_out])):
        raw = _linked_release(args.raw, work / f"raw_{name}", chosen)
        _cli("prepare", "interaction", "--raw", str(raw), "--out", str(work / name))
        _cli("sample", "--data", str(work / name))
    run = work / "-".join([f"starnet-{args.budget:g}-seed{args.seed}", *args.set])
    fit = ["fit", "--data", str(work / "seen"), "--out", str(run), "--cpu-budget", f"{args.budget:g}",
           "--seed", str(args.seed), *(arg for lever in args.set for arg in ("--set", lever))]
    if (run / "last.pt").is_file():
        fit.append("--resume")
    _cli(*fit)
    figures = {}
    for label, data, split in (("seen scenarios, val", "seen", "val"), (f"{args.hold_out}, train", "held_out", "train"),
                               (f"{args.hold_out}, val", "held_out", "val")):
        out = work / f"{run.name}.{data}-{split}.json"
        _cli("evaluate", str(run), "--data", str(work / data), "--split", split, "--json", str(out))
        figures[label] = _overall(out)
    levers = f", {' '.join(args.set)}" if args.set else ""
    print(f"StarNet{levers}, {args.budget:g} CPU-minutes, seed {args.seed}, trained on {len(seen)} scenarios")
    print("| evaluated on | samples | minADE3 | minFDE3 | MR |")
    print("|---|---|---|---|---|")
    for label, r in figures.items():
        print(f"| {label} | {r['samples']:,} | {r['minADE']:.3f} | {r['minFDE']:.3f} | {r['MR']:.3f} |")
    held = [r for label, r in figures.items() if label.startswith(args.hold_out)]
    n = sum(r["samples"] for r in held)
    mean = {k: sum(r[k] * r["samples"] for r in held) / n for k in ("minADE", "minFDE", "MR")}
    print(f"| {args.hold_out}, all | {n:,} | {mean['minADE']:.3f} | {mean['minFDE']:.3f} | {mean['MR']:.3f} |")


if __name__ == "__main__":
    main()
