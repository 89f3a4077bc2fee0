"""FFW-ASP baseline (docs/design.md §10): a bird's-eye-view raster of the map and the tracks around
the target, a small CNN, and StarNet's action-track encoder, action decoder and kinematic layer.

The raster is drawn in torch from the same tensors every model gets, so the baseline needs no
other preprocessing: map vectors are sampled every half vector (2 m vectors -> 0.5 m) into one
channel per map kind, the target's and the other agents' past positions into two channels
whose value grows with recency (1 at t0). Cells keep the maximum of what falls into them.
"""

from __future__ import annotations

import torch
from torch import nn

from model.batch import Batch
from model.config import ModelConfig
from model.layers.decoder import ActionDecoder
from model.layers.encoders import track_encoder
from pipeline.maps.vectorize import KINDS

#: Raster window in the target's frame (metres) and cell size: 24 m behind to 40 m ahead, +-32 m.
X_RANGE, Y_RANGE, CELL = (-24.0, 40.0), (-32.0, 32.0), 1.0
VECTOR_SAMPLES = 5


def rasterize(tracks: torch.Tensor, maps: torch.Tensor, mvalid: torch.Tensor, kinds: int, use_map: bool = True,
              use_neighbours: bool = True) -> torch.Tensor:
    """(B, kinds + 2, H, W) raster of a batch's tracks, map and map mask (model.batch.Batch):
    map kinds, the target's past, the other agents' past."""
    b = tracks.shape[0]
    w = int((X_RANGE[1] - X_RANGE[0]) / CELL)
    h = int((Y_RANGE[1] - Y_RANGE[0]) / CELL)
    channels = kinds + 2
    # Map points: VECTOR_SAMPLES along each valid vector, channel = its kind.
    s = torch.linspace(0, 1, VECTOR_SAMPLES, device=maps.device)
    start, end = maps[..., None, :2], maps[..., None, 2:4]
    pts = start + s[:, None] * (end - start)  # (B, Q, L, S, 2)
    kind = maps[..., 4:4 + kinds].argmax(-1)[..., None].expand(pts.shape[:-1])
    keep = (mvalid & use_map)[..., None].expand(pts.shape[:-1])
    bidx = torch.arange(b, device=maps.device).view(b, 1, 1, 1).expand(pts.shape[:-1])
    parts = [(pts, kind, keep, bidx, torch.ones_like(pts[..., 0]))]
    # Track points: channel kinds (target) or kinds + 1 (others), value = recency in (0, 1].
    hist = tracks.shape[-1]
    txy = tracks[:, :, :2].transpose(2, 3)  # (B, N, H, 2)
    present = tracks[:, :, 2] > 0.5
    if not use_neighbours:
        present = present & (torch.arange(tracks.shape[1], device=tracks.device) == 0)[None, :, None]
    who = torch.full(present.shape, kinds + 1, device=tracks.device, dtype=torch.long)
    who[:, 0] = kinds
    recency = torch.arange(1, hist + 1, device=tracks.device, dtype=tracks.dtype).expand(present.shape) / hist
    tb = torch.arange(b, device=tracks.device).view(b, 1, 1).expand(present.shape)
    parts.append((txy, who, present, tb, recency))
    flat_idx, flat_val = [], []
    for p, c, k, bi, v in parts:
        ix = ((p[..., 0] - X_RANGE[0]) / CELL).floor().long()
        iy = ((p[..., 1] - Y_RANGE[0]) / CELL).floor().long()
        ok = k & (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        flat_idx.append((((bi * channels + c) * h + iy) * w + ix)[ok])
        flat_val.append(v[ok])
    raster = tracks.new_zeros(b * channels * h * w)
    raster.scatter_reduce_(0, torch.cat(flat_idx), torch.cat(flat_val), reduce="amax")
    return raster.view(b, channels, h, w)


class FFWASP(nn.Module):
    def __init__(self, cfg: ModelConfig, kinds: int = len(KINDS)) -> None:
        super().__init__()
        self.cfg, self.kinds = cfg, kinds
        layers, c = [], kinds + 2
        for width in (32, 64, 128, 128):
            layers += [nn.Conv2d(c, width, 3, stride=2, padding=1), nn.GroupNorm(1, width), nn.ReLU()]
            c = width
        self.cnn = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(c, cfg.d_track))
        self.actions = track_encoder(cfg, 2, cfg.history - 1, cfg.d_action)
        self.decoder = ActionDecoder(cfg)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raster = rasterize(batch.tracks, batch.map, batch.map_mask, self.kinds, self.cfg.use_map,
                           self.cfg.use_neighbours)
        z = self.cnn(raster)
        w = self.actions(batch.actions.transpose(1, 2))
        return self.decoder.decode(z, w, batch.scalars)
