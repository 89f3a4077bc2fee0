"""Model names (the CLI's --model values) -> classes."""

from __future__ import annotations

from torch import nn

from model.config import ModelConfig
from model.starnet import StarNet
from pipeline.errors import InputError

MODELS = {"starnet": StarNet}


def build_model(name: str, cfg: ModelConfig) -> nn.Module:
    if name not in MODELS:
        raise InputError(name, f"unknown model (known: {', '.join(MODELS)})")
    return MODELS[name](cfg)
