"""Benchmark: a StarNet training step (the cpu recipe, batch 64, one thread) eager against
``torch.compile`` of the shape-static form ``export`` uses (``StarNet.dense``), on whole batches
and on the warm-up's target-only ones; the compile time is printed beside.

    python benchmarks/compile_step.py --data STAGED [--steps 40]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from model.config import RECIPES
from model.data import StoreDataset
from model.registry import build_model
from model.training.losses import wta_loss
from model.training.schedule import make_optimizer


def _step_ms(model: torch.nn.Module, step_model, batches: list, steps: int) -> tuple[float, float]:
    """(first step's seconds, median ms of the next ``steps``) of forward, backward and Adam."""
    opt = make_optimizer(list(model.parameters()), 7e-4)
    times = []
    for i in range(steps + 1):
        batch = batches[i % len(batches)]
        t = time.perf_counter()
        pred, logits, _ = step_model(batch)
        loss, _ = wta_loss(pred, logits, batch.future)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    return times[0], float(np.median(times[1:])) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = StoreDataset(args.data / "store" / "train")
    rng = np.random.default_rng(0)
    whole = [ds.__getitems__(rng.integers(0, len(ds), 64).tolist()) for _ in range(8)]
    cfg = replace(RECIPES["cpu"].model, history=int(ds.meta["config"]["history"]))
    print(f"torch {torch.__version__}, one thread")
    print("| batches | form | first step s | ms per step |")
    print("|---|---|---|---|")
    for label, batches in (("whole", whole), ("target-only", [b.target_only() for b in whole])):
        for form in ("eager", "eager dense", "compiled dense"):
            torch.manual_seed(0)
            model = build_model("starnet", cfg).train()
            model.dense = form != "eager"
            step_model = torch.compile(model) if form.startswith("compiled") else model
            first, ms = _step_ms(model, step_model, batches, args.steps)
            print(f"| {label} | {form} | {first:.1f} | {ms:.1f} |", flush=True)


if __name__ == "__main__":
    main()
