"""Prediction with a trained model: batches of a split's store in eval mode, single samples or
whole joint scenes, and the validation figures of some of them. Used by ``fit`` (validation),
``evaluate`` and ``plot``; training lives in model/training/loop.py."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from model.batch import Batch
from model.config import ModelConfig
from model.data import JointStoreDataset, StoreDataset
from model.finite import check_outputs
from model.inference.cpu_kernels import inference_kernels
from model.inference.metrics import summarize
from model.registry import JOINT
from pipeline.errors import InputError
from pipeline.infra.progress import human_rate, progress_bar
from pipeline.sampling.layout import decoded, scalar


@dataclass
class ScenePrediction:
    """Every candidate row of some joint scenes: positions (R, m, F, 2), mode probabilities
    (R, m), actions (R, m, F, 2; F = 0 for a model without the kinematic layer), store row, scene
    (position in the scenes asked for) and candidate slot (0: the ego)."""

    pos: np.ndarray
    probs: np.ndarray
    actions: np.ndarray
    row: np.ndarray
    scene: np.ndarray
    cand: np.ndarray


@dataclass
class BatchOutput:
    """One batch's answer: its offset in the indices asked for, the batch, positions (B, m, F, 2),
    mode probabilities (B, m) and actions (B, m, F, 2; F = 0 without the kinematic layer)."""

    start: int
    batch: Batch
    pos: torch.Tensor
    probs: torch.Tensor
    actions: torch.Tensor


def forward_batches(model: torch.nn.Module, ds: Dataset, indices: np.ndarray, size: int, device: str,
                    label: str | None, unit: str) -> Iterator[BatchOutput]:
    """The model's answers for ``size``-item batches of ``indices`` in eval mode, under a progress
    bar when ``label`` is given (a whole split takes minutes on a CPU); refused in one line at the
    first batch whose answer is not finite."""
    model.eval()
    with torch.inference_mode(), progress_bar(transient=True, disable=label is None) as bar:
        task = bar.add_task(label or "", total=len(indices), rate="")
        t0 = time.perf_counter()
        for start in range(0, len(indices), size):
            batch = ds.__getitems__(indices[start:start + size].tolist()).to(device)
            with inference_kernels(len(batch), device):
                pos, logits, actions = model(batch)
            check_outputs(label or "the model", pos, logits)
            yield BatchOutput(start, batch, pos, torch.softmax(logits, dim=-1), actions)
            done = min(start + size, len(indices))
            bar.update(task, completed=done, rate=human_rate(done, time.perf_counter() - t0, unit))


def predict_scenes(model: torch.nn.Module, ds: JointStoreDataset, scenes: np.ndarray, batch_scenes: int = 64,
                   device: str = "cpu", label: str | None = None) -> ScenePrediction:
    """All agents of the given joint scenes in one pass: the ego rows answer the per-agent
    metrics and the whole scenes the joint ones, so an evaluation predicts each scene once
    (``label``: show a progress bar). With a single-agent model, each candidate alone.

    >>> model, config = starnet.load_run(run)
    >>> scenes = starnet.JointStoreDataset(data / "store" / "val")
    >>> out = starnet.predict_scenes(model, scenes, np.arange(4))
    >>> out.pos.shape[1:], sorted(set(out.scene.tolist()))
    ((3, 30, 2), [0, 1, 2, 3])
    """
    parts = [(out.pos.cpu().numpy(), out.probs.cpu().numpy(), out.actions.cpu().numpy(),
              out.batch.row.cpu().numpy(), out.batch.scene.cpu().numpy() + out.start,
              out.batch.cand.cpu().numpy())
             for out in forward_batches(model, ds, scenes, batch_scenes, device, label, "scenes")]
    return ScenePrediction(*(np.concatenate(column) for column in zip(*parts, strict=True)))


def predict(model: torch.nn.Module, ds: Dataset, indices: np.ndarray, batch_size: int = 256,
            device: str = "cpu", label: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions (S, m, F, 2) and mode probabilities (S, m) for the given samples, or for the
    virtual ego of the given joint scenes (a JointStoreDataset: one prediction per scene);
    ``label``: show a progress bar. Positions are in each target's local frame (x along its
    heading at t0), in metres.

    >>> model, config = starnet.load_run(run)
    >>> ds = starnet.StoreDataset(data / "store" / "val")
    >>> positions, probabilities = starnet.predict(model, ds, np.arange(8))
    >>> positions.shape, bool(np.allclose(probabilities.sum(axis=1), 1.0))
    ((8, 3, 30, 2), True)
    """
    if ds.joint:
        out = predict_scenes(model, ds, indices, max(1, batch_size // 4), device, label)  # ~4 rows a scene
        ego = out.cand == 0
        return out.pos[ego], out.probs[ego]
    parts = [(out.pos.cpu().numpy(), out.probs.cpu().numpy())
             for out in forward_batches(model, ds, indices, batch_size, device, label, "samples")]
    return np.concatenate([p for p, _ in parts]), np.concatenate([q for _, q in parts])


def open_split(model_name: str, path: Path) -> Dataset:
    """The dataset a model trains on: joint scenes for joint models, single samples otherwise."""
    return JointStoreDataset(path) if model_name in JOINT else StoreDataset(path)


def open_run_split(model_name: str, model_config: ModelConfig, path: Path, run: Path) -> Dataset:
    """:func:`open_split` for a trained run, refused in one line when the store was sampled with
    windows other than the run's (its model reads a fixed number of past and future steps)."""
    ds = open_split(model_name, path)
    stored = ds.meta["config"]
    for name in ("history", "future"):
        if int(stored[name]) != getattr(model_config, name):
            raise InputError(path, f"sampled with {name} = {stored[name]} steps, and the run {run} reads "
                                   f"{getattr(model_config, name)}: use data sampled as the run's was")
    return ds


def validate(model: torch.nn.Module, ds: Dataset, indices: np.ndarray, device: str) -> dict[str, float]:
    pred, _ = predict(model, ds, indices, device=device)
    rows = ds.label_rows(indices)
    arrays = ds.arrays
    return summarize(pred, decoded(arrays, "future", rows), scalar(arrays, "heading_end_local", rows),
                     scalar(arrays, "speed_end", rows))
