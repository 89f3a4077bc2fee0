"""A sample's layout, declared once (docs/design.md §6): each array of a sample with its dims, its
stored dtype and its factor to the model's units, beside its encoders and decoders.

One encoding from end to end: ``sample`` rounds a sample's float64 tensors once, into what is
stored (positions as int16 centimetres, presence as uint8, actions as float16, each map chunk's
kind and length), the shards hold those values as fixed-size lists, the tensor store copies them
into memory-mappable .npy files and ``predict`` into memory, and the decoders here give them back
in float32 metres, map kinds one-hot: what the model (model.batch.Batch) and the pictures read.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import prod

import numpy as np
import pyarrow as pa

from pipeline.config import SampleConfig
from pipeline.errors import InputError

SCALARS = ("v0", "vx0_local", "vy0_local", "length", "width", "past_psi_start", "past_v_start",
           "heading_end_local", "speed_end")
#: Column of each scalar in the ``scalars`` array.
SCALAR_INDEX = {name: i for i, name in enumerate(SCALARS)}
#: Stored centimetres -> metres.
CENTIMETRE = 0.01
#: The dtype of every coordinate array: int16 centimetres, int32 when the map radius allows
#: coordinates beyond 327 m.
XY = "xy"


@dataclass(frozen=True)
class StoreArray:
    """One array of a sample: the dims of its slice (names of SampleConfig sizes, or numbers), its
    stored dtype (``XY``: the coordinate dtype), the factor that turns stored values into the
    model's units (1: stored as they are), and ``columns``: the samples table's columns it is
    gathered from (none: it is a tensor column of the table itself, of the same name)."""

    dims: tuple[str | int, ...]
    dtype: str
    scale: float = 1.0
    columns: tuple[str, ...] = ()

    def shape(self, count: int, sizes: dict[str, int]) -> tuple[int, ...]:
        return (count, *(sizes[d] if isinstance(d, str) else d for d in self.dims))

    def numpy_dtype(self, cfg: SampleConfig) -> np.dtype:
        return xy_dtype(cfg) if self.dtype == XY else np.dtype(self.dtype)


#: A sample's arrays; in the store each is ``store/<split>/<name>.npy`` of shape (S, *dims). N
#: agents (the target first, then its context, then joint-only rows), H past steps, F future
#: steps, Q map chunks of L vectors.
LAYOUT = {
    "tracks_xy": StoreArray(("N", "H", 2), XY, CENTIMETRE),  # local x, y of every row's past; absent: 0
    "tracks_mask": StoreArray(("N", "H"), "uint8"),  # 1: present at that step
    # target + context (1 + num_neighbours): the rows a single-agent model reads
    "context_rows": StoreArray((), "uint8", columns=("num_neighbours",)),
    "actions": StoreArray(("H-1", 2), "float16"),  # the target's acceleration m/s^2, steering rad
    "future": StoreArray(("F", 2), XY, CENTIMETRE),  # the label
    "map_xy": StoreArray(("Q", "L", 4), XY, CENTIMETRE),  # xs, ys, xe, ye; padding 0
    "map_kind": StoreArray(("Q",), "int8"),  # index into KINDS; -1: padding chunk
    "map_len": StoreArray(("Q",), "uint8"),  # valid vectors of each chunk
    "scalars": StoreArray(("scalars",), "float32", columns=SCALARS),
    "origin": StoreArray((3,), "float64", columns=("x0", "y0", "psi0")),  # the local frame in the map frame
}
ARRAYS = tuple(LAYOUT)
#: The arrays the samples table holds as tensor columns of their own.
TENSOR_COLUMNS = tuple(name for name, spec in LAYOUT.items() if not spec.columns)


def dim_sizes(cfg: SampleConfig) -> dict[str, int]:
    """The size of each named dim of LAYOUT under a sampling config."""
    return {"N": cfg.max_agents, "H": cfg.history, "H-1": cfg.history - 1, "F": cfg.future, "Q": cfg.max_chunks,
            "L": cfg.chunk_vectors, "scalars": len(SCALARS)}


def xy_dtype(cfg: SampleConfig) -> np.dtype:
    return np.dtype(np.int16) if cfg.map_radius_m <= 250.0 else np.dtype(np.int32)


def tensor_fields(cfg: SampleConfig) -> list[pa.Field]:
    """The samples table's tensor columns: each a flat fixed-size list of its stored dtype."""
    sizes = dim_sizes(cfg)
    return [pa.field(name, pa.list_(pa.from_numpy_dtype(LAYOUT[name].numpy_dtype(cfg)),
                                    prod(LAYOUT[name].shape(1, sizes)[1:])))
            for name in TENSOR_COLUMNS]


