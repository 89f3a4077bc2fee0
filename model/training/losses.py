"""L = L_reg + beta * L_class: winner-takes-all displacement of the best mode plus the
cross-entropy of the mode scores with the best mode as the label.

The best mode is each row's own (the paper's loss, for every model) or, for joint scenes with
``scene_weight`` (not in the paper), partly the scene's: the one mode index whose summed ADE
over the scene's agents is least, which is the choice minJointADE makes.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from model.batch import Batch
from model.config import TrainConfig
from model.registry import JOINT
from pipeline.errors import InputError


def _ade(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """(B, m) mean displacement of each mode of ``pred`` (B, m, F, 2) from ``gt`` (B, F, 2)."""
    return torch.linalg.vector_norm(pred - gt[:, None], dim=-1).mean(dim=-1)


def _wta(ade: torch.Tensor, logits: torch.Tensor, best: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(regression, classification) of the modes ``best`` (B,)."""
    return ade.gather(1, best[:, None]).mean(), F.cross_entropy(logits, best)


def _report(reg: torch.Tensor, cls: torch.Tensor, beta: float) -> tuple[torch.Tensor, dict[str, float]]:
    loss = reg + beta * cls
    return loss, {"loss": float(loss.detach()), "reg": float(reg.detach()), "cls": float(cls.detach())}


def wta_loss(pred: torch.Tensor, logits: torch.Tensor, gt: torch.Tensor, beta: float = 1.0
             ) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's loss: each row's best mode (least ADE) regressed and its scores' label."""
    ade = _ade(pred, gt)
    return _report(*_wta(ade, logits, ade.argmin(dim=1)), beta)


def scene_modes(ade: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
    """(R,) for each row, the mode of least ADE summed over the rows of its scene (``scene`` (R,))."""
    summed = torch.zeros(int(scene.max()) + 1, ade.shape[1], dtype=ade.dtype, device=ade.device)
    summed.index_add_(0, scene, ade.detach())
    return summed.argmin(dim=1)[scene]


def joint_wta_loss(pred: torch.Tensor, logits: torch.Tensor, gt: torch.Tensor, scene: torch.Tensor,
                   beta: float = 1.0, scene_weight: float = 0.0) -> tuple[torch.Tensor, dict[str, float]]:
    """(1 - scene_weight) x the rows' own winner-takes-all loss + scene_weight x the scene's: every
    row of a scene regresses the scene's mode (``scene_modes``) and learns it as the label, so
    the modes of one index become one joint future. 0: the paper's loss."""
    ade = _ade(pred, gt)
    reg, cls = _wta(ade, logits, ade.argmin(dim=1))
    if scene_weight > 0:
        scene_reg, scene_cls = _wta(ade, logits, scene_modes(ade, scene))
        reg = (1 - scene_weight) * reg + scene_weight * scene_reg
        cls = (1 - scene_weight) * cls + scene_weight * scene_cls
    return _report(reg, cls, beta)


def check_loss(cfg: TrainConfig, model_name: str) -> None:
    """A scene loss (``TrainConfig.scene_wta``) needs a model that predicts scenes."""
    if cfg.scene_wta > 0 and model_name not in JOINT:
        raise InputError("--set scene_wta", f"only joint models predict scenes, not {model_name}")


def batch_loss(cfg: TrainConfig, net: torch.nn.Module, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
    """The training loss of a batch through ``net``: each target's best mode (``beta`` weighing
    the mode scores), or with ``scene_wta`` partly the scene's."""
    pred, logits, _ = net(batch)
    if cfg.scene_wta:
        return joint_wta_loss(pred, logits, batch.future, batch.scene, cfg.beta, cfg.scene_wta)
    return wta_loss(pred, logits, batch.future, cfg.beta)
