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
    mc = dict(config["model_config"])
    mc["decoder_widths"] = tuple(mc["decoder_widths"])
    if "track_widths" in mc:  # runs from before track_widths was a setting used the default
        mc["track_widths"] = tuple(mc["track_widths"])
    return build_model(config["model"], ModelConfig(**mc))
