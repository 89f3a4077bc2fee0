"""Benchmark: cost of joint-StarNet per scene as K grows from 1 to 8.

For one real scene of each K: inference time of the whole model at batch 1 (target: under
20 ms at K = 8), split into the single-agent part (track encoders, star graphs and MHA of the
K frames, linear in K) and the Joint MHA over K^2 tokens (quadratic), and the activation memory a
training step keeps for backward (bytes of the tensors autograd saves), split the same way. Then
training throughput per CPU-second of this process: joint-StarNet's agent rows against StarNet's
samples, same recipe and threads, interleaved (target: joint at least StarNet's); and the same
joint training with the paper's full K^2 x K^2 Joint MHA (``model.joint.full_mix``) against the
decoded rows z^k_k only (``JointStarNet.mix``), interleaved in one process.

    python benchmarks/joint_cost.py --data STAGED [--threads 1] [--recipe cpu|paper]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from model.config import RECIPES
from model.data import JointStoreDataset, StoreDataset
from model.inference.cpu_kernels import inference_kernels
from model.joint import JointStarNet, full_mix
from model.registry import build_model, recipe_for
from model.training.losses import wta_loss


@contextmanager
def saved_bytes(counter: list[int]):
    """Adds up the bytes of every tensor autograd saves for backward inside the block."""
    def pack(t: torch.Tensor) -> torch.Tensor:
        counter[0] += t.numel() * t.element_size()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        yield


def timed(fn, reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="staged folder sampled with --joint")
    ap.add_argument("--split", default="val")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--recipe", choices=sorted(RECIPES), default="cpu", help="model sizes and switches")
    ap.add_argument("--train-steps", type=int, default=30, help="training steps timed per model (0: skip)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, torch {torch.__version__}, {args.threads} threads, "
          f"recipe {args.recipe}")
    ds = JointStoreDataset(args.data / "store" / args.split)
    recipe = recipe_for(RECIPES[args.recipe], "joint-starnet")
    torch.manual_seed(0)
    model = JointStarNet(recipe.model).eval()
    print("K | inference ms, whole model | single-agent part (K frames) ms | Joint MHA ms | decoder ms | "
          "saved for backward: single-agent part KiB | Joint MHA KiB")
    for k in range(1, 9):
        scenes = np.flatnonzero(ds.k == k)
        if not len(scenes):
            print(f"{k} | no scene with K = {k} in this split")
            continue
        total, local, mix, dec, local_mem, mix_mem = measure(model, ds.__getitems__([int(scenes[0])]), args.reps)
        print(f"{k} | {total * 1e3:.1f} | {local * 1e3:.1f} | {mix * 1e3:.2f} | {dec * 1e3:.1f} | "
              f"{local_mem / 1024:.0f} | {mix_mem / 1024:.1f}")
    if args.train_steps:
        single = StoreDataset(args.data / "store" / args.split)
        batch = RECIPES[args.recipe].train.batch_size  # as `starnet fit` trains both: samples or scenes
        rates = starnet_against_joint(single, ds, args.recipe, batch, args.train_steps)
        for name, (items, rows) in rates.items():
            print(f"train {name}, {batch} per batch (interleaved): {items:.0f} "
                  f"{'scenes' if name != 'starnet' else 'samples'} = {rows:.0f} agent rows per CPU-second")
        full, fast = joint_mha_forms(ds, recipe_for(RECIPES[args.recipe], "joint-starnet").model, batch,
                                     args.train_steps)
        print(f"train joint-starnet, the paper's full K^2 x K^2 Joint MHA against the decoded rows z^k_k only "
              f"(interleaved): {full:.0f} against {fast:.0f} agent rows per CPU-second")


@dataclass
class _Timed:
    """One model trained for ``starnet_against_joint``, and the CPU it has spent on its rows."""

    model: torch.nn.Module
    data: StoreDataset
    opt: torch.optim.Optimizer
    spent: float = 0.0
    items: int = 0
    rows: int = 0


def starnet_against_joint(single: StoreDataset, joint: JointStoreDataset, recipe: str, batch: int,
                          steps: int) -> dict[str, tuple[float, float]]:
    """(items, agent rows) per CPU-second of StarNet's training steps (``batch`` samples) and
    joint-StarNet's (``batch`` scenes), each with its recipe's model, alternating round by round
    (two steps of each) so that the machine's drift hits both alike (round 0: warm-up)."""
    timed = {}
    for name, data in (("starnet", single), ("joint-starnet", joint)):
        torch.manual_seed(0)
        model = build_model(name, recipe_for(RECIPES[recipe], name).model).train()
        timed[name] = _Timed(model, data, torch.optim.Adam(model.parameters(), 1e-4))
    rng = np.random.default_rng(0)
    for round_ in range(max(steps // 2, 1) + 1):
        for t in timed.values():
            t0 = time.process_time()  # reading the batches counts: `starnet fit` pays it too
            batches = [t.data.__getitems__(rng.integers(0, len(t.data), batch).tolist()) for _ in range(2)]
            for b in batches:
                pred, logits, _ = t.model(b)
                loss, _ = wta_loss(pred, logits, b.future)
                t.opt.zero_grad()
                loss.backward()
                t.opt.step()
            if round_:
                t.spent += time.process_time() - t0
                t.items += batch * len(batches)
                t.rows += sum(len(b.future) for b in batches)
    return {name: (t.items / t.spent, t.rows / t.spent) for name, t in timed.items()}


def joint_mha_forms(ds: JointStoreDataset, cfg, batch: int, steps: int) -> tuple[float, float]:
    """Agent rows per CPU-second of joint-StarNet training steps with ``model.joint.full_mix`` (the
    paper's K^2 queries) and with ``JointStarNet.mix`` (z^k_k only), alternating round by round on
    the same batches and model, so that the machine's drift hits both alike (round 0: warm-up)."""
    torch.manual_seed(0)
    model = JointStarNet(cfg).train()
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    rng = np.random.default_rng(0)
    batches = [ds.__getitems__(rng.integers(0, len(ds), batch).tolist()) for _ in range(2)]
    spent, rows = {True: 0.0, False: 0.0}, {True: 0, False: 0}
    for round_ in range(max(steps // 4, 1) + 1):
        for full in (True, False):
            mix = (lambda z, b: full_mix(model, z, b)) if full else model.mix
            t0 = time.process_time()
            for b in batches:
                z, w = model.encode(b, b.context.clamp(min=0))
                pred, logits, _ = model.decode(mix(z, b), w, b)
                loss, _ = wta_loss(pred, logits, b.future)
                opt.zero_grad()
                loss.backward()
                opt.step()
            if round_:
                spent[full] += time.process_time() - t0
                rows[full] += sum(len(b.future) for b in batches)
    return rows[True] / spent[True], rows[False] / spent[False]


def measure(model: JointStarNet, b: dict[str, torch.Tensor], reps: int) -> tuple[float, ...]:
    """Seconds: whole model, single-agent part, Joint MHA, decoder; bytes saved for backward: single-agent
    part, Joint MHA."""
    queries = b.context.clamp(min=0)
    with torch.inference_mode(), inference_kernels(1):
        z, w = model.encode(b, queries)
        own = model.mix(z, b)
        times = (timed(lambda: model(b), reps), timed(lambda: model.encode(b, queries), reps),
                 timed(lambda: model.mix(z, b), reps), timed(lambda: model.decode(own, w, b), reps))
    model.train()
    local_mem, mix_mem = [0], [0]
    with saved_bytes(local_mem):
        z_train, _ = model.encode(b, queries)
    with saved_bytes(mix_mem):
        model.mix(z_train, b)
    model.eval()
    return (*times, local_mem[0], mix_mem[0])

if __name__ == "__main__":
    main()
