"""Learning curves: val minFDE3 (whole val split) against CPU-minutes of training, per model.

Every (model, budget) pair is its own run of the default `starnet fit` recipe with
`--cpu-budget B --threads 1` (the cosine schedule anneals to the budget, so a 10-minute run is
not the 10-minute point of a 120-minute run), evaluated on the whole val split by
`starnet evaluate`. `--jobs N` trains N runs at a time; the figure counts each process's own
CPU seconds, so sharing the machine only stretches wall time. Interrupted curves resume:
finished runs and evaluations are kept (`fit --resume`, RUN.val.json beside RUN). Prints the machine's
fp32 matmul rate, the figure every CPU budget depends on, and writes RUNS/curve.md, curve.csv
and the picture (its title names the data from the evaluations; where RUNS also holds evaluated
RUN-seedS folders of a point, it draws their mean and range). ``--no-train`` only tabulates and
draws the runs already evaluated (a curve put together from runs made separately, linked into
one RUNS folder).

    python benchmarks/learning_curve.py --data STAGED --runs runs/curve --budgets 5 10 30 120 --jobs 2 \\
        --png docs/learning_curve.png
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.table1 import Job, run_parallel

#: Curve label -> `starnet fit` options (on top of the default recipe).
ENTRIES = {
    "starnet": ["--model", "starnet"],
    "starnet-masked": ["--model", "starnet", "--no-map", "--no-neighbours"],
    "mlp": ["--model", "mlp"],
    "mlp-xy": ["--model", "mlp-xy"],
    "vectornet": ["--model", "vectornet"],
    "ffw-asp": ["--model", "ffw-asp"],
}



def val_json(run: Path) -> Path:
    """A run's evaluation, beside its folder (which only fit writes)."""
    return run.with_name(run.name + ".val.json")

def matmul_gflops(threads: int = 1, n: int = 1024, repeats: int = 20) -> float:
    """fp32 matrix-multiply rate of this machine on ``threads`` torch threads (GFLOP/s)."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    t = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - t) / 1e9


def run_dir(runs: Path, label: str, budget: float) -> Path:
    return runs / f"{label}-{budget:g}min"


def fit_job(data: Path, runs: Path, label: str, budget: float, seed: int, extra: list[str]) -> list[str]:
    return ["fit", "--data", str(data), "--out", str(run_dir(runs, label, budget)), *ENTRIES[label], *extra,
            "--cpu-budget", str(budget), "--threads", "1", "--epochs", "1000", "--seed", str(seed), "--resume"]


def needs_eval(run: Path) -> bool:
    result, best = val_json(run), run / "best.pt"
    return not result.is_file() or result.stat().st_mtime < best.stat().st_mtime


def overall(run: Path) -> dict[str, float]:
    """The whole-val metrics and the run's own figures (epochs, CPU seconds) of one run."""
    results = json.loads(val_json(run).read_text())["results"]
    mine = next(v for k, v in results.items() if k != "cv")["overall"]
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    steps = sum(int(r["steps"]) for r in rows)
    return {"minADE3": mine["minADE"], "minFDE3": mine["minFDE"], "MR": mine["MR"], "cpu_s": float(rows[-1]["cpu_s"]),
            "epochs": steps / steps_per_epoch(run), "steps": steps}


