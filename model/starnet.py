"""StarNet (single agent): track encoders, star-graph map model, map-dependent MHA, action
decoder, kinematic layer. This file only composes the components."""

from __future__ import annotations

import torch
from torch import nn

from model.batch import Batch
from model.config import ModelConfig
from model.layers.decoder import ActionDecoder
from model.layers.encoders import track_encoder
from model.layers.stargraph import StarGraph

#: Metres -> network units for absolute coordinates (tracks reach ~40 m, map vectors 50 m):
#: keeps first-layer pre-activations O(1) next to the 0/1 flags and one-hot types.
POS_SCALE = 0.1


def track_features(tracks: torch.Tensor) -> torch.Tensor:
    """(..., 3, H) [x, y, present] -> (..., 5, H) [x, y scaled, step displacement dx, dy, present].

    The encoder still sees positions (the track's place in the target's frame); the per-step
    displacements (0 where a step or its predecessor is absent) hand it the velocity directly,
    which it would otherwise have to learn to difference out of the positions.
    """
    xy, present = tracks[..., :2, :], tracks[..., 2:, :]
    both = present[..., 1:] * present[..., :-1]
    step = torch.nn.functional.pad((xy[..., 1:] - xy[..., :-1]) * both, (1, 0))
    return torch.cat([xy * POS_SCALE, step, present], dim=-2)


