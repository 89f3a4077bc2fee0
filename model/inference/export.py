"""``starnet export``: a trained single-agent run as one self-contained file (``torch.export``).

The file holds the graph and the weights; it loads with ``torch.export.load(FILE).module()``,
no StarNet code needed, and takes the tensor store's batch as six positional tensors, batch size
free (1 to 4,096): tracks (B, N, 3, H), actions (B, H-1, 2), map (B, Q, L, 4 + kinds), map_mask
(B, Q, L), agent_mask (B, N), scalars (B, 9), as ``model.data.StoreDataset`` gives them. It
returns positions (B, m, F, 2) in each target's local frame and mode probabilities (B, m).

Why torch.export: it needs nothing beyond torch, and its graph runs in Python and in C++
(AOTInductor). TorchScript's tracer fails on this model under torch 2.13 (``tensor & bool``
has no TorchScript op), and ONNX would add three packages to the install (onnx, onnxscript and
onnxruntime: 37 MB of wheels, which PyPI has for this machine).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from model.batch import Batch
from model.inference.predict import open_run_split
from model.registry import JOINT
from model.run import load_run
from model.starnet import StarNet
from pipeline.errors import InputError
from pipeline.infra.store import atomic_path, sweep_dead_temporaries

#: The batch tensors an exported model takes, in this order.
INPUTS = ("tracks", "actions", "map", "map_mask", "agent_mask", "scalars")
MAX_BATCH = 4096


class Exportable(nn.Module):
    """A single-agent model as a function of the batch tensors: (positions, probabilities)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, tracks: torch.Tensor, actions: torch.Tensor, map: torch.Tensor, map_mask: torch.Tensor,
                agent_mask: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch = Batch(tracks, actions, map, map_mask, agent_mask, scalars)
        pos, logits, _ = self.model(batch)
        return pos, torch.softmax(logits, dim=-1)


def exportable(model: nn.Module) -> Exportable:
    """The model (eval mode) wrapped for export, its StarNet parts in their shape-static form."""
    for module in model.modules():
        if isinstance(module, StarNet):
            module.dense = True
    return Exportable(model.eval())


def export_run(run: Path, out: Path, data: Path | None = None) -> Path:
    """Export ``run``'s best weights to ``out`` (.pt2), atomically; the example batch that fixes the
    other dims comes from the run's own val store (or ``data``'s)."""
    out = Path(out)
    if out.suffix != ".pt2":
        raise InputError(out, "an exported model is a .pt2 file (torch.export); name it FILE.pt2")
    model, config = load_run(run)
    if config.model in JOINT:
        raise InputError(run, f"{config.model} reads joint scenes (variable candidate sets): export supports "
                              "single-agent models")
    source = Path(data or config.data)
    store = source / "store" / "val"
    if not (store / "meta.json").is_file():
        store = source / "store" / "train"
    examples = open_run_split(config.model, config.model_config, store, Path(run))
    batch = examples.__getitems__(list(range(min(8, len(examples)))))
    batch_dim = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    with torch.no_grad():
        program = torch.export.export(exportable(model), tuple(getattr(batch, k) for k in INPUTS),
                                      dynamic_shapes=tuple({0: batch_dim} for _ in INPUTS))
    out.parent.mkdir(parents=True, exist_ok=True)
    sweep_dead_temporaries(out)
    tmp = atomic_path(out).with_suffix(".pt2")  # torch.export.save wants the suffix
    try:
        torch.export.save(program, tmp)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def load_exported(path: Path) -> nn.Module:
    """An exported file's module: ``module(*(getattr(batch, k) for k in INPUTS)) -> (positions, probabilities)``."""
    try:
        return torch.export.load(Path(path)).module()
    except Exception as err:  # not a torch.export archive, truncated, or of another torch
        raise InputError(path, f"not a readable exported model ({type(err).__name__})") from None
