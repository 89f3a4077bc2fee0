"""L = L_reg + beta * L_class: winner-takes-all displacement of the best mode plus the
cross-entropy of the mode scores with the best mode as the label."""

from __future__ import annotations

import torch
from torch.nn import functional as F


def wta_loss(pred: torch.Tensor, logits: torch.Tensor, gt: torch.Tensor, beta: float = 1.0
             ) -> tuple[torch.Tensor, dict[str, float]]:
    err = torch.linalg.vector_norm(pred - gt[:, None], dim=-1)  # (B, m, F)
    ade = err.mean(dim=-1)
    best = ade.argmin(dim=1)
    reg = ade.gather(1, best[:, None]).mean()
    cls = F.cross_entropy(logits, best)
    loss = reg + beta * cls
    return loss, {"loss": float(loss.detach()), "reg": float(reg.detach()), "cls": float(cls.detach())}
