"""Benchmark: CPU latency of an exported run (`starnet export`, torch.export .pt2) next to eager
PyTorch, at batch 1 and 64, on real batches of a store, in the same process.

Eager runs as `starnet evaluate` / `predict` run it (model.inference.cpu_kernels' kernels for the batch
size); the exported module as a user runs the file (`torch.export.load(FILE).module()`).

    python benchmarks/export_speed.py --run RUN --data STAGED [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from model.data import StoreDataset
from model.inference.cpu_kernels import inference_kernels
from model.inference.export import INPUTS, export_run, load_exported
from model.run import load_run


def per_batch(fn, batches: list[dict], kernels: bool) -> float:
    """Mean seconds per call of ``fn`` over ``batches`` (after one warm-up call)."""
    with torch.inference_mode():
        fn(batches[0])
        t0 = time.perf_counter()
        for b in batches:
            if kernels:
                with inference_kernels(len(b.future)):
                    fn(b)
            else:
                fn(b)
    return (time.perf_counter() - t0) / len(batches)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=100, help="batches of 1 timed (a tenth as many of 64)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, torch {torch.__version__}, {args.threads} threads; run {args.run.name}")
    model, _ = load_run(args.run)
    ds = StoreDataset(args.data / "store" / "val")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        exported = load_exported(export_run(args.run, Path(tmp) / "run.pt2", args.data))
        print(f"export: {time.perf_counter() - t0:.1f} s")
    print("| batch | eager ms per batch | exported ms per batch |")
    print("|---|---|---|")
    for size, reps in ((1, args.reps), (64, max(args.reps // 10, 3))):
        starts = np.linspace(0, len(ds) - size, reps).astype(int)
        batches = [ds.__getitems__(list(range(s, s + size))) for s in starts]
        eager = per_batch(model, batches, kernels=True)
        graph = per_batch(lambda b: exported(*(getattr(b, k) for k in INPUTS)), batches, kernels=False)
        print(f"| {size} | {eager * 1e3:.2f} | {graph * 1e3:.2f} |")


if __name__ == "__main__":
    main()
