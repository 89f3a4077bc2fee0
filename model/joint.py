"""joint-StarNet (docs/design.md §9): StarNet's local steps in every candidate's frame, then one
Joint MHA over the K^2 features z^k_j that builds an implicit global frame.

A batch is the flat list of the R = sum(K) candidate rows of S scenes (each row a normal
single-agent sample in that candidate's frame) plus the scene structure: ``scene`` (R,),
``cand`` (R,) and ``context`` (R, K') (row of candidate j in this frame's track list). Scenes
with different K share one padded (S, K'^2, K'^2) attention mask instead of a loop over scenes:
the single-agent part costs R rows (linear in K), only the Joint MHA is quadratic.
"""

from __future__ import annotations

import torch
from torch import nn

from model.batch import SceneBatch
from model.config import ModelConfig
from model.starnet import StarNet


def joint_attention_mask(agent_of: torch.Tensor, valid: torch.Tensor, masked: bool = True) -> torch.Tensor:
    """Allowed attention (S, K^2, K^2) between the tokens (frame k, position p), index k * K + p.

    ``agent_of`` (S, K, K) names the agent at position p of frame k; ``valid`` (S, K, K) marks
    real tokens. With ``masked`` a token attends only to the same agent's tokens in every frame
    (the paper's Figure 4); without, to every real token of its scene. Padding tokens attend to
    themselves only, so no softmax row is empty.
    """
    s, k, _ = agent_of.shape
    agent = agent_of.reshape(s, k * k)
    real = valid.reshape(s, k * k)
    allowed = real[:, :, None] & real[:, None, :]
    if masked:
        allowed &= agent[:, :, None] == agent[:, None, :]
    eye = torch.eye(k * k, dtype=torch.bool, device=agent_of.device)
    return allowed | (eye & ~real[:, :, None])


def scene_tokens(z: torch.Tensor, batch: SceneBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """The rows' local features (R, K', D) as each scene's tokens (S, K, K, D), indexed (scene,
    frame, agent), and which are real (S, K, K)."""
    context, scene, cand = batch.context, batch.scene, batch.cand
    k, s = context.shape[1], int(batch.joint_k.shape[0])
    tokens = z.new_zeros(s, k, k, z.shape[-1])
    tokens[scene, cand] = z
    valid = torch.zeros(s, k, k, dtype=torch.bool, device=z.device)
    valid[scene, cand] = context >= 0
    return tokens, valid


class JointStarNet(StarNet):
    """Per-row outputs like StarNet: each candidate's modes in its own frame."""

    def __init__(self, cfg: ModelConfig, vector_dim: int = 6) -> None:
        super().__init__(cfg, vector_dim)
        self.joint = nn.MultiheadAttention(cfg.d_track, cfg.heads, batch_first=True)
        if cfg.joint_residual:  # z^k_k + Joint MHA(...), which starts as the identity on z^k_k
            nn.init.zeros_(self.joint.out_proj.weight)
            nn.init.zeros_(self.joint.out_proj.bias)

    def forward(self, batch: SceneBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        z, w = self.encode(batch, batch.context.clamp(min=0))  # (R, K', D): z^k_j of row r's frame k
        return self.decode(self.mix(z, batch), w, batch)

    def mix(self, z: torch.Tensor, batch: SceneBatch) -> torch.Tensor:
        """The Joint MHA: (R, K', D) local features -> (R, D) z^k_k in the implicit global frame.

        Only the rows z^k_k of its output are decoded, so only they are computed: each row's
        query z^k_k attends to the keys its row of the paper's K^2 x K^2 mask
        (``joint_attention_mask``) allows, agent k's tokens in every frame (or, without the
        mask, every real token of the scene), as a key padding mask. The same attention as the
        full masked one, a K-th (K^2-th without the mask) of its queries and no (S, K^2, K^2)
        mask: the full form took ~12 % of a training step's forward at K = 8.
        """
        scene, cand = batch.scene, batch.cand
        tokens, valid = scene_tokens(z, batch)
        rows = torch.arange(len(cand), device=z.device)
        query = z[rows, cand][:, None]  # (R, 1, D): z^k_k
        if self.cfg.joint_mask:
            keys, real = tokens[scene, :, cand], valid[scene, :, cand]  # (R, K, D): agent k in every frame
        else:
            keys, real = tokens[scene].flatten(1, 2), valid[scene].flatten(1, 2)  # (R, K^2, D)
        out, _ = self.joint(query, keys, keys, key_padding_mask=~real, need_weights=False)
        mixed = out[:, 0]
        return query[:, 0] + mixed if self.cfg.joint_residual else mixed


def full_mix(model: JointStarNet, z: torch.Tensor, batch: SceneBatch) -> torch.Tensor:
    """The Joint MHA as the paper draws it (Figure 4): all K^2 tokens of each scene as queries
    under the (S, K^2, K^2) mask of ``joint_attention_mask``, then the rows z^k_k selected. The
    reference that ``JointStarNet.mix`` is tested and timed against (benchmarks/joint_cost.py)."""
    scene, cand = batch.scene, batch.cand
    tokens, valid = scene_tokens(z, batch)
    s, k = valid.shape[:2]
    allowed = joint_attention_mask(torch.arange(k, device=z.device).expand(s, k, k), valid, model.cfg.joint_mask)
    flat = tokens.reshape(s, k * k, -1)
    mask = (~allowed).repeat_interleave(model.cfg.heads, dim=0)  # True: not allowed
    out, _ = model.joint(flat, flat, flat, attn_mask=mask, need_weights=False)
    mixed = out.reshape(s, k, k, -1)[scene, cand, cand]
    return z[torch.arange(len(cand), device=z.device), cand] + mixed if model.cfg.joint_residual else mixed
