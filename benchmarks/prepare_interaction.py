"""Benchmark: `starnet prepare interaction` on all shared INTERACTION recordings.

Target: under 20 s wall on 2 cores, peak memory under 4 GB, both cores used.
Runs the real CLI from a fresh output folder, once with all cores and once with one worker,
and prints wall time, rows/s, CPU use and peak RSS of the whole process tree.

    python benchmarks/prepare_interaction.py [--raw ../shared/data/INTERACTION-Dataset-DR-v1_1]
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._measure import interaction_args, measure

REPO = Path(__file__).resolve().parents[1]
ROWS = 2_833_814


def main() -> None:
    args = interaction_args(__doc__)
    cores = os.cpu_count() or 1
    for workers in (cores, 1):
        out = Path(tempfile.mkdtemp(prefix="starnet-bench-"))
        try:
            cmd = [sys.executable, str(REPO / "cli.py"), "prepare", "interaction", "--raw", str(args.raw),
                   "--out", str(out), "--workers", str(workers)]
            m = measure(cmd)
            if m.returncode != 0:
                sys.exit(f"prepare failed with exit code {m.returncode}")
            rerun = measure(cmd)
        finally:
            shutil.rmtree(out, ignore_errors=True)
        print(f"workers={workers}: {m.wall_s:.2f} s wall, {ROWS / m.wall_s / 1e3:.0f}k rows/s, "
              f"CPU {m.cpu_s:.1f} s ({m.cpu_s / m.wall_s:.2f} cores busy), "
              f"peak RSS {m.peak_rss_bytes / 2**30:.2f} GiB; "
              f"no-op rerun {rerun.wall_s:.2f} s")


if __name__ == "__main__":
    main()
