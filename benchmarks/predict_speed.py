"""Benchmark: `starnet predict` against `starnet evaluate` on the same run and split.

Target: all val windows of the shared INTERACTION data predicted (cut from the staged tables,
encoded, run through the model, written as the predictions table) faster than `starnet
evaluate` scores them from the prebuilt tensor store. Both commands run here, one after the
other, as a user runs them (the import included), one torch thread each; the figures are wall
and CPU seconds of each process tree and targets per second.

    python benchmarks/predict_speed.py --run RUN --data STAGED [--split val]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import polars as pl

from benchmarks._measure import measure

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, required=True, help="a `starnet fit` run folder")
    ap.add_argument("--data", type=Path, required=True, help="staged and sampled data (the split's store built)")
    ap.add_argument("--split", default="val")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"run {args.run.name}, split {args.split}, 1 torch thread each")
    cli = [sys.executable, str(REPO / "cli.py")]
    env = os.environ | {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "predictions"
        scored = measure([*cli, "evaluate", str(args.run), "--data", str(args.data), "--split", args.split], env)
        predicted = measure([*cli, "predict", str(args.run), "--data", str(args.data), "--split", args.split,
                             "--out", str(out), "--threads", "1"], env)
        if scored.returncode or predicted.returncode:
            sys.exit(f"a command failed (evaluate {scored.returncode}, predict {predicted.returncode})")
        df = pl.scan_parquet(out / "**" / "*.parquet").select("recording", "track_id", "t0_step").unique().collect()
        shutil.rmtree(out)
    samples = pl.scan_parquet(args.data / "samples" / "**" / f"split={args.split}" / "*.parquet").select(
        pl.len()).collect().item()
    print("| command | wall s | CPU s | targets | targets / wall-s |")
    print("|---|---|---|---|---|")
    print(f"| starnet evaluate (from the store) | {scored.wall_s:.1f} | {scored.cpu_s:.1f} | {samples:,} | "
          f"{samples / scored.wall_s:.0f} |")
    print(f"| starnet predict (windows cut from the staged tables) | {predicted.wall_s:.1f} | {predicted.cpu_s:.1f} | "
          f"{len(df):,} | {len(df) / predicted.wall_s:.0f} |")


if __name__ == "__main__":
    main()
