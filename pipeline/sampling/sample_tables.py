"""Single-agent and joint samples of one recording as Arrow tables (docs/design.md §3, §5, §6).

A single-agent sample (target i at t0) holds, in i's local frame: the past of i and up to N-1
neighbours (x, y, present) over H steps, i's past actions (acceleration, steering) from the
inverse bicycle model, the 3 s future of i (the label), the Q nearest map chunks as vectors
[xs, ys, xe, ye] with each chunk's kind and length, and the transform (x0, y0, psi0) back to the
map frame. Its tensors are rounded here, once, into the encoding every later stage reads
(pipeline.sampling.layout).

A joint sample (window, virtual ego) references its K candidates' single-agent samples by id
and carries the K x K index of agent j's row in candidate k's track list. To make that index
always valid without telling single-agent models the future, a target's rows are: the target, its
context (the nearest agents within the radius at t0, nearest first: all a single-agent model
reads, ``num_neighbours``), then the joint-only rows (candidates it shares a joint set with that
are not in its context, ``num_joint_only``). Joint candidates are chosen over the whole window,
future included, so only joint models may read those rows.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pyarrow as pa

from pipeline import kinematics
from pipeline.config import DT, SampleConfig
from pipeline.errors import InputError
from pipeline.frames import rotate, to_local, wrap
from pipeline.infra.partitions import RecordingInfo
from pipeline.maps.vectorize import MapChunks, chunk_distances
from pipeline.sampling.layout import TENSOR_COLUMNS, centimetres, tensor_fields
from pipeline.sampling.windows import Grid, Window, joint_candidates, training_windows


def sample_id(info: RecordingInfo, t0_step: int, track_id: int) -> str:
    return f"{info.dataset}:{info.location}:{info.recording}:{t0_step}:{track_id}"


def joint_id(info: RecordingInfo, t0_step: int, ego: int) -> str:
    return f"{info.dataset}:{info.location}:{info.recording}:{t0_step}:j{ego}"


def _neighbour_lists(grid: Grid, t0: int, tgt: np.ndarray, required: list[set[int]], cfg: SampleConfig
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(T, N) agent indices per target (target, context, joint-only rows; -1 padded) and (T,) the
    size of each context.

    The context is the nearest agents within the radius at t0 (docs/design.md §5). Joint-only rows
    are the target's joint co-candidates outside it, nearest first. When both do not fit in N rows,
    the context gives up its farthest agents, so it stays a nearest-first prefix.
    """
    here = np.flatnonzero(grid.present[:, t0])
    pos = np.stack([grid.x[:, t0], grid.y[:, t0]], axis=-1)
    d = np.linalg.norm(pos[tgt][:, None] - pos[here][None], axis=-1)  # (T, A_t0)
    out = np.full((len(tgt), cfg.max_agents), -1, dtype=np.int64)
    sizes = np.zeros(len(tgt), dtype=np.int64)
    for k, i in enumerate(tgt):
        forced = np.fromiter(required[k], dtype=np.int64, count=len(required[k]))
        forced = forced[np.argsort(np.hypot(*(pos[forced] - pos[i]).T), kind="stable")] if len(forced) else forced
        if len(forced) > cfg.max_agents - 1:
            raise InputError(f"recording window at step {grid.first_step + t0}",
                             f"target {grid.track_id[i]} shares joint sets with {len(forced)} agents, more than "
                             f"max_agents - 1 = {cfg.max_agents - 1}; raise max_agents or lower joint_max_agents")
        order = np.argsort(d[k], kind="stable")
        near = here[order][d[k][order] <= cfg.agent_radius_m]
        near = near[near != i]
        size = min(len(near), cfg.max_agents - 1)
        while True:  # ends: with no context, the joint-only rows are the forced ones, which fit
            extra = forced[~np.isin(forced, near[:size])]
            if size + len(extra) <= cfg.max_agents - 1:
                break
            size -= 1
        row = np.concatenate([[i], near[:size], extra])
        out[k, : len(row)] = row
        sizes[k] = size
    return out, sizes


