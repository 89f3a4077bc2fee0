"""Map-less baseline (not in the paper): an MLP on the target's own past only, the model a user
would pick when the map does not pay. Its input is the target's track features (positions and
per-step displacements, as StarNet's track encoder sees them) and its past actions; no map, no
neighbours. Two heads: StarNet's action decoder and kinematic layer (``mlp``), or positions
straight from a linear layer (``mlp-xy``); both train with the same loss as every model.
"""

from __future__ import annotations

import torch
from torch import nn

from model.config import ModelConfig
from model.decoder import ActionDecoder
from model.starnet import track_features

#: Metres -> head units of the direct head (positions reach ~40 m in 3 s).
POSITION_SCALE = 0.1


class PastMLP(nn.Module):
    def __init__(self, cfg: ModelConfig, vector_dim: int = 6, direct: bool = False) -> None:
        super().__init__()
        self.cfg, self.direct = cfg, direct
        w1, w2 = cfg.mlp_widths
        d_in = 5 * cfg.history + 2 * (cfg.history - 1)
        self.body = nn.Sequential(nn.Linear(d_in, w1), nn.LayerNorm(w1), nn.ReLU(),
                                  nn.Linear(w1, w2), nn.LayerNorm(w2), nn.ReLU())
        if direct:
            self.head = nn.Linear(w2, cfg.modes * (2 * cfg.future + 1))
        else:
            self.head = nn.Linear(w2, cfg.d_track + cfg.d_action)
            self.decoder = ActionDecoder(cfg)

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Positions (B, m, F, 2), mode logits (B, m) and actions (B, m, F, 2); the direct head
        predicts no actions: (B, m, 0, 2)."""
        target = track_features(batch["tracks"][:, 0])  # (B, 5, H)
        x = torch.cat([target.flatten(1), batch["actions"].flatten(1)], dim=-1)
        out = self.head(self.body(x))
        if not self.direct:
            z, w = out.split([self.cfg.d_track, self.cfg.d_action], dim=-1)
            return self.decoder.decode(z, w, batch["scalars"])
        b, m, f = len(out), self.cfg.modes, self.cfg.future
        pos = out[:, : m * f * 2].reshape(b, m, f, 2) / POSITION_SCALE
        return pos, out[:, m * f * 2:], pos.new_zeros(b, m, 0, 2)
