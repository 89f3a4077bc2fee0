"""CPU cost of one StarNet training step per variant: where the CPU goes, what each lever buys.

Forward, backward and Adam on shuffled batches of a real tensor store, one torch thread, process
CPU time per step. Variants: the track encoder (the paper's ActorNet CNN or the flat MLP), how
many of the stored map chunks and neighbours are read, the map and neighbours masked, the
context warm-up's cut batch, the map-less `mlp` baseline, and the decoder's share of a step.

    python benchmarks/step_cost.py --data STAGED                 # the shared INTERACTION store
    python benchmarks/step_cost.py --data STAGED --only decoder  # the decoder variants alone
    python benchmarks/step_cost.py --data STAGED --epoch-end     # a warm-up epoch's end, both ways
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

from model.batch import Batch
from model.config import RECIPES, SIZES
from model.data import StoreDataset, TargetOnlyDataset
from model.inference.predict import validate
from model.registry import build_model
from model.training.loop import refresh_batchnorm, val_indices
from model.training.losses import wta_loss
from model.training.schedule import make_optimizer

BASE = replace(SIZES["fast"], decoder_state=True)
#: label -> (model name, config, batch transform)
VARIANTS = {
    "ActorNet, all context": ("starnet", BASE, None),
    "ActorNet, nearest 32 chunks / 8 neighbours": ("starnet", replace(BASE, map_chunks=32, neighbours=8), None),
    "ActorNet, nearest 16 chunks / 8 neighbours": ("starnet", replace(BASE, map_chunks=16, neighbours=8), None),
    "ActorNet, nearest 8 chunks / 8 neighbours": ("starnet", replace(BASE, map_chunks=8, neighbours=8), None),
    "ActorNet, no map": ("starnet", replace(BASE, use_map=False), None),
    "ActorNet, no neighbours": ("starnet", replace(BASE, use_neighbours=False), None),
    "ActorNet, map and neighbours masked": ("starnet", replace(BASE, use_map=False, use_neighbours=False), None),
    "MLP track encoders, all context": ("starnet", replace(BASE, track_encoder="mlp"), None),
    "MLP track encoders, nearest 32 chunks": ("starnet", replace(BASE, track_encoder="mlp", map_chunks=32), None),
    "MLP track encoders, nearest 16 chunks / 8 neighbours": (
        "starnet", replace(BASE, track_encoder="mlp", map_chunks=16, neighbours=8), None),
    "the same, warm-up step (batch cut to the target)": (
        "starnet", replace(BASE, track_encoder="mlp", map_chunks=16, neighbours=8), Batch.target_only),
    "MLP track encoders, map and neighbours masked": (
        "starnet", replace(BASE, track_encoder="mlp", use_map=False, use_neighbours=False), None),
    "mlp (the map-less baseline)": ("mlp", BASE, None),
    # The decoder's share: the cpu recipe's model on target-only batches, the GRU halved,
    # and the baseline with a direct position head instead of the decoder and kinematic layer.
    "cpu recipe, warm-up step (target only)": ("starnet", RECIPES["cpu"].model, Batch.target_only),
    "cpu recipe, warm-up step, decoder GRU 128": ("starnet", replace(RECIPES["cpu"].model, gru_hidden=128),
                                                  Batch.target_only),
    "mlp, decoder GRU 128": ("mlp", replace(BASE, gru_hidden=128), None),
    "mlp, decoder 128/64, GRU 128": ("mlp", replace(BASE, decoder_widths=(128, 64), gru_hidden=128), None),
    "mlp-xy (direct position head)": ("mlp-xy", BASE, None),
    "cpu recipe": ("starnet", RECIPES["cpu"].model, None),
}


def step_ms(name: str, cfg, cut, batches: list[dict]) -> float:
    torch.manual_seed(0)
    model = build_model(name, cfg)
    opt = make_optimizer(list(model.parameters()), 7e-4)
    model.train()

    def step(batch: dict) -> None:
        batch = cut(batch) if cut else batch
        pred, logits, _ = model(batch)
        loss, _ = wta_loss(pred, logits, batch.future)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step(batches[0])
    t = time.process_time()
    for b in batches[1:]:
        step(b)
    return 1000 * (time.process_time() - t) / (len(batches) - 1)


def epoch_end_s(data: Path, repeats: int) -> None:
    """CPU seconds of what ends a warm-up epoch of the cpu recipe (the BatchNorm refresh over 100
    batches of 64 and validation on the 3,000-sample subset) on whole and on target-only batches,
    interleaved; the residual StarNet's context adds 0 until its first step with context, so the
    two give the same answers."""
    recipe = RECIPES["cpu"]
    train_ds, val_ds = StoreDataset(data / "store" / "train"), StoreDataset(data / "store" / "val")
    idx = val_indices(len(val_ds), recipe.train.max_val_samples, 0)
    torch.manual_seed(0)
    model = build_model("starnet", recipe.model)
    print("| end of a warm-up epoch | BatchNorm refresh (CPU s) | validation (CPU s) | minFDE3 |")
    print("|---|---|---|---|")
    for r in range(repeats):
        for label, wrap in (("whole batches (before)", lambda ds: ds), ("target-only batches", TargetOnlyDataset)):
            t = time.process_time()
            refresh_batchnorm(model, wrap(train_ds), recipe.train.batch_size, seed=r)
            t_bn = time.process_time() - t
            t = time.process_time()
            val = validate(model, wrap(val_ds), idx, "cpu")
            print(f"| {label} | {t_bn:.2f} | {time.process_time() - t:.2f} | {val['minFDE']:.4f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="staged data with a train tensor store")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=6, help="timed steps per variant (after one warm-up step)")
    ap.add_argument("--only", default="", help="run the variants whose label contains this text (default: all)")
    ap.add_argument("--epoch-end", action="store_true",
                    help="time a warm-up epoch's BatchNorm refresh and validation instead of the steps")
    ap.add_argument("--repeats", type=int, default=2, help="with --epoch-end: rounds of both forms")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.epoch_end:
        epoch_end_s(args.data, args.repeats)
        return
    ds = StoreDataset(args.data / "store" / "train")
    rng = np.random.default_rng(0)
    batches = [ds.__getitems__(sorted(rng.integers(0, len(ds), args.batch_size).tolist()))
               for _ in range(args.steps + 1)]
    b = batches[0]
    print(f"per sample: {float(b['agent_mask'].sum(1).float().mean()):.1f} agents, "
          f"{float(b['map_mask'].any(-1).sum(1).float().mean()):.1f} chunks, "
          f"{float(b['map_mask'].sum((1, 2)).float().mean()):.0f} vectors; batch {args.batch_size}, one thread")
    print("| variant | CPU ms / step | samples / CPU-s |")
    print("|---|---|---|")
    for label, (name, cfg, cut) in VARIANTS.items():
        if args.only not in label:
            continue
        ms = step_ms(name, cfg, cut, batches)
        print(f"| {label} | {ms:.0f} | {args.batch_size / ms * 1000:.0f} |", flush=True)


if __name__ == "__main__":
    main()
