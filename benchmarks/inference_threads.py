"""Inference latency per sample against batch size on 1 and 2 torch threads.

Why: torch's intra-op threads pay for large batches and cost at small ones, where each of the
model's ~1,100 small operators waits for the second thread; with the other core busy (a
training run beside it) two threads at batch 1 were 3-60x slower than one. `starnet evaluate`,
`predict` and `plot` run inference under `model.inference.cpu_kernels.inference_kernels`, which uses one
thread below `ONE_THREAD_BELOW` samples a batch; this prints the figures that choose it: ms per
sample for each batch size and thread count, batches spread over the store, in one process.

    python benchmarks/inference_threads.py --data STAGED           # the shared INTERACTION store
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.learning_curve import matmul_gflops
from model.config import RECIPES, SIZES
from model.data import StoreDataset
from model.inference.cpu_kernels import inference_kernels
from model.starnet import StarNet

CONFIGS = {"the cpu recipe (the default)": RECIPES["cpu"].model, "--recipe paper": SIZES["paper"]}


def ms_per_sample(model: StarNet, ds: StoreDataset, batch: int, threads: int, samples: int) -> float:
    """Wall ms per sample over ``samples`` samples in batches of ``batch`` spread over ``ds``, on
    ``threads`` torch threads with the kernels inference chooses but the thread count fixed."""
    reps = max(samples // batch, 2)
    starts = np.linspace(0, max(len(ds) - batch, 0), reps).astype(int)
    batches = [ds.__getitems__(list(range(s, s + batch))) for s in starts]
    with torch.inference_mode(), inference_kernels(batch), _threads(threads):
        model(batches[0])
        t0 = time.perf_counter()
        for b in batches:
            model(b)
    return (time.perf_counter() - t0) / (reps * batch) * 1000


@contextlib.contextmanager
def _threads(n: int):
    """Exactly ``n`` intra-op threads inside (after inference_kernels' own choice)."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="sampled data (STAGED/store/val is read)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32, 64, 256])
    ap.add_argument("--samples", type=int, default=256, help="samples timed per cell (at least 2 batches)")
    args = ap.parse_args()
    print(f"fp32 matmul: {matmul_gflops(1):.0f} GFLOP/s on one thread, {matmul_gflops(2):.0f} on two")
    ds = StoreDataset(args.data / "store" / "val")
    print("| config | threads | " + " | ".join(f"batch {b}" for b in args.batches) + " |")
    print("|---|---|" + "---|" * len(args.batches))
    for name, cfg in CONFIGS.items():
        torch.manual_seed(0)
        model = StarNet(cfg).eval()
        for threads in (1, 2):
            cells = [f"{ms_per_sample(model, ds, b, threads, args.samples):.2f}" for b in args.batches]
            print(f"| {name} | {threads} | " + " | ".join(cells) + " | (ms per sample)")


if __name__ == "__main__":
    main()
