"""A trained run folder: its config and best weights, loaded safely (weights_only=True)."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from model.config import ModelConfig
from model.registry import build_model
from pipeline.errors import InputError


def load_run(run: Path, device: str = "cpu") -> tuple[nn.Module, dict]:
    run = Path(run)
    cfg_file, weights = run / "config.json", run / "best.pt"
    for f in (cfg_file, weights):
        if not f.is_file():
            raise InputError(f, "missing: not a finished 'starnet fit' run folder")
    config = json.loads(cfg_file.read_text())
    model = model_from_config(config).to(device)
    model.load_state_dict(torch.load(weights, weights_only=True, map_location=device)["model"])
    model.eval()
    return model, config


def model_from_config(config: dict) -> nn.Module:
    """A fresh (untrained) model of a run's config.json."""
    # JSON turns the config's tuples into lists; settings a run's config lacks take their defaults.
    mc = {k: tuple(v) if isinstance(v, list) else v for k, v in config["model_config"].items()}
    return build_model(config["model"], ModelConfig(**mc))