def build_samples(grid: Grid, chunks: MapChunks, info: RecordingInfo, cfg: SampleConfig,
                  windows: Iterable[Window] | None = None, joint: bool = True
                  ) -> tuple[pa.Table | None, pa.Table | None]:
    """All single-agent samples and joint samples of one recording (None when it has none), of
    its training windows unless other ``windows`` are given (``predict``'s inference windows:
    a future step the grid lacks is stored as 0, and where the future ends the heading and speed
    at its end are 0). Without ``joint``, no joint sets: no joint-only rows, no joint table."""
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    joints: list[dict[str, list]] = []
    for window in training_windows(grid, cfg) if windows is None else windows:
        tgt, t0 = window.targets, window.t0
        t0_step = grid.first_step + t0
        cands = joint_candidates(grid, window.candidate_steps, tgt, cfg) if joint else []
        slot = {a: k for k, a in enumerate(tgt)}
        required: list[set[int]] = [set() for _ in tgt]
        for group in cands:
            for a in group:
                required[slot[a]].update(int(b) for b in group if b != a)
        nbr, context = _neighbour_lists(grid, t0, tgt, required, cfg)
        rows.append((tgt, nbr, np.full(len(tgt), t0), context))
        row_of = {int(a): {int(b): r for r, b in enumerate(nbr[k]) if b >= 0} for k, a in enumerate(tgt)}
        for group in cands:
            ids = [int(grid.track_id[a]) for a in group]
            index = [row_of[int(ctx)][int(agent)] for ctx in group for agent in group]
            joints.append({
                "joint_id": joint_id(info, t0_step, ids[0]), "recording": info.recording, "t0_step": t0_step,
                "virtual_ego": ids[0], "k": len(ids), "candidates": ids,
                "candidate_sample_ids": [sample_id(info, t0_step, t) for t in ids], "context_index": index,
            })
    if not rows:
        return None, None
    tgt_all = np.concatenate([r[0] for r in rows])
    nbr_all = np.concatenate([r[1] for r in rows])
    t0_all = np.concatenate([r[2] for r in rows])
    context_all = np.concatenate([r[3] for r in rows])
    where = f"recording {info.dataset}:{info.location}:{info.recording}"
    parts = [_tensors(grid, chunks, tgt_all[b:b + BATCH], nbr_all[b:b + BATCH], t0_all[b:b + BATCH], cfg, where)
             for b in range(0, len(tgt_all), BATCH)]
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    t0s = t0_all + grid.first_step
    ids = [sample_id(info, int(t), int(tid)) for t, tid in zip(t0s, cat["track_id"], strict=True)]
    n_rows = len(ids)
    columns = {
        "sample_id": ids, "recording": [info.recording] * n_rows, "t0_step": t0s, "track_id": cat["track_id"],
        "agent_class": cat["agent_class"].tolist(), "length": cat["length"], "width": cat["width"], "v0": cat["v0"],
        "x0": cat["x0"], "y0": cat["y0"], "psi0": cat["psi0"],
        "vx0_local": cat["vel"][:, 0], "vy0_local": cat["vel"][:, 1],
        "past_psi_start": cat["past_psi_start"], "past_v_start": cat["past_v_start"],
        "heading_end_local": cat["heading_end"], "speed_end": cat["speed_end"],
        "num_neighbours": context_all, "num_joint_only": cat["rows"] - 1 - context_all,
        "num_polylines": cat["num_polylines"], "neighbour_ids": cat["neighbour_ids"],
        **{name: cat[name] for name in TENSOR_COLUMNS},
    }
    schema = sample_schema(cfg)
    table = pa.table([_column(columns[f.name], f.type) for f in schema], schema=schema)
    joint = pa.Table.from_pylist(joints, schema=JOINT_SCHEMA) if joints else None
    return table, joint


