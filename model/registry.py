"""Model names (the CLI's --model values) -> classes."""

from __future__ import annotations

from dataclasses import replace

from torch import nn

from model.config import ModelConfig
from model.ffw_asp import FFWASP
from model.joint import JointStarNet
from model.mlp import PastMLP
from model.starnet import StarNet
from model.vectornet import VectorNet
from pipeline.errors import InputError

MODELS = {"starnet": StarNet, "joint-starnet": JointStarNet, "joint-starnet-no-mask": JointStarNet,
          "vectornet": VectorNet, "ffw-asp": FFWASP, "mlp": PastMLP, "mlp-xy": PastMLP}
#: Models trained and evaluated on joint scenes (batches of candidate rows) instead of single samples.
JOINT = {"joint-starnet", "joint-starnet-no-mask"}


def build_model(name: str, cfg: ModelConfig) -> nn.Module:
    if name not in MODELS:
        raise InputError(name, f"unknown model (known: {', '.join(MODELS)})")
    if name == "joint-starnet-no-mask":
        cfg = replace(cfg, joint_mask=False)
    if name == "mlp-xy":
        return PastMLP(cfg, direct=True)
    return MODELS[name](cfg)
