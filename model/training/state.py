"""What one training process works with, and where it stands (built by model/training/loop.py)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch.utils.data import Dataset

from model.config import ModelConfig, TrainConfig
from model.run import RunConfig
from model.training.distributed import World
from model.training.schedule import Schedule
from model.training.warmup import ContextWarmup


@dataclass
class TrainingRun:
    """The model, its optimiser, schedule and warm-up, the data, and the run's counters."""

    model: torch.nn.Module
    net: torch.nn.Module  # the model, or its DistributedDataParallel wrapper
    opt: torch.optim.Optimizer
    schedule: Schedule
    warmup: ContextWarmup
    train_ds: Dataset
    cfg: TrainConfig
    device: str
    world: World
    unit: str  # "samples" or "scenes"
    total_steps: int
    model_cfg: ModelConfig = dataclasses.field(default_factory=ModelConfig)  # as built (history from the store)
    steps_per_epoch: int = 0
    done_steps: int = 0
    seen: int = 0
    first_epoch: int = 0  # this process's first epoch (0: a fresh run)
    record: RunConfig | None = None  # config.json, written with the checkpoints