def sample_schema(cfg: SampleConfig) -> pa.Schema:
    """The ``samples`` table: one row per (target, t0), in the target's local frame at t0. The
    tensor columns (pipeline.sampling.layout.LAYOUT: tracks_xy, tracks_mask, actions, future,
    map_xy, map_kind, map_len) are flat fixed-size lists of their stored dtype."""
    f32 = pa.float32()
    return pa.schema([
        ("sample_id", pa.string()), ("recording", pa.string()), ("t0_step", pa.int32()), ("track_id", pa.int64()),
        ("agent_class", pa.string()), ("length", f32), ("width", f32),
        ("v0", f32),  # speed at t0, m/s
        ("x0", pa.float64()), ("y0", pa.float64()), ("psi0", pa.float64()),  # the local frame in the map frame
        ("vx0_local", f32), ("vy0_local", f32),  # velocity at t0 in the local frame
        ("past_psi_start", f32), ("past_v_start", f32),  # heading and speed at the first past step
        ("heading_end_local", f32), ("speed_end", f32),  # at the last future step
        ("num_neighbours", pa.int16()),  # the context: rows 1..num_neighbours of tracks
        ("num_joint_only", pa.int16()),  # joint co-candidates outside the context, after it
        ("num_polylines", pa.int16()),  # valid map chunks
        ("neighbour_ids", pa.list_(pa.int64(), cfg.max_agents)),  # (N,) track id of each row, -1: padding
        *tensor_fields(cfg),
    ])


def _column(values: object, kind: pa.DataType) -> pa.Array:
    """``values`` (a list, or an array of one row per sample) as a column of type ``kind``."""
    if isinstance(kind, pa.FixedSizeListType):
        flat = np.asarray(values, dtype=kind.value_type.to_pandas_dtype()).reshape(-1)
        return pa.FixedSizeListArray.from_arrays(pa.array(flat, kind.value_type), kind.list_size)
    return pa.array(values, kind)


JOINT_SCHEMA = pa.schema([
    ("joint_id", pa.string()), ("recording", pa.string()), ("t0_step", pa.int32()), ("virtual_ego", pa.int64()),
    ("k", pa.int8()), ("candidates", pa.list_(pa.int64())), ("candidate_sample_ids", pa.list_(pa.string())),
    ("context_index", pa.list_(pa.int16())),
])


#: Targets whose tensors are computed together (bounds the memory of the map distances).
BATCH = 512


