"""Benchmark: StarNet training throughput, inference latency and peak memory on this CPU.

Targets: training samples/s of the default (cpu) recipe's model, the paper's
sizes and the fast size with the paper's encoders; inference ms per sample at batch 1 (with the
kernels of model.inference.cpu_kernels); samples/s at batch 256; peak memory of training; training
throughput of all five models side by side in the same run (joint models per scene and per
agent row). Runs on any tensor store sampled with --joint
(default: a fresh simulated one; --data for real data).

    python benchmarks/model_speed.py [--data STAGED] [--threads 2]
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from model.config import RECIPES, SIZES, ModelConfig
from model.data import JointStoreDataset, StoreDataset
from model.inference.cpu_kernels import inference_kernels
from model.registry import JOINT, MODELS, build_model
from model.starnet import StarNet
from model.training.losses import wta_loss


def _store(data: Path | None, tmp: Path) -> Path:
    if data is not None:
        return data / "store" / "train"
    from pipeline.sampling.sampler import sample
    from pipeline.simulate.simulator import simulate
    from pipeline.staging.prepare import prepare

    simulate(tmp / "raw", "intersection", minutes=4, recordings=1, seed=0)
    prepare("inD", tmp / "raw", tmp / "staged", workers=1)
    sample(tmp / "staged", joint=True, workers=1)
    return tmp / "staged" / "store" / "train"


def train_rate(ds, cfg: ModelConfig, batch: int, steps: int, name: str = "starnet",
               clock=time.perf_counter) -> tuple[float, float]:
    """(items/s, agent rows/s) of training steps on random batches (forward, backward, Adam); items are
    samples, or scenes for joint models; seconds of ``clock`` (wall; ``time.process_time``: CPU)."""
    torch.manual_seed(0)
    model = build_model(name, cfg)
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    rng = np.random.default_rng(0)
    t0, rows = 0.0, 0
    for i in range(steps + 2):
        if i == 2:
            t0, rows = clock(), 0  # after warm-up
        b = ds.__getitems__(rng.integers(0, len(ds), batch).tolist())
        pred, logits, _ = model(b)
        loss, _ = wta_loss(pred, logits, b.future)
        opt.zero_grad()
        loss.backward()
        opt.step()
        rows += len(b.future)
    dt = clock() - t0
    return steps * batch / dt, rows / dt


def inference(ds: StoreDataset, cfg: ModelConfig, batch: int, reps: int, chosen: bool = True) -> float:
    """Seconds per batch, over ``reps`` different batches spread over the store (prefetched).

    ``chosen``: the kernels `starnet evaluate` / `predict` use (model.inference.cpu_kernels); else torch's
    defaults (oneDNN, NNPACK where torch picks it).
    """
    model = StarNet(cfg).eval()
    starts = np.linspace(0, max(len(ds) - batch, 0), reps).astype(int)
    batches = [ds.__getitems__(list(range(s, min(s + batch, len(ds))))) for s in starts]
    with torch.inference_mode(), (inference_kernels(batch) if chosen else contextlib.nullcontext()):
        model(batches[0])
        t0 = time.perf_counter()
        for b in batches:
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
        store = _store(args.data, Path(tmp))
        ds = StoreDataset(store)
        configs = (("the cpu recipe (the default)", RECIPES["cpu"].model), ("--recipe paper", SIZES["paper"]),
                   ("--size fast, ActorNet encoders, all context", SIZES["fast"]))
        for name, cfg in configs:
            for batch in (32, 64):
                print(f"train {name}, batch {batch}: {train_rate(ds, cfg, batch, 20)[0]:.0f} samples/s")
            one = inference(ds, cfg, 1, 200)
            default = inference(ds, cfg, 1, 200, chosen=False)
            big = inference(ds, cfg, 256, 3)
            print(f"inference {name}: {one * 1000:.2f} ms per sample at batch 1 ({default * 1000:.2f} ms with torch's "
                  f"default kernels), {256 / big:.0f} samples/s at batch 256")
        joint = JointStoreDataset(store)
        print("all five models, paper sizes, one after another in this process (joint: 8 scenes per batch):")
        for model_name in MODELS:
            if model_name in JOINT:
                scenes, rows = train_rate(joint, SIZES["paper"], 8, 10, model_name)
                print(f"  train {model_name}: {scenes:.0f} scenes/s = {rows:.0f} agent rows/s")
            else:
                print(f"  train {model_name}, batch 32: {train_rate(ds, SIZES['paper'], 32, 10, model_name)[0]:.0f} "
                      "samples/s")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(f"peak RSS of this process (training + inference above): {peak:.2f} GiB")



if __name__ == "__main__":
    main()
