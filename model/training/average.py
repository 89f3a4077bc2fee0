"""An exponential moving average of the weights (``TrainConfig.ema``; not in the paper): with it
on, the average, not the last step's weights, is what a run validates and keeps in best.pt.

The average starts at the initial weights and follows every optimiser step with the decay
min(ema, (1 + n) / (10 + n)) at step n, so its first steps are not held back by the random
start. Its BatchNorm statistics are re-estimated for its own weights at every epoch's end, as
the trained model's are (model/training/loop.py, refresh_batchnorm).
"""

from __future__ import annotations

import copy

import torch


def decay_at(ema: float, step: int) -> float:
    """The average's decay at optimiser step ``step`` (0-based)."""
    return min(ema, (1 + step) / (10 + step))


class WeightAverage:
    """The average of ``model``'s parameters (off when ``ema`` is 0: then it is the model itself)."""

    def __init__(self, model: torch.nn.Module, ema: float) -> None:
        self.ema, self.steps = ema, 0
        self.model = copy.deepcopy(model) if ema > 0 else model
        if ema > 0:
            for p in self.model.parameters():
                p.requires_grad_(False)

    @property
    def on(self) -> bool:
        return self.ema > 0

    def update(self, model: torch.nn.Module) -> None:
        """Follow one optimiser step of ``model`` (the module whose parameters the optimiser changes)."""
        if not self.on:
            return
        weight = 1.0 - decay_at(self.ema, self.steps)
        with torch.no_grad():
            for average, current in zip(self.model.parameters(), model.parameters(), strict=True):
                average.lerp_(current, weight)
        self.steps += 1

    def state_dict(self) -> dict:
        """What last.pt keeps of the average (None when off)."""
        return {"model": self.model.state_dict(), "steps": self.steps} if self.on else None

    def load_state_dict(self, state: dict | None, model: torch.nn.Module) -> None:
        """The average last.pt kept; a run that kept none (trained without it) starts it at ``model``."""
        if not self.on:
            return
        if state is None:
            self.model.load_state_dict(model.state_dict())
            return
        self.model.load_state_dict(state["model"])
        self.steps = int(state["steps"])
