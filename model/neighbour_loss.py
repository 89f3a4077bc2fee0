"""StarNet scored on its target and on the other targets in its context (not in the paper).

A single-agent sample encodes up to 8 other agents for the target's sake; several of them are
targets themselves, with their own futures in the store. ``TrainConfig.neighbour_loss`` decodes
those agents' rows of the same context MHA too (each with its own past actions, speed and
length, through the same decoder and kinematic layer, in its own frame) and adds their
winner-takes-all loss, weighted, to the target's: more supervised trajectories per encoded
sample, at the price of decoding them. Inference and validation read the target only.
"""

from __future__ import annotations

import torch
from torch import nn

from model.losses import wta_loss
from model.starnet import StarNet


class WithNeighbours(nn.Module):
    """The training objective: (loss, info) of a batch of :class:`model.data.NeighbourTargets`;
    a batch without ``nb_slot`` (a context warm-up batch) is scored on its target alone."""

    def __init__(self, model: StarNet, weight: float, beta: float = 1.0) -> None:
        """``model``: a single-agent StarNet with the shared target encoder (model.train checks
        the settings before anything loads)."""
        super().__init__()
        self.model, self.weight, self.beta = model, weight, beta

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        if "nb_slot" not in batch:
            pred, logits, _ = self.model(batch)
            return wta_loss(pred, logits, batch["future"], self.beta)
        b = len(batch["future"])
        mask = batch["nb_mask"]
        queries = torch.cat([batch["nb_slot"].new_zeros(b, 1), batch["nb_slot"]], dim=1)
        z, w = self.model.encode(batch, queries)  # (B, 1 + M, D): the target's row, then the neighbours'
        w_nb = self.model.actions(batch["nb_actions"][mask].transpose(1, 2))
        # One decoder pass over targets and neighbours (one GRU call, one BatchNorm batch).
        pos, logits, _ = self.model.decoder.decode(torch.cat([z[:, 0], z[:, 1:][mask]]), torch.cat([w, w_nb]),
                                                   torch.cat([batch["scalars"], batch["nb_scalars"][mask]]))
        loss, info = wta_loss(pos[:b], logits[:b], batch["future"], self.beta)
        if len(w_nb):
            nb_loss, _ = wta_loss(pos[b:], logits[b:], batch["nb_future"][mask], self.beta)
            loss = loss + self.weight * nb_loss
            info["loss"] = float(loss.detach())
        return loss, info
