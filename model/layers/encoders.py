"""Track encoders. The paper's, after LaneGCN's ActorNet: 1D residual convolutions at three
temporal scales, merged top-down, read out at the last (current) time step. Not in the paper
(``ModelConfig.track_encoder = "mlp"``): a two-layer MLP over the whole flattened track, a
fraction of the CPU per track (benchmarks/README.md)."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from model.config import ModelConfig


class Res1d(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.norm1 = nn.GroupNorm(1, c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, 3, padding=1, bias=False)
        self.norm2 = nn.GroupNorm(1, c_out)
        self.skip = (nn.Sequential(nn.Conv1d(c_in, c_out, 1, stride=stride, bias=False), nn.GroupNorm(1, c_out))
                     if stride != 1 or c_in != c_out else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(out)) + self.skip(x))


class TrackEncoder(nn.Module):
    """(B, C, T) tracks -> (B, d_out) embeddings."""

    def __init__(self, c_in: int, d_out: int, widths: tuple[int, int, int] = (32, 64, 128)) -> None:
        super().__init__()
        groups, c = [], c_in
        for i, w in enumerate(widths):
            groups.append(nn.Sequential(Res1d(c, w, stride=1 if i == 0 else 2), Res1d(w, w)))
            c = w
        self.groups = nn.ModuleList(groups)
        self.lateral = nn.ModuleList(nn.Conv1d(w, d_out, 1) for w in widths)
        self.out = Res1d(d_out, d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = []
        for g in self.groups:
            x = g(x)
            feats.append(x)
        out = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            out = F.interpolate(out, size=feats[i].shape[-1], mode="linear", align_corners=False)
            out = out + self.lateral[i](feats[i])
        return self.out(out)[:, :, -1]


class FlatTrackEncoder(nn.Module):
    """(B, C, T) tracks -> (B, d_out): Linear(C * T, width), LayerNorm, ReLU, Linear(width, d_out)."""

    def __init__(self, c_in: int, steps: int, d_out: int, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(c_in * steps, width), nn.LayerNorm(width), nn.ReLU(),
                                 nn.Linear(width, d_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.flatten(1))


class PastEncoder(nn.Module):
    """The target's own past -> (z (B, d_z), w (B, d_w)): one MLP over its flattened track
    features (B, 5, H) and past actions (B, H - 1, 2) together, two hidden layers of
    ``ModelConfig.mlp_widths`` with LayerNorm: the map-less ``mlp`` baseline's body."""

    def __init__(self, cfg: ModelConfig, d_z: int, d_w: int) -> None:
        super().__init__()
        w1, w2 = cfg.mlp_widths
        self.split = (d_z, d_w)
        self.body = nn.Sequential(nn.Linear(5 * cfg.history + 2 * (cfg.history - 1), w1), nn.LayerNorm(w1), nn.ReLU(),
                                  nn.Linear(w1, w2), nn.LayerNorm(w2), nn.ReLU())
        self.head = nn.Linear(w2, d_z + d_w)

    def forward(self, track: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(self.body(torch.cat([track.flatten(1), actions.flatten(1)], dim=-1)))
        z, w = out.split(self.split, dim=-1)
        return z, w


def track_encoder(cfg: ModelConfig, c_in: int, steps: int, d_out: int) -> nn.Module:
    """The track encoder ``cfg.track_encoder`` names, for ``c_in`` channels over ``steps`` steps."""
    if cfg.track_encoder == "mlp":
        return FlatTrackEncoder(c_in, steps, d_out, cfg.track_widths[-1] * 2)
    return TrackEncoder(c_in, d_out, cfg.track_widths)
