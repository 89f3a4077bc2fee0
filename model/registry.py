"""Model names (the CLI's --model values) -> classes."""

from __future__ import annotations

from dataclasses import replace

from torch import nn

from model.baselines.ffw_asp import FFWASP
from model.baselines.mlp import PastMLP
from model.baselines.vectornet import VectorNet
from model.config import ModelConfig, Recipe
from model.joint import JointStarNet
from model.starnet import StarNet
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


def recipe_for(recipe: Recipe, name: str) -> Recipe:
    """``recipe`` as it applies to model ``name``. Its StarNet levers were measured on StarNet:
    other models keep the paper's ActorNet track encoder, and only single-agent StarNet trains its
    first share on the target's own past (joint models need their candidates from the start); joint
    models train with the recipe's share of the scene loss (``Recipe.joint_scene_wta``)."""
    model, train = recipe.model, recipe.train
    if name not in JOINT | {"starnet"}:
        model = replace(model, track_encoder="actornet")
    if name != "starnet":
        train = replace(train, context_warmup=0.0)
    if name in JOINT:
        train = replace(train, scene_wta=recipe.joint_scene_wta)
    return replace(recipe, model=model, train=train)
