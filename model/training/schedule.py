"""The optimiser and its learning-rate schedule (``TrainConfig.schedule``, ``lr_factor``, ``patience``).

"plateau" is the paper's: x ``lr_factor`` after ``patience`` epochs without a better val minFDE.
"cosine" anneals per step to 0 over the run's epochs or budget (what a fixed CPU budget wants:
a plateau rule rarely fires within a few epochs); a context group (model/training/warmup.py)
runs its own cosine from where the context begins.
"""

from __future__ import annotations

import math

import torch

from model.config import TrainConfig
from model.training.warmup import ContextWarmup


def make_optimizer(params: list, lr: float, weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """Adam (AdamW with ``weight_decay``) with its fused kernel where this torch has one (one pass over
    all parameters instead of ~10 small operations per tensor: 5 % of a CPU training step, benchmarks/README.md)."""
    kind, extra = (torch.optim.AdamW, {"weight_decay": weight_decay}) if weight_decay else (torch.optim.Adam, {})
    try:
        return kind(params, lr=lr, fused=True, **extra)
    except (RuntimeError, TypeError):
        return kind(params, lr=lr, **extra)


def cosine_lr(lr: float, progress: float) -> float:
    """The cosine schedule's lr at ``progress`` (0..1)."""
    return lr * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


class Schedule:
    """The run's schedule over ``opt``: :meth:`before_step` (cosine) and :meth:`after_validation`
    (plateau); its state is the plateau rule's, kept in last.pt."""

    def __init__(self, opt: torch.optim.Optimizer, cfg: TrainConfig, warmup: ContextWarmup) -> None:
        self.opt, self.cfg, self.warmup = opt, cfg, warmup
        self.plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="min", factor=cfg.lr_factor,
                                                                  patience=cfg.patience - 1, threshold=1e-3)

    def before_step(self, progress: float) -> None:
        """Every parameter group's lr for a step at ``progress`` (0..1) of the run (cosine only)."""
        if self.cfg.schedule != "cosine":
            return
        for group in self.opt.param_groups:
            own = self.warmup.context_progress(progress) if group.get("context") else progress
            group["lr"] = cosine_lr(self.cfg.lr, own)

    def after_validation(self, min_fde: float) -> None:
        if self.cfg.schedule == "plateau":
            self.plateau.step(min_fde)

    def state_dict(self) -> dict:
        return self.plateau.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.plateau.load_state_dict(state)
