"""Map-less baseline (not in the paper): an MLP on the target's own past only, the model a user
would pick when the map does not pay. Its input is the target's track features (positions and
per-step displacements, as StarNet's track encoder sees them) and its past actions; no map, no
neighbours. Two heads: StarNet's action decoder and kinematic layer (``mlp``), or positions
straight from a linear layer (``mlp-xy``); both train with the same loss as every model.
"""

from __future__ import annotations

import torch

from model.batch import Batch
from model.config import ModelConfig
from model.layers.decoder import ActionDecoder
from model.layers.encoders import PastEncoder
from model.starnet import track_features

#: Metres -> head units of the direct head (positions reach ~40 m in 3 s).
POSITION_SCALE = 0.1


class PastMLP(PastEncoder):
    def __init__(self, cfg: ModelConfig, vector_dim: int = 6, direct: bool = False) -> None:
        d_out = (cfg.modes * (2 * cfg.future + 1), 0) if direct else (cfg.d_track, cfg.d_action)
        super().__init__(cfg, *d_out)
        self.cfg, self.direct = cfg, direct
        if not direct:
            self.decoder = ActionDecoder(cfg)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Positions (B, m, F, 2), mode logits (B, m) and actions (B, m, F, 2); the direct head
        predicts no actions: (B, m, 0, 2)."""
        z, w = super().forward(track_features(batch.tracks[:, 0]), batch.actions)
        if not self.direct:
            return self.decoder.decode(z, w, batch.scalars)
        b, m, f = len(z), self.cfg.modes, self.cfg.future
        pos = z[:, : m * f * 2].reshape(b, m, f, 2) / POSITION_SCALE
        return pos, z[:, m * f * 2:], pos.new_zeros(b, m, 0, 2)
