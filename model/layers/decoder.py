"""Multi-modal action decoder: concat(z, w) -> Linear 512 (BN, tanh) -> Linear 256 (BN, tanh)
-> a 2-layer GRU iterated once per mode, each step giving one mode's action track and score.
With ``ModelConfig.decoder_state`` the concat also holds the target's v0 and length."""

from __future__ import annotations

import torch
from torch import nn

from model.config import ModelConfig
from model.layers.kinematic_layer import bound_actions, rollout
from pipeline.sampling.layout import SCALAR_INDEX

V0, LENGTH = SCALAR_INDEX["v0"], SCALAR_INDEX["length"]
#: v0 (m/s) and length (m) -> O(1) decoder inputs.
STATE_SCALE = (0.1, 0.2)


class ActionDecoder(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w1, w2 = cfg.decoder_widths
        self.mlp = nn.Sequential(
            nn.Linear(cfg.d_track + cfg.d_action + 2 * cfg.decoder_state, w1), nn.BatchNorm1d(w1), nn.Tanh(),
            nn.Linear(w1, w2), nn.BatchNorm1d(w2), nn.Tanh(),
        )
        self.gru = nn.GRU(w2, cfg.gru_hidden, num_layers=cfg.gru_layers, batch_first=True)
        self.head = nn.Linear(cfg.gru_hidden, cfg.future * 2 + 1)

    def forward(self, z: torch.Tensor, w: torch.Tensor, scalars: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, m, F, 2) bounded actions and (B, m) mode logits; ``scalars`` (B, S) the store's SCALARS."""
        parts = [z, w]
        if self.cfg.decoder_state:
            parts.append(scalars[:, [V0, LENGTH]] * scalars.new_tensor(STATE_SCALE))
        feat = self.mlp(torch.cat(parts, dim=-1))
        out, _ = self.gru(feat[:, None, :].expand(-1, self.cfg.modes, -1).contiguous())
        raw = self.head(out)  # (B, m, 2F + 1)
        actions = raw[..., :-1].reshape(*raw.shape[:2], self.cfg.future, 2)
        return bound_actions(actions, self.cfg.max_accel, self.cfg.max_steer), raw[..., -1]

    def decode(self, z: torch.Tensor, w: torch.Tensor, scalars: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Positions (B, m, F, 2) through the kinematic layer, mode logits (B, m), actions (B, m, F, 2):
        every model's output, from its target feature z and action embedding w."""
        actions, logits = self(z, w, scalars)
        return to_positions(actions, scalars), logits, actions


def kinematic_start(scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(v0, lr) (B, 1) each, what the kinematic layer starts each target from: its speed at t0
    and lr = length / 2 (at least 0.5 m)."""
    return scalars[:, V0][:, None], (scalars[:, LENGTH] / 2).clamp(min=0.5)[:, None]


def to_positions(actions: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
    """The kinematic layer: (B, m, F, 2) actions -> positions from each target's v0, lr = length / 2."""
    v0, lr = kinematic_start(scalars)
    return rollout(v0, actions, lr)
