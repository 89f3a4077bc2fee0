"""Map polylines -> fixed-length vectors cut into chunks (docs/design.md §3), once per location.

Each polyline is resampled into vectors of (about) ``vector_length_m`` that cover it exactly, and
cut into chunks of at most ``chunk_vectors`` vectors; a vector is [x_start, y_start, x_end,
y_end] plus a one-hot of its polyline's kind. Chunks keep their kind, so the one-hot is per chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import cumulative_length, resample_count

#: Polyline kinds in one-hot order.
KINDS = ("road_boundary", "centerline")


@dataclass(frozen=True)
class MapChunks:
    """All chunks of one location in the map frame."""

    vectors: np.ndarray  # (C, L, 4) float64, zero beyond each chunk's length
    length: np.ndarray  # (C,) vectors in each chunk (1..L)
    kind: np.ndarray  # (C,) index into KINDS
    polyline_id: np.ndarray  # (C,) source polyline

    def __len__(self) -> int:
        return len(self.length)


def vectorize(polylines: list[np.ndarray], kinds: list[int], ids: list[int], vector_length: float,
              chunk_vectors: int) -> MapChunks:
    vecs, lens, kind_out, id_out = [], [], [], []
    for xy, kind, pid in zip(polylines, kinds, ids, strict=True):
        if len(xy) < 2:
            continue
        total = cumulative_length(xy)[-1]
        if total <= 1e-6:
            continue
        n = max(1, round(total / vector_length))
        pts = resample_count(xy, n + 1)
        seg = np.concatenate([pts[:-1], pts[1:]], axis=1)  # (n, 4)
        for start in range(0, n, chunk_vectors):
            part = seg[start:start + chunk_vectors]
            block = np.zeros((chunk_vectors, 4))
            block[: len(part)] = part
            vecs.append(block)
            lens.append(len(part))
            kind_out.append(kind)
            id_out.append(pid)
    if not vecs:
        return MapChunks(np.zeros((0, chunk_vectors, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64),
                         np.zeros(0, np.int64))
    return MapChunks(np.stack(vecs), np.array(lens), np.array(kind_out), np.array(id_out))


def chunk_distances(chunks: MapChunks, points: np.ndarray) -> np.ndarray:
    """(P, C): distance from each point to the nearest vector (segment) of each chunk (float32:
    ranking chunks needs no more)."""
    a = chunks.vectors[None, :, :, 0:2].astype(np.float32)
    b = chunks.vectors[None, :, :, 2:4].astype(np.float32)
    p = points[:, None, None, :].astype(np.float32)
    ab = b - a
    denom = np.maximum((ab**2).sum(-1), 1e-12)
    t = np.clip(((p - a) * ab).sum(-1) / denom, 0.0, 1.0)
    d = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)  # (P, C, L)
    valid = np.arange(chunks.vectors.shape[1])[None, None, :] < chunks.length[None, :, None]
    return np.where(valid, d, np.inf).min(axis=-1)