def _tensors(grid: Grid, chunks: MapChunks, tgt: np.ndarray, nbr: np.ndarray, t0: np.ndarray, cfg: SampleConfig,
             where: str) -> dict[str, np.ndarray]:
    """Columns of targets ``tgt`` (T,) at grid steps ``t0`` (T,) with neighbour lists ``nbr`` (T, N),
    the tensors as stored (``where`` names the recording in errors)."""
    h, f = cfg.history, cfg.future
    origin = np.stack([grid.x[tgt, t0], grid.y[tgt, t0]], axis=-1)
    psi0 = grid.heading[tgt, t0]
    past = (t0[:, None] + np.arange(-h + 1, 1)[None, :])[:, None, :]  # (T, 1, H)
    safe = np.where(nbr >= 0, nbr, 0)[..., None]  # (T, N, 1)
    present = grid.present[safe, past] & (nbr >= 0)[..., None]  # (T, N, H)
    xy = np.stack([grid.x[safe, past], grid.y[safe, past]], axis=-1)  # (T, N, H, 2)
    local = np.where(present[..., None], to_local(xy, origin, psi0), 0.0)  # (T, N, H, 2)

    own = local[:, 0]  # (T, H, 2) the target's past, always present
    lr = grid.length[tgt] / 2
    psi_start = wrap(grid.heading[tgt, t0 - h + 1] - psi0)
    speed, steer = kinematics.inverse(own, psi_start, lr)
    v_now = np.hypot(grid.vx[tgt, t0], grid.vy[tgt, t0])
    accel = np.diff(np.concatenate([speed, v_now[:, None]], axis=1), axis=1) / DT
    actions = np.stack([accel, steer], axis=-1)

    fut_idx = t0[:, None] + np.arange(1, f + 1)[None, :]
    fut = to_local(np.stack([grid.x[tgt[:, None], fut_idx], grid.y[tgt[:, None], fut_idx]], axis=-1), origin, psi0)
    fut = np.where(grid.present[tgt[:, None], fut_idx][..., None], fut, 0.0)  # an inference window's missing future
    vel = rotate(np.stack([grid.vx[tgt, t0], grid.vy[tgt, t0]], axis=-1)[:, None], psi0)[:, 0]
    end = t0 + f
    at_end = grid.present[tgt, end]

    map_xy, map_kind, map_len, n_poly = _map_tensors(chunks, origin, psi0, cfg)
    return {
        "track_id": grid.track_id[tgt], "agent_class": grid.agent_class[tgt],
        "length": grid.length[tgt], "width": grid.width[tgt], "v0": v_now,
        "x0": origin[:, 0], "y0": origin[:, 1], "psi0": psi0, "vel": vel,
        "past_psi_start": psi_start, "past_v_start": speed[:, 0],
        "heading_end": np.where(at_end, wrap(grid.heading[tgt, end] - psi0), 0.0),
        "speed_end": np.where(at_end, np.hypot(grid.vx[tgt, end], grid.vy[tgt, end]), 0.0),
        "rows": (nbr >= 0).sum(axis=1), "num_polylines": n_poly,
        "neighbour_ids": np.where(nbr >= 0, grid.track_id[safe[..., 0]], -1),
        "tracks_xy": centimetres(local, cfg, where), "tracks_mask": present.astype(np.uint8),
        "actions": actions.astype(np.float16), "future": centimetres(fut, cfg, where),
        "map_xy": centimetres(map_xy, cfg, where), "map_kind": map_kind, "map_len": map_len,
    }


def _map_tensors(chunks: MapChunks, origin: np.ndarray, psi0: np.ndarray, cfg: SampleConfig
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Q nearest chunks within the radius: (T, Q, L, 4) local vectors xs, ys, xe, ye (padding
    0), (T, Q) int8 kind (index into KINDS; -1: padding), (T, Q) uint8 valid vectors, and (T,)
    how many chunks are within the radius."""
    t, q, l_ = len(origin), cfg.max_chunks, cfg.chunk_vectors
    xy = np.zeros((t, q, l_, 4))
    kind = np.full((t, q), -1, dtype=np.int8)
    length = np.zeros((t, q), dtype=np.uint8)
    if not len(chunks):
        return xy, kind, length, np.zeros(t, dtype=np.int64)
    d = chunk_distances(chunks, origin)  # (T, C)
    d = np.where(d <= cfg.map_radius_m, d, np.inf)
    k = min(q, d.shape[1])
    nearest = np.argsort(d, axis=1, kind="stable")[:, :k]
    valid = np.isfinite(np.take_along_axis(d, nearest, axis=1))  # (T, k)
    vec = chunks.vectors[nearest]  # (T, k, L, 4)
    pts = to_local(vec.reshape(t, -1, 2), origin, psi0).reshape(t, k, l_, 4)
    vec_valid = (np.arange(l_)[None, None] < chunks.length[nearest][..., None]) & valid[..., None]
    xy[:, :k] = np.where(vec_valid[..., None], pts, 0.0)
    kind[:, :k] = np.where(vec_valid[..., 0], chunks.kind[nearest], -1)
    length[:, :k] = vec_valid.sum(axis=-1)
    return xy, kind, length, valid.sum(axis=1)