def nearest_context(batch: Batch, cfg: ModelConfig, queries: torch.Tensor | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Tracks (B, N', 3, H), agent mask (B, N'), map (B, Q', L, F), map mask (B, Q', L): the first
    ``cfg.neighbours`` other agents and ``cfg.map_chunks`` chunks of a batch (0: all; both are
    stored nearest first). Rows that ``queries`` (B, K) ask for are always kept (a joint model's
    candidates, whose joint-only rows come after the whole context): rows between the cap and
    them are masked out, not read."""
    tracks, agents, vectors, vec_valid = batch.tracks, batch.agent_mask, batch.map, batch.map_mask
    if cfg.neighbours:
        cap = n = 1 + cfg.neighbours
        if queries is not None and queries.numel():
            n = max(n, int(queries.max()) + 1)
        tracks, agents = tracks[:, :n], agents[:, :n]
        if n > cap:
            asked = torch.zeros_like(agents).scatter_(1, queries, True)
            agents = torch.cat([agents[:, :cap], agents[:, cap:] & asked[:, cap:]], dim=1)
    if cfg.map_chunks:
        vectors, vec_valid = vectors[:, :cfg.map_chunks], vec_valid[:, :cfg.map_chunks]
    return tracks, agents, vectors, vec_valid


class StarNet(nn.Module):
    def __init__(self, cfg: ModelConfig, vector_dim: int = 6) -> None:
        super().__init__()
        self.cfg = cfg
        self.tracks = track_encoder(cfg, 5, cfg.history, cfg.d_track)
        self.actions = track_encoder(cfg, 2, cfg.history - 1, cfg.d_action)
        self.star = StarGraph(vector_dim, cfg.d_track, cfg.heads, cfg.gat_layers, cfg.star_edges == "directed")
        self.mha = nn.MultiheadAttention(cfg.d_track, cfg.heads, batch_first=True)
        if cfg.context_residual:
            nn.init.zeros_(self.mha.out_proj.weight)
            nn.init.zeros_(self.mha.out_proj.bias)
        self.decoder = ActionDecoder(cfg)
        #: Every agent row encoded, padding multiplied out, and no shortcut for context-free
        #: batches: the same outputs through shape-static operations, as ``torch.export``
        #: needs (model/inference/export.py sets it); the default skips the padding's work.
        self.dense = False

    def context_modules(self) -> tuple[nn.Module, ...]:
        """The modules only a step with context trains (a context warm-up step leaves them alone)."""
        return self.star, self.mha

    def encode(self, batch: Batch, queries: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Agent embeddings after map-dependent interaction and the target's action embedding.

        ``queries`` (B, K) are rows of the track list whose MHA outputs are wanted (default: the
        target's row 0 only); returns (B, K, D) and (B, d_action). Joint-StarNet asks for every
        joint candidate's row of each candidate's frame.
        """
        tracks, agents, vectors, vec_valid = nearest_context(batch, self.cfg, queries)
        agents = agents.clone()
        agents[:, 0] = True
        if not self.cfg.use_neighbours:
            agents[:, 1:] = False
        z, w = self._embed(tracks, agents, batch.actions)
        vec_valid = vec_valid & self.cfg.use_map
        if self.cfg.context_residual and not self.dense and not (agents[:, 1:].any() or vec_valid.any()):
            # Nothing to add (a context warm-up batch): exactly what the MHA below would give.
            return (z[:, :1] if queries is None else z.gather(1, queries[..., None].expand(-1, -1, z.shape[-1]))), w
        vectors = torch.cat([vectors[..., :4] * POS_SCALE, vectors[..., 4:]], dim=-1)
        q = self.star(vectors, vec_valid, z[:, 0])
        tokens = torch.cat([z, q], dim=1)
        keep = torch.cat([agents, vec_valid.any(dim=-1)], dim=1)
        keep[:, 0] = True
        rows = tokens[:, :1] if queries is None else tokens.gather(
            1, queries[..., None].expand(-1, -1, tokens.shape[-1]))
        if self.cfg.context_residual:
            return self._add_context(rows, tokens, keep, queries), w
        out, _ = self.mha(rows, tokens, tokens, key_padding_mask=~keep, need_weights=False)
        return out, w

    def _add_context(self, rows: torch.Tensor, tokens: torch.Tensor, keep: torch.Tensor,
                     queries: torch.Tensor | None) -> torch.Tensor:
        """``ModelConfig.context_residual``: each row (B, K, D) plus the MHA's reading of the
        other tokens (B, T, D) that ``keep`` (B, T) allows (not its own: the row already carries
        it); a row with nothing else to read gets exactly 0 added, and so does every row before
        training (the output projection starts at zero)."""
        b, k, _d = rows.shape
        rows_idx = rows.new_zeros(b, k, dtype=torch.long) if queries is None else queries
        own = torch.nn.functional.one_hot(rows_idx, tokens.shape[1]).bool()  # (B, K, T)
        allowed = keep[:, None, :] & ~own
        has_context = allowed.any(dim=-1, keepdim=True)  # (B, K, 1)
        allowed = allowed | (own & ~has_context)  # no all-masked row (NaN); its reading is zeroed below
        mask = (~allowed).repeat_interleave(self.cfg.heads, dim=0)  # (B * heads, K, T)
        out, _ = self.mha(rows, tokens, tokens, attn_mask=mask, need_weights=False)
        return rows + out * has_context

    def _embed(self, tracks: torch.Tensor, agents: torch.Tensor, actions: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Track embeddings z (B, N, d_track) of the present agents (row 0 the target; zeros
        elsewhere) and the target's action embedding w (B, d_action). Only present agents are
        encoded: padding costs nothing and cannot change any output."""
        b, n = agents.shape
        if self.dense:
            z = self.tracks(track_features(tracks.flatten(0, 1))).view(b, n, -1) * agents[..., None]
            return z, self.actions(actions.transpose(1, 2))
        z = tracks.new_zeros(b, n, self.cfg.d_track)
        z[agents] = self.tracks(track_features(tracks[agents])).to(z.dtype)
        return z, self.actions(actions.transpose(1, 2))

    def decode(self, z: torch.Tensor, w: torch.Tensor, batch: Batch
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Positions (B, m, F, 2), mode logits (B, m), actions (B, m, F, 2) of each row's target."""
        return self.decoder.decode(z, w, batch.scalars)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Predicted positions (B, m, F, 2), mode logits (B, m) and actions (B, m, F, 2)."""
        z, w = self.encode(batch)
        return self.decode(z[:, 0], w, batch)
