"""What a model reads: a batch of samples as named tensors (docs/design.md §6).

A :class:`Batch` is what :class:`model.data.StoreDataset` assembles and every single-agent model
takes; a :class:`SceneBatch` is a joint batch, the flat candidate rows of some scenes plus the
scene structure joint models read (:mod:`model.joint`). Both are frozen: a changed batch is a new
one (``dataclasses.replace``), so a caller's batch is never altered behind its back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class Batch:
    """B samples, each in its target's local frame at t0, in metres (N agent rows: the target
    first; H past steps; F future steps; Q map chunks of L vectors).

    >>> batch = starnet.StoreDataset(data / "store" / "val").__getitems__([0, 1, 2])
    >>> len(batch), tuple(batch.tracks.shape), batch.to("cpu").future.dtype
    (3, (3, 32, 3, 25), torch.float32)
    """

    tracks: Tensor  # (B, N, 3, H) float32: x, y, present
    actions: Tensor  # (B, H-1, 2) float32: the target's acceleration m/s^2, steering rad
    map: Tensor  # (B, Q, L, 4 + kinds) float32: xs, ys, xe, ye, one-hot kind
    map_mask: Tensor  # (B, Q, L) bool: a real vector
    agent_mask: Tensor  # (B, N) bool: a real agent row
    scalars: Tensor  # (B, S) float32: pipeline.sampling.tensor_store.SCALARS
    future: Tensor | None = None  # (B, F, 2) float32: the label; None where unknown (an exported model)
    origin: Tensor | None = None  # (B, 3) float64: x0, y0, psi0 of each local frame in the map frame

    def __len__(self) -> int:
        return len(self.tracks)

    def to(self, device: torch.device | str) -> Batch:
        """The same batch on ``device`` (every tensor field moved; a None stays None)."""
        return dataclasses.replace(self, **{f.name: value.to(device) for f in dataclasses.fields(self)
                                            if (value := getattr(self, f.name)) is not None})

    def target_only(self) -> Batch:
        """The batch cut to each target's own past: its track alone and one empty map chunk, so a
        model costs a fraction of a step (``TrainConfig.context_warmup``). Models are invariant to
        padding, so this equals masking every other agent and map vector out."""
        return dataclasses.replace(self, tracks=self.tracks[:, :1], agent_mask=self.agent_mask[:, :1],
                                   map=self.map[:, :1], map_mask=torch.zeros_like(self.map_mask[:, :1]))


@dataclass(frozen=True, kw_only=True)
class SceneBatch(Batch):
    """The R = sum K candidate rows of S joint scenes, flat, with their scene structure.

    >>> batch = starnet.JointStoreDataset(data / "store" / "val").__getitems__([0, 1])
    >>> batch.scenes, len(batch) == int(batch.joint_k.sum()), sorted(set(batch.scene.tolist()))
    (2, True, [0, 1])
    """

    scene: Tensor  # (R,) int64: each row's scene in the batch
    cand: Tensor  # (R,) int64: each row's candidate index in its scene
    context: Tensor  # (R, max K) int64: the row of candidate j in this row's tracks (-1: none)
    joint_k: Tensor  # (S,) int64: each scene's K
    row: Tensor  # (R,) int64: each row's store row

    @property
    def scenes(self) -> int:
        return len(self.joint_k)