def steps_per_epoch(run: Path) -> int:
    """Training steps in one epoch of a run: its train store's samples (or scenes) over its batch size."""
    from model.run import RunConfig

    config = RunConfig.load(run)
    meta = json.loads((Path(config.data) / "store" / "train" / "meta.json").read_text())
    count = meta["joint_count"] if config.model.startswith("joint-") else meta["count"]
    return max(int(count) // config.train_config.batch_size, 1)


def write_outputs(runs: Path, labels: list[str], budgets: list[float], gflops: float, png: Path | None,
                  rate_when: str = "") -> str:
    """RUNS/curve.md, curve.csv (and the picture) of every evaluated run; ``rate_when`` says when the
    matmul rate was measured when it was not during training (``--no-train``)."""
    table = {(lab, b): overall(run_dir(runs, lab, b)) for lab in labels for b in budgets
             if val_json(run_dir(runs, lab, b)).is_file()}
    head = "| model | " + " | ".join(f"{b:g} CPU-min" for b in budgets) + " |"
    lines = [f"val minFDE3 / minADE3 (whole val split), one thread per run; fp32 matmul {gflops:.0f} GFLOP/s "
             f"on one thread{rate_when}", "", head, "|---" * (len(budgets) + 1) + "|"]
    for lab in labels:
        cells = [f"{table[lab, b]['minFDE3']:.3f} / {table[lab, b]['minADE3']:.3f} ({table[lab, b]['epochs']:.1f} ep)"
                 if (lab, b) in table else "" for b in budgets]
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    text = "\n".join(lines)
    (runs / "curve.md").write_text(text + "\n")
    with (runs / "curve.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["model", "cpu_minutes", "minADE3", "minFDE3", "MR", "epochs", "cpu_s"])
        for (lab, b), m in table.items():
            writer.writerow([lab, b, m["minADE3"], m["minFDE3"], m["MR"], round(m["epochs"], 2), m["cpu_s"]])
    if png is not None:
        seeds = {key: [table[key]] + [overall(r) for r in seed_runs(run_dir(runs, *key))] for key in table}
        draw(seeds, labels, budgets, data_label(runs, table), png)
    return text


def seed_runs(run: Path) -> list[Path]:
    """Further seeds of one (model, budget) point, evaluated: RUN-seedS folders beside RUN (runs
    of another --seed, linked or moved in)."""
    return sorted(r for r in run.parent.glob(run.name + "-seed*") if val_json(r).is_file())


def data_label(runs: Path, table: dict) -> str:
    """What the curve was measured on, from an evaluation's per-location results: e.g.
    'INTERACTION val split (7 scenarios, 36,443 targets)'."""
    if not table:
        return "val split"
    results = json.loads(val_json(run_dir(runs, *next(iter(table)))).read_text())
    mine = next(v for k, v in results["results"].items() if k != "cv")
    places = [k for k in mine if k != "overall"]
    names = sorted({k.split("/")[0] for k in places})
    datasets = "".join(f"{'INTERACTION' if n.lower() == 'interaction' else n} " for n in names[:1]) + "".join(
        f"+ {n} " for n in names[1:])
    parts = [f"{len(places)} scenarios"] if places else []
    if mine["overall"].get("samples"):
        parts.append(f"{mine['overall']['samples']:,} targets")
    return f"{datasets}{results.get('split', 'val')} split" + (f" ({', '.join(parts)})" if parts else "")


def draw(table: dict, labels: list[str], budgets: list[float], data: str, png: Path) -> None:
    """Write the picture of :func:`draw_axes` to ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=150)
    draw_axes(ax, table, labels, budgets, data)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)


def draw_axes(ax, table: dict, labels: list[str], budgets: list[float], data: str) -> None:
    """val minFDE3 against budget per model; ``table``: (model, budget) -> the point's results,
    one per seed (a list) or one (a dict); ``data``: what it was measured on (the title names
    it). Several seeds: their mean, and their range as error bars."""
    import matplotlib.ticker
    import numpy as np

    most = 1
    for i, lab in enumerate(labels):
        keys = [b for b in budgets if (lab, b) in table]
        if not keys:
            continue
        runs = [table[lab, b] if isinstance(table[lab, b], list) else [table[lab, b]] for b in keys]
        fde = [np.array([r["minFDE3"] for r in point]) for point in runs]
        most = max(most, *(len(f) for f in fde))
        mean = np.array([f.mean() for f in fde])
        spread = np.array([[f.mean() - f.min() for f in fde], [f.max() - f.mean() for f in fde]])
        ax.errorbar(keys, mean, yerr=spread if spread.any() else None, marker=MARKERS[i % len(MARKERS)],
                    ms=5, capsize=3, lw=1.6, color=CURVE_COLOURS[i % len(CURVE_COLOURS)], label=lab)
    ax.set_xscale("log")
    ax.set_xticks(budgets, [f"{b:g}" for b in budgets])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("training budget, CPU-minutes (one thread)")
    ax.set_ylabel("val minFDE3 (m)")
    seeds = f"mean of {most} seeds, bars: their range" if most > 1 else "one seed per point"
    ax.set_title(f"Learning per CPU-minute: {data}\n{seeds}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9, frameon=False)


#: Okabe-Ito colours and a marker per model (told apart without colour too).
CURVE_COLOURS = ["#0072B2", "#56B4E9", "#E69F00", "#000000", "#009E73", "#D55E00", "#CC79A7", "#F0E442"]
MARKERS = ["o", "s", "^", "v", "D", "P", "X", "*"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="staged data with tensor stores (train, val)")
    ap.add_argument("--runs", type=Path, required=True, help="folder of the runs, one per (model, budget)")
    ap.add_argument("--budgets", type=float, nargs="+", default=[5.0, 10.0, 30.0, 120.0], help="CPU-minutes")
    ap.add_argument("--models", nargs="+", default=[e for e in ENTRIES if e != "mlp-xy"], choices=list(ENTRIES))
    ap.add_argument("--jobs", type=int, default=2, help="runs trained (and evaluated) at the same time")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", type=Path, default=None, help="also draw the curves here")
    ap.add_argument("--no-train", action="store_true",
                    help="train and evaluate nothing: tabulate (and draw) the runs already evaluated")
    ap.add_argument("--fit-args", nargs=argparse.REMAINDER, default=[],
                    help="further `starnet fit` options for every run (last on the line)")
    args = ap.parse_args()
    gflops = matmul_gflops()
    print(f"fp32 matmul, one thread: {gflops:.0f} GFLOP/s", flush=True)
    args.runs.mkdir(parents=True, exist_ok=True)
    os.environ["OMP_NUM_THREADS"] = "1"  # evaluations too: one thread per job
    pairs = [(lab, b) for b in args.budgets for lab in args.models]
    if args.no_train:
        print(write_outputs(args.runs, args.models, args.budgets, gflops, args.png,
                            " now (the runs may have trained at other rates)"))
        return
    run_parallel([Job(run_dir(args.runs, lab, b).name, fit_job(args.data, args.runs, lab, b, args.seed,
                                                                args.fit_args)) for lab, b in pairs], args.jobs)
    evals = [Job(run_dir(args.runs, lab, b).name, ["evaluate", str(run_dir(args.runs, lab, b)), "--data",
                                                    str(args.data), "--split", "val", "--json",
                                                    str(val_json(run_dir(args.runs, lab, b)))])
             for lab, b in pairs if needs_eval(run_dir(args.runs, lab, b))]
    run_parallel(evals, args.jobs)
    print(write_outputs(args.runs, args.models, args.budgets, gflops, args.png))


if __name__ == "__main__":
    main()
