"""Augmentation in the local frame (``TrainConfig.rotate_deg``; not in the paper): each training
sample turned by a small random angle about its target, with everything it holds in its frame
(docs/design.md §8).

A rotated sample is the same scene seen from a frame turned by -angle: the past of every agent,
the map vectors, the future and the local velocity and headings turn together, and the target's
kinematic start heading becomes the angle (``Batch.heading``), so its actions (acceleration and
steering, frame-free) are what they were and its loss is the unturned sample's for the same actions.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from model.batch import Batch
from model.config import TrainConfig
from pipeline.sampling.layout import SCALAR_INDEX

_VELOCITY = [SCALAR_INDEX["vx0_local"], SCALAR_INDEX["vy0_local"]]
_HEADINGS = [SCALAR_INDEX["past_psi_start"], SCALAR_INDEX["heading_end_local"]]
_MAP_POINTS = ((0, 1), (2, 3))  # (x, y) of each map vector's start and end


def _turn(x: torch.Tensor, y: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return cos * x - sin * y, sin * x + cos * y


def rotate(batch: Batch, angle: torch.Tensor) -> Batch:
    """``batch`` with sample b turned by ``angle[b]`` (B,) radians, counter-clockwise about its
    target's position at t0 (the frame's origin); padding stays 0."""
    b = len(batch)
    cos, sin = torch.cos(angle), torch.sin(angle)

    def turn(xy: torch.Tensor, ix: int, iy: int, dim: int) -> torch.Tensor:
        """xy with its components ix, iy along ``dim`` turned (sample b by angle b)."""
        shape = [b] + [1] * (xy.dim() - 2)
        c, s = cos.view(shape).to(xy.dtype), sin.view(shape).to(xy.dtype)
        out = xy.clone()
        x, y = _turn(xy.select(dim, ix), xy.select(dim, iy), c, s)
        out.select(dim, ix).copy_(x)
        out.select(dim, iy).copy_(y)
        return out

    tracks = turn(batch.tracks, 0, 1, 2)
    vectors = batch.map
    for ix, iy in _MAP_POINTS:
        vectors = turn(vectors, ix, iy, 3)
    scalars = batch.scalars.clone()
    vx, vy = _turn(scalars[:, _VELOCITY[0]], scalars[:, _VELOCITY[1]], cos, sin)
    scalars[:, _VELOCITY[0]], scalars[:, _VELOCITY[1]] = vx, vy
    scalars[:, _HEADINGS] += angle[:, None].to(scalars.dtype)
    future = None if batch.future is None else turn(batch.future, 0, 1, 2)
    heading = angle.to(torch.float32) if batch.heading is None else batch.heading + angle
    return dataclasses.replace(batch, tracks=tracks, map=vectors, scalars=scalars, future=future, heading=heading)


class Augment:
    """The training batches' augmentation of one run: off unless a lever asks for it; its random
    draws are the run's seed's and the epoch's, so a resumed epoch draws what it drew before."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.generator = torch.Generator()

    @property
    def active(self) -> bool:
        return self.cfg.rotate_deg > 0

    def start_epoch(self, epoch: int) -> None:
        self.generator.manual_seed(self.cfg.seed * 1_000_003 + epoch)

    def __call__(self, batch: Batch) -> Batch:
        if not self.active:
            return batch
        half = math.radians(self.cfg.rotate_deg)
        angle = (2 * torch.rand(len(batch), generator=self.generator) - 1) * half
        return rotate(batch, angle.to(batch.tracks.device))