# Encoders: float64 values as stored.

def centimetres(metres: np.ndarray, cfg: SampleConfig, where: str) -> np.ndarray:
    """Positions in metres as the stored coordinates, refused in one line beyond the dtype's range."""
    dtype = xy_dtype(cfg)
    cm = np.rint(np.asarray(metres, dtype=np.float64) * 100.0)
    limit = np.iinfo(dtype).max
    if np.abs(cm).max(initial=0) > limit:
        raise InputError(where, f"coordinate beyond {limit / 100:.0f} m does not fit the store's {dtype}")
    return cm.astype(dtype)


def table_arrays(table: pa.Table | pa.RecordBatch, cfg: SampleConfig) -> dict[str, np.ndarray]:
    """Every LAYOUT array of some rows of the samples table: its tensor columns reshaped (they
    are stored as they are), and the arrays gathered from its columns."""
    m, sizes = table.num_rows, dim_sizes(cfg)

    def values(name: str) -> np.ndarray:  # flatten, unlike .values, honours a sliced batch's offset
        column = table.column(name)
        column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
        return column.flatten().to_numpy(zero_copy_only=False)

    out = {name: values(name).reshape(LAYOUT[name].shape(m, sizes)) for name in TENSOR_COLUMNS}
    out["context_rows"] = (table.column("num_neighbours").to_numpy() + 1).astype(np.uint8)
    for name in ("scalars", "origin"):
        spec = LAYOUT[name]
        out[name] = np.stack([table.column(c).to_numpy() for c in spec.columns], axis=-1).astype(spec.dtype)
    return out


def row_arrays(row: dict, cfg: SampleConfig) -> dict[str, np.ndarray]:
    """The tensor arrays of one samples-table row (a dict, as polars' ``row(named=True)`` gives
    it), each with a leading batch dim of 1."""
    sizes = dim_sizes(cfg)
    return {name: np.asarray(row[name], dtype=LAYOUT[name].numpy_dtype(cfg)).reshape(LAYOUT[name].shape(1, sizes))
            for name in TENSOR_COLUMNS}


# Decoders: stored values in the model's units.

def decoded(arrays: dict[str, np.ndarray], name: str, rows: np.ndarray | None = None) -> np.ndarray:
    """Array ``name`` (its ``rows``; default all) in the model's units, float64."""
    raw = arrays[name] if rows is None else arrays[name][rows]
    return np.asarray(raw, dtype=np.float64) * LAYOUT[name].scale


def metres32(arrays: dict[str, np.ndarray], name: str) -> np.ndarray:
    """Array ``name`` in the model's units as float32 (the batch dtype)."""
    return arrays[name].astype(np.float32) * np.float32(LAYOUT[name].scale)


def scalar(arrays: dict[str, np.ndarray], name: str, rows: np.ndarray | None = None) -> np.ndarray:
    """One of SCALARS (``rows``; default all), float64."""
    column = arrays["scalars"][:, SCALAR_INDEX[name]]
    return np.asarray(column if rows is None else column[rows], dtype=np.float64)


def decode_tracks(arrays: dict[str, np.ndarray], joint_rows: bool) -> np.ndarray:
    """(B, N, 3, H) float32: x, y, present of every row; rows past the context are padding unless
    ``joint_rows`` (joint-only rows are chosen knowing the future: joint models alone read them)."""
    xy = arrays["tracks_xy"]
    b, n, h, _ = xy.shape
    tracks = np.empty((b, n, 3, h), dtype=np.float32)
    np.multiply(xy.transpose(0, 1, 3, 2), np.float32(LAYOUT["tracks_xy"].scale), out=tracks[:, :, :2])
    tracks[:, :, 2] = arrays["tracks_mask"]
    if not joint_rows:
        tracks[np.arange(n)[None, :] >= arrays["context_rows"][:, None].astype(np.int64)] = 0.0
    return tracks


def decode_map(arrays: dict[str, np.ndarray], kinds: int) -> tuple[np.ndarray, np.ndarray]:
    """((B, Q, L, 4 + kinds) float32 map vectors xs, ys, xe, ye, one-hot kind; (B, Q, L) bool: a
    real vector). Padding is stored as zeros, so it decodes to zeros."""
    xy = arrays["map_xy"]
    valid = np.arange(xy.shape[2])[None, None, :] < arrays["map_len"][..., None]
    vectors = np.empty((*xy.shape[:3], 4 + kinds), dtype=np.float32)
    np.multiply(xy, np.float32(LAYOUT["map_xy"].scale), out=vectors[..., :4])
    for k in range(kinds):
        vectors[..., 4 + k] = valid & (arrays["map_kind"] == k)[..., None]
    return vectors, valid
