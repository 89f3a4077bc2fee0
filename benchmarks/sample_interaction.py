"""Benchmark: `starnet sample --joint` on all shared INTERACTION recordings, and the tensor store.

Targets: all single-agent and joint samples (133,339 targets) in under 60 s on this
2-core machine, peak memory under 4 GB; the tensor store serves shuffled batches of 64 at
>= 20,000 samples/s from a fresh process, at least 10x faster than the same samples read from
the Parquet shards (both measured here, in one run).

    python benchmarks/sample_interaction.py [--raw ../shared/data/INTERACTION-Dataset-DR-v1_1]
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._measure import interaction_args, measure

REPO = Path(__file__).resolve().parents[1]

READER = r"""
import json, sys, time
import numpy as np
import pyarrow.parquet as pq
from pipeline.sampling.layout import TENSOR_COLUMNS
from pathlib import Path
data, mode, batches = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
rng = np.random.default_rng(0)
t0 = time.perf_counter()
if mode == "store":
    from model.data import StoreDataset
    ds = StoreDataset(data / "store" / "train")
    n = len(ds)
    t0 = time.perf_counter()
    for _ in range(batches):
        ds.__getitems__(rng.integers(0, n, 64).tolist())
else:  # the same random batches straight from the Parquet shards (row-group reads)
    files = sorted((data / "samples").glob("dataset=*/location=*/split=train/*.parquet"))
    metas = [pq.ParquetFile(f) for f in files]
    sizes = np.array([m.metadata.num_rows for m in metas])
    starts = np.concatenate([[0], np.cumsum(sizes)])
    n = int(starts[-1])
    t0 = time.perf_counter()
    for _ in range(batches):
        for i in rng.integers(0, n, 64):
            f = int(np.searchsorted(starts, i, side="right") - 1)
            row, m = int(i - starts[f]), metas[f]
            g = 0
            while row >= m.metadata.row_group(g).num_rows:
                row -= m.metadata.row_group(g).num_rows
                g += 1
            m.read_row_group(g, columns=list(TENSOR_COLUMNS)).slice(row, 1)
print(json.dumps({"samples_per_s": batches * 64 / (time.perf_counter() - t0)}))
"""


def _reader(data: Path, mode: str, batches: int) -> float:
    out = subprocess.run([sys.executable, "-c", READER, str(data), mode, str(batches)], capture_output=True,
                         text=True, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["samples_per_s"]


def main() -> None:
    args = interaction_args(__doc__)
    data = Path(tempfile.mkdtemp(prefix="starnet-bench-"))
    try:
        cli = [sys.executable, str(REPO / "cli.py")]
        subprocess.run([*cli, "prepare", "interaction", "--raw", str(args.raw), "--out", str(data)], check=True,
                       capture_output=True)
        m = measure([*cli, "sample", "--data", str(data), "--joint"])
        if m.returncode != 0:
            sys.exit(f"sample failed with exit code {m.returncode}")
        manifest = json.loads((data / "_samples_manifest.json").read_text())["entries"]
        singles = sum(e["meta"]["rows"] for k, e in manifest.items() if k.startswith("samples/"))
        joints = sum(e["meta"]["rows"] for k, e in manifest.items() if k.startswith("joint_samples/"))
        store = sum(p.stat().st_size for p in (data / "store").rglob("*.npy"))
        shards = sum(p.stat().st_size for p in (data / "samples").rglob("*.parquet"))
        print(f"sample --joint: {singles:,} single-agent + {joints:,} joint samples in {m.wall_s:.1f} s wall "
              f"({singles / m.wall_s:,.0f} targets/s, CPU {m.cpu_s:.0f} s = {m.cpu_s / m.wall_s:.2f} cores), "
              f"peak RSS {m.peak_rss_bytes / 2**30:.2f} GiB (whole process tree)")
        print(f"sample shards {shards / 2**20:,.0f} MiB ({shards / singles / 1024:.1f} KiB/sample), tensor store "
              f"{store / 2**20:,.0f} MiB ({store / singles / 1024:.1f} KiB/sample)")
        rerun = measure([*cli, "sample", "--data", str(data), "--joint"])
        print(f"no-op rerun: {rerun.wall_s:.2f} s")
        fast = _reader(data, "store", 400)
        slow = _reader(data, "parquet", 3)
        print(f"shuffled batches of 64, fresh process: tensor store {fast:,.0f} samples/s, Parquet shards "
              f"{slow:,.0f} samples/s ({fast / slow:,.0f}x)")
    finally:
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
