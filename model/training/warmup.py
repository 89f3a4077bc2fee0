"""The context warm-up, one lever in one place (``TrainConfig.context_warmup``,
``context_warmup_epochs``, ``context_restart``; not in the paper).

The first share of a run trains on each target's own past alone (map and other agents cut away,
a fraction of a step's CPU); then on whole samples. With ``context_restart`` the parameters only
the context uses, untrained until then, run the cosine afresh from where the context begins.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.utils.data import Dataset

from model.batch import Batch
from model.config import ModelConfig, TrainConfig
from model.data import TargetOnlyDataset
from model.registry import JOINT
from model.starnet import StarNet
from pipeline.errors import InputError


@dataclass
class ContextWarmup:
    """Where a run stands with its warm-up: ``start`` is the run's progress (0..1) at its first
    step with context (None: none yet), kept in last.pt so a resumed run goes on as it was."""

    cfg: TrainConfig
    start: float | None = None

    @staticmethod
    def check(cfg: TrainConfig, model_name: str) -> None:
        if cfg.context_warmup > 0 and model_name in JOINT:
            raise InputError("--set context_warmup", "joint models need their context (candidates) from the first step")

    def warming_up(self, progress: float, epochs_done: float) -> bool:
        """Whether a step at ``progress`` (0..1 of the run) after ``epochs_done`` epochs (fractional)
        trains on the target's own past only."""
        capped = self.cfg.context_warmup_epochs > 0 and epochs_done >= self.cfg.context_warmup_epochs
        return progress < self.cfg.context_warmup and not capped

    def step_batch(self, batch: Batch, progress: float, epochs_done: float) -> Batch:
        """The batch a training step at ``progress`` learns from."""
        if self.warming_up(progress, epochs_done):
            return batch.target_only()
        if self.start is None:
            self.start = progress
        return batch

    def parameter_groups(self, model: torch.nn.Module) -> list:
        """The optimiser's parameters: with ``context_restart``, the model's context modules' in a
        group of their own (its lr restarts, :meth:`context_progress`)."""
        params = list(model.parameters())
        if not (self.cfg.context_restart and self.cfg.context_warmup > 0 and hasattr(model, "context_modules")):
            return params
        own = {id(p) for m in model.context_modules() for p in m.parameters()}
        return [{"params": [p for p in params if id(p) not in own], "context": False},
                {"params": [p for p in params if id(p) in own], "context": True}]

    def context_progress(self, progress: float) -> float:
        """The context group's own progress through its restarted cosine at the run's ``progress``
        (the run's progress until the context begins)."""
        if self.start is None or self.start >= 1.0:
            return progress
        return (progress - self.start) / (1.0 - self.start)

    def epoch_end_sets(self, model: torch.nn.Module, model_cfg: ModelConfig, train_ds: Dataset,
                       val_ds: Dataset | None) -> tuple[Dataset, Dataset | None]:
        """The train dataset an epoch's end refreshes BatchNorm on, and the val dataset it scores.

        While the warm-up of a StarNet with ``context_residual`` lasts (no step with context yet),
        its context adds exactly 0, so target-only batches give the same statistics and the same
        predictions at a fraction of the cost (benchmarks/step_cost.py --epoch-end).
        """
        warming = self.start is None and self.cfg.context_warmup > 0
        if not (warming and model_cfg.context_residual and isinstance(model, StarNet)):
            return train_ds, val_ds
        return TargetOnlyDataset(train_ds), None if val_ds is None else TargetOnlyDataset(val_ds)
