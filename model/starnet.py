"""StarNet (single agent): track encoders, star-graph map model, map-dependent MHA, action
decoder, kinematic layer. This file only composes the components."""

from __future__ import annotations

import torch
from torch import nn

from model.config import ModelConfig
from model.decoder import ActionDecoder
from model.encoders import TrackEncoder
from model.kinematics import rollout
from model.stargraph import StarGraph
from pipeline.tensor_store import SCALARS

V0, LENGTH = SCALARS.index("v0"), SCALARS.index("length")


class StarNet(nn.Module):
    def __init__(self, cfg: ModelConfig, vector_dim: int = 6) -> None:
        super().__init__()
        self.cfg = cfg
        self.tracks = TrackEncoder(3, cfg.d_track)
        self.actions = TrackEncoder(2, cfg.d_action)
        self.star = StarGraph(vector_dim, cfg.d_track, cfg.heads, cfg.gat_layers)
        self.mha = nn.MultiheadAttention(cfg.d_track, cfg.heads, batch_first=True)
        self.decoder = ActionDecoder(cfg)

    def encode(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, D) target embedding after map-dependent interaction, (B, d_action) action embedding."""
        tracks = batch["tracks"]  # (B, N, 3, H)
        b, n, _c, _h = tracks.shape
        agents = batch["agent_mask"].clone()
        agents[:, 0] = True
        if not self.cfg.use_neighbours:
            agents[:, 1:] = False
        # Only present agents are encoded: padding costs nothing and cannot change any output.
        z = tracks.new_zeros(b, n, self.cfg.d_track)
        z[agents] = self.tracks(tracks[agents])
        vec_valid = batch["map_mask"] & self.cfg.use_map
        q = self.star(batch["map"], vec_valid, z[:, 0])
        tokens = torch.cat([z, q], dim=1)
        keep = torch.cat([agents, vec_valid.any(dim=-1)], dim=1)
        keep[:, 0] = True
        out, _ = self.mha(tokens[:, :1], tokens, tokens, key_padding_mask=~keep, need_weights=False)
        w = self.actions(batch["actions"].transpose(1, 2))
        return out[:, 0], w

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Predicted positions (B, m, F, 2), mode logits (B, m) and actions (B, m, F, 2)."""
        z, w = self.encode(batch)
        actions, logits = self.decoder(z, w)
        v0 = batch["scalars"][:, V0][:, None]
        lr = (batch["scalars"][:, LENGTH] / 2).clamp(min=0.5)[:, None]
        return rollout(v0, actions, lr), logits, actions
