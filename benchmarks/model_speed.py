"""Benchmark: StarNet training throughput, inference latency and peak memory on this CPU.

Targets (issue 5): training >= 150 samples/s with the default config (else a documented
faster CPU config); inference < 5 ms per sample at batch 1; samples/s at batch 256; peak memory
of training. Runs on any tensor store (default: a fresh simulated one; --data for real data).

    python benchmarks/model_speed.py [--data STAGED] [--threads 2]
"""

from __future__ import annotations

import argparse
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from model.config import SIZES, ModelConfig
from model.data import StoreDataset
from model.losses import wta_loss
from model.starnet import StarNet


def _store(data: Path | None, tmp: Path) -> Path:
    if data is not None:
        return data / "store" / "train"
    from pipeline.prepare import prepare
    from pipeline.sampler import sample
    from pipeline.simulate.run import simulate

    simulate(tmp / "raw", "intersection", minutes=4, recordings=1, seed=0)
    prepare("inD", tmp / "raw", tmp / "staged", workers=1)
    sample(tmp / "staged", workers=1)
    return tmp / "staged" / "store" / "train"


def train_rate(ds: StoreDataset, cfg: ModelConfig, batch: int, steps: int) -> float:
    torch.manual_seed(0)
    model = StarNet(cfg)
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    rng = np.random.default_rng(0)
    t0 = 0.0
    for i in range(steps + 2):
        if i == 2:
            t0 = time.perf_counter()  # after warm-up
        b = ds.__getitems__(rng.integers(0, len(ds), batch).tolist())
        pred, logits, _ = model(b)
        loss, _ = wta_loss(pred, logits, b["future"])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


def inference(ds: StoreDataset, cfg: ModelConfig, batch: int, reps: int) -> float:
    """Seconds per batch."""
    model = StarNet(cfg).eval()
    b = ds.__getitems__(list(range(min(batch, len(ds)))))
    with torch.no_grad():
        model(b)
        t0 = time.perf_counter()
        for _ in range(reps):
            model(b)
    return (time.perf_counter() - t0) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, torch {torch.__version__}, {args.threads} threads")
    with tempfile.TemporaryDirectory() as tmp:
        ds = StoreDataset(_store(args.data, Path(tmp)))
        for name, cfg in (("default (paper sizes)", SIZES["paper"]), ("fast CPU config (--size fast)", SIZES["fast"])):
            for batch in (32, 64):
                print(f"train {name}, batch {batch}: {train_rate(ds, cfg, batch, 20):.0f} samples/s")
            one = inference(ds, cfg, 1, 50)
            big = inference(ds, cfg, 256, 3)
            print(f"inference {name}: {one * 1000:.1f} ms per sample at batch 1, {256 / big:.0f} samples/s at "
                  f"batch 256")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(f"peak RSS of this process (training + inference above): {peak:.2f} GiB")



if __name__ == "__main__":
    main()
