"""VectorNet baseline (docs/design.md §10): every agent's past and every map chunk is a polyline of
vectors; a polyline subgraph (fully connected, 3 layers: node MLP, max-pool, concat) gives one
feature per polyline, one global self-attention layer relates them, and the target's row goes,
with its action-track embedding, into StarNet's multi-modal action decoder and kinematic layer
(as the StarNet paper did for its Table I).
"""

from __future__ import annotations

import torch
from torch import nn

from model.batch import Batch
from model.config import ModelConfig
from model.layers.decoder import ActionDecoder
from model.layers.encoders import track_encoder
from model.starnet import POS_SCALE


class SubgraphLayer(nn.Module):
    """Nodes (P, V, D) -> (P, V, D): half from a node MLP, half the polyline's max over its nodes.
    In a fully connected polyline graph with max aggregation this is each node's message."""

    def __init__(self, d_in: int, d: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(d_in, d // 2), nn.LayerNorm(d // 2), nn.ReLU())

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        h = self.mlp(x)
        pooled = h.masked_fill(~valid[..., None], float("-inf")).max(dim=1, keepdim=True).values
        return torch.cat([h, pooled.expand_as(h)], dim=-1)


class PolylineSubgraph(nn.Module):
    """(P, V, F) vectors with (P, V) validity -> (P, D) polyline features (every P has a valid node)."""

    def __init__(self, d_in: int, d: int, layers: int = 3) -> None:
        super().__init__()
        self.layers = nn.ModuleList(SubgraphLayer(d_in if i == 0 else d, d) for i in range(layers))

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, valid)
        return x.masked_fill(~valid[..., None], float("-inf")).max(dim=1).values


def track_vectors(tracks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(A, 3, H) tracks -> (A, H-1, 6) vectors [xs, ys, xe, ye (scaled), time to t0 (s), 1] and
    their validity (both ends present)."""
    xy = tracks[:, :2].transpose(1, 2) * POS_SCALE  # (A, H, 2)
    present = tracks[:, 2] > 0.5
    h = xy.shape[1]
    t = torch.arange(-(h - 2), 1, device=xy.device, dtype=xy.dtype).expand(len(xy), -1) * 0.1
    vec = torch.cat([xy[:, :-1], xy[:, 1:], t[..., None], torch.ones_like(t[..., None])], dim=-1)
    return vec, present[:, 1:] & present[:, :-1]


class VectorNet(nn.Module):
    def __init__(self, cfg: ModelConfig, vector_dim: int = 6) -> None:
        super().__init__()
        self.cfg = cfg
        self.agent_graph = PolylineSubgraph(6, cfg.d_track)
        self.map_graph = PolylineSubgraph(vector_dim, cfg.d_track)
        self.glob = nn.MultiheadAttention(cfg.d_track, cfg.heads, batch_first=True)
        self.actions = track_encoder(cfg, 2, cfg.history - 1, cfg.d_action)
        self.decoder = ActionDecoder(cfg)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        tracks = batch.tracks
        b, n = tracks.shape[:2]
        vec, vvalid = track_vectors(tracks.reshape(b * n, *tracks.shape[2:]))
        agents = vvalid.reshape(b, n, -1).any(dim=-1)
        agents[:, 0] = True  # the target: at least its last vector is present
        if not self.cfg.use_neighbours:
            agents[:, 1:] = False
        flat = agents.reshape(-1)
        z = tracks.new_zeros(b * n, self.cfg.d_track)
        z[flat] = self.agent_graph(vec[flat], vvalid[flat])
        mvalid = batch.map_mask & self.cfg.use_map
        chunks = mvalid.any(dim=-1)
        maps = batch.map
        maps = torch.cat([maps[..., :4] * POS_SCALE, maps[..., 4:]], dim=-1)
        q = maps.new_zeros(b, maps.shape[1], self.cfg.d_track)
        q[chunks] = self.map_graph(maps[chunks], mvalid[chunks])
        tokens = torch.cat([z.reshape(b, n, -1), q], dim=1)
        keep = torch.cat([agents, chunks], dim=1)
        out, _ = self.glob(tokens[:, :1], tokens, tokens, key_padding_mask=~keep, need_weights=False)
        w = self.actions(batch.actions.transpose(1, 2))
        return self.decoder.decode(out[:, 0], w, batch.scalars)
