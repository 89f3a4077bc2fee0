"""A torch Dataset over the memory-mapped tensor store (pipeline.sampling.tensor_store).

It opens no Parquet: every field is a slice of a .npy memmap. ``__getitems__`` fetches a whole
batch with one sorted fancy-index per array (what DataLoader calls when the sampler yields
batches), so shuffled batches cost one pass over the pages they touch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from model.batch import Batch, SceneBatch
from pipeline.sampling.layout import decode_map, decode_tracks, metres32
from pipeline.sampling.tensor_store import open_joint, open_store


class StoreDataset(Dataset):
    """Samples of one split's store, decoded to float32 metres.

    A sample's rows beyond its context (its joint-only rows: joint co-candidates chosen with
    knowledge of the future) are padding unless ``joint_rows``; only joint models read them.
    What callers read of either dataset kind is the same (``joint``, ``meta``, ``arrays``,
    ``label_rows``), so no caller asks which kind it holds.
    """

    #: Items are joint scenes (JointStoreDataset), not samples.
    joint = False

    def __init__(self, path: Path | None, joint_rows: bool = False) -> None:
        """The store of ``path`` (``store/<split>`` of a sampled data folder).

        >>> ds = starnet.StoreDataset(data / "store" / "val")
        >>> batch = ds.__getitems__([0, 1, 2])  # what a DataLoader with a batch sampler fetches
        >>> tuple(batch.tracks.shape), tuple(batch.future.shape)
        ((3, 32, 3, 25), (3, 30, 2))
        """
        self.path = None if path is None else Path(path)
        if path is not None:
            self.meta, self.arrays = open_store(path)
            self.kinds = len(self.meta["kinds"])
        self.joint_rows = joint_rows

    @classmethod
    def from_arrays(cls, meta: dict, arrays: dict[str, np.ndarray], joint_rows: bool = False) -> StoreDataset:
        """A Dataset over arrays in memory (pipeline.sampling.tensor_store.in_memory)."""
        ds = cls(None, joint_rows)
        ds.meta, ds.arrays, ds.kinds = meta, arrays, len(meta["kinds"])
        return ds

    def __len__(self) -> int:
        return int(self.meta["count"])

    def __getitem__(self, i: int) -> Batch:
        """Sample ``i`` as a batch of one."""
        return self.__getitems__([i])

    def label_rows(self, indices: np.ndarray) -> np.ndarray:
        """The store rows whose labels the answers for items ``indices`` are scored against."""
        return np.asarray(indices)

    def __getitems__(self, indices: list[int]) -> Batch:
        idx = np.asarray(indices, dtype=np.int64)
        a = {k: v[idx] for k, v in self.arrays.items()}
        tracks = decode_tracks(a, self.joint_rows)
        vectors, vec_valid = decode_map(a, self.kinds)
        return Batch(tracks=torch.from_numpy(tracks), actions=torch.from_numpy(metres32(a, "actions")),
                     map=torch.from_numpy(vectors), map_mask=torch.from_numpy(vec_valid),
                     agent_mask=torch.from_numpy(tracks[:, :, 2].any(axis=-1)),
                     scalars=torch.from_numpy(a["scalars"]), future=torch.from_numpy(metres32(a, "future")),
                     origin=torch.from_numpy(a["origin"]))


class TargetOnlyDataset(StoreDataset):
    """A single-agent dataset whose batches are cut to the target's own past (:meth:`Batch.target_only`).

    Why: while a context warm-up lasts, a StarNet with ``context_residual`` adds exactly 0 for
    its context (the MHA's output projection is still zero), so its BatchNorm refresh and its
    validation give the same answers on target-only batches, as its training steps use, at the
    same fraction of the cost.
    """

    def __init__(self, ds: StoreDataset) -> None:
        super().__init__(None, ds.joint_rows)
        self.path, self.meta, self.arrays, self.kinds = ds.path, ds.meta, ds.arrays, ds.kinds

    def __getitems__(self, indices: list[int]) -> Batch:
        return super().__getitems__(indices).target_only()


def identity_collate(batch: Batch) -> Batch:
    """DataLoader collate for batches that ``__getitems__`` already assembled."""
    return batch


@dataclass(frozen=True)
class SceneRows:
    """The flat candidate rows of some scenes: each scene's K, and per row (R = sum K) its scene
    in the batch, its candidate index, its own store row and its context (R, max K): the row of
    candidate j in this frame's track list (-1: not in it)."""

    k: np.ndarray  # (S,)
    scene: np.ndarray  # (R,)
    cand: np.ndarray  # (R,)
    rows: np.ndarray  # (R,)
    context: np.ndarray  # (R, max K)

    def of(self, rows: Batch) -> SceneBatch:
        """The joint batch of these scenes, whose candidate rows are ``rows`` (model/joint.py)."""
        return SceneBatch(**vars(rows), scene=torch.from_numpy(self.scene), cand=torch.from_numpy(self.cand),
                          context=torch.from_numpy(self.context), joint_k=torch.from_numpy(self.k),
                          row=torch.from_numpy(self.rows))


class JointStoreDataset(Dataset):
    """Joint scenes of one split's store: an item is a scene, a batch (:class:`SceneBatch`) the
    flat list of its candidates' rows (see :mod:`model.joint`)."""

    joint = True

    def __init__(self, path: Path | None) -> None:
        """The joint scenes of ``path`` (a store sampled with ``--joint``).

        >>> scenes = starnet.JointStoreDataset(data / "store" / "val")
        >>> batch = scenes.__getitems__([0, 1])  # the scenes' candidate rows, flat
        >>> int(batch.joint_k.sum()) == len(batch)
        True
        """
        if path is not None:
            self.rows_ds = StoreDataset(path, joint_rows=True)
            self.rows, self.context = open_joint(path)
            self.k = (self.rows >= 0).sum(axis=1)

    @classmethod
    def from_arrays(cls, meta: dict, arrays: dict[str, np.ndarray], joint: tuple[np.ndarray, np.ndarray]
                    ) -> JointStoreDataset:
        """Joint scenes over arrays in memory (pipeline.sampling.tensor_store.in_memory)."""
        ds = cls(None)
        ds.rows_ds = StoreDataset.from_arrays(meta, arrays, joint_rows=True)
        ds.rows, ds.context = joint
        ds.k = (ds.rows >= 0).sum(axis=1)
        return ds

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def meta(self) -> dict:
        return self.rows_ds.meta

    @property
    def arrays(self) -> dict[str, np.ndarray]:
        return self.rows_ds.arrays

    def label_rows(self, indices: np.ndarray) -> np.ndarray:
        """The store rows of the virtual egos of scenes ``indices`` (what a scene's answer is scored on)."""
        return self.rows[indices, 0]

    def __getitem__(self, i: int) -> SceneBatch:
        return self.__getitems__([i])

    def scene_rows(self, indices: list[int]) -> SceneRows:
        """The candidate rows of scenes ``indices``, in scene and then candidate order."""
        idx = np.asarray(indices, dtype=np.int64)
        k = self.k[idx].astype(np.int64)
        scene = np.repeat(np.arange(len(idx)), k)
        cand = np.concatenate([np.arange(n) for n in k])
        return SceneRows(k, scene, cand, self.rows[idx[scene], cand].astype(np.int64),
                         self.context[idx[scene], cand, :int(k.max())].astype(np.int64))

    def __getitems__(self, indices: list[int]) -> SceneBatch:
        layout = self.scene_rows(indices)
        return layout.of(self.rows_ds.__getitems__(layout.rows.tolist()))
