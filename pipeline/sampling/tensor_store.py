"""The training tensor store: uncompressed, memory-mapped .npy arrays derived from sample shards.

Why not train from Parquet: it decodes whole row groups, so random access is orders of magnitude
slower. Here a shuffled batch is one fancy-index per array. Positions are stored as int16
centimetres (at most 5 mm rounding error; int32 when the map radius allows coordinates beyond
327 m), presence as uint8, actions as float16, map kinds and lengths per chunk, about 9.5 KB per
default sample instead of 25 KB of float32. ``meta.json`` carries the fingerprint of the shards
it was built from, so a stale store is detected and rebuilt.

Layout of ``store/<split>/``: one .npy per entry of ``pipeline.sampling.layout.LAYOUT`` (each
array as the shards hold it, copied, not re-encoded; the decoders beside LAYOUT read them back in
the model's units), index.parquet
(ids; not read while training), meta.json. With joint samples (``starnet sample --joint``) also joint_rows
(J, K_max) (the store row of each candidate's own sample, -1: padding), joint_context
(J, K_max, K_max) (row of candidate j in candidate k's track list, -1: padding) and
joint_index.parquet (joint_id, k): a joint scene is then K rows of the single-agent arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.config import DT, SampleConfig
from pipeline.errors import InputError
from pipeline.infra.partitions import Partition, find
from pipeline.infra.store import OutputFile
from pipeline.maps.vectorize import KINDS
from pipeline.sampling.layout import ARRAYS, LAYOUT, SCALARS, dim_sizes, table_arrays

INDEX_COLUMNS = ("sample_id", "recording", "track_id", "t0_step", "agent_class", "num_neighbours", "num_joint_only",
                 "num_polylines")
#: The store's format; a store of another version is refused (and rebuilt by ``sample``).
STORE_VERSION = 3


def shard_paths(data: Path, split: str, table: str = "samples") -> list[Path]:
    return find(data, table, split=split)


def _all_shards(data: Path, split: str) -> list[Path]:
    return shard_paths(data, split) + shard_paths(data, split, "joint_samples")


def _listing(paths: list[Path], root: Path) -> str:
    """Each shard's path (relative to the data folder), size and modification time."""
    stats = [(p, p.stat()) for p in paths]
    return "".join(f"{p.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};" for p, st in stats)


def shards_fingerprint(paths: list[Path], root: Path, cfg: SampleConfig) -> str:
    """What a store is current against: its shards and the sampling config (sample rebuilds on change)."""
    return hashlib.sha256(f"{STORE_VERSION}:{cfg}{_listing(paths, root)}".encode()).hexdigest()[:20]


def shards_state(data: Path, split: str) -> str:
    """The split's shards alone, which a reader can check without the sampling config."""
    return hashlib.sha256(_listing(_all_shards(data, split), data).encode()).hexdigest()[:20]


def store_dir(data: Path, split: str) -> Path:
    return Path(data) / "store" / split


def is_current(data: Path, split: str, cfg: SampleConfig) -> bool:
    meta = store_dir(data, split) / "meta.json"
    if not meta.is_file():
        return False
    fp = shards_fingerprint(_all_shards(data, split), data, cfg)
    return json.loads(meta.read_text()).get("fingerprint") == fp


def _meta(count: int, cfg: SampleConfig) -> dict:
    """What a reader needs of a store's meta.json besides its provenance."""
    return {"count": count, "version": STORE_VERSION, "scalars": list(SCALARS), "kinds": list(KINDS),
            "centimetres": True,
            "config": {k: getattr(cfg, k) for k in ("history", "future", "max_agents", "max_chunks", "chunk_vectors")}}


def in_memory(samples: pa.Table, joint: pa.Table | None, cfg: SampleConfig
              ) -> tuple[dict, dict[str, np.ndarray], tuple[np.ndarray, np.ndarray] | None]:
    """(meta, arrays, joint arrays or None) of one samples table (and its joint table) as
    :func:`build_store` stores them, in memory: what ``predict`` reads windows it cut on the fly
    through (the same arrays and the same Dataset as training)."""
    meta = _meta(samples.num_rows, cfg)
    arrays = table_arrays(samples, cfg)
    if joint is None:
        return meta, arrays, None
    return meta, arrays, _joint_arrays(joint, samples.column("sample_id").to_pylist(), cfg.joint_max_agents)


class _ArrayFiles:
    """The LAYOUT arrays of a store being built, as .npy files written front to back: each batch's
    rows are appended, so memory holds one batch whatever the store's size (a memory map of the
    files would keep every written page resident until the end, and turn a full disk into a
    SIGBUS)."""

    def __init__(self, folder: Path, total: int, cfg: SampleConfig) -> None:
        self.sizes = dim_sizes(cfg)
        self.dtypes = {k: spec.numpy_dtype(cfg) for k, spec in LAYOUT.items()}
        self.files = {k: OutputFile(folder / f"{k}.npy") for k in LAYOUT}
        for k, spec in LAYOUT.items():
            header = {"descr": np.lib.format.dtype_to_descr(self.dtypes[k]), "fortran_order": False,
                      "shape": spec.shape(total, self.sizes)}
            np.lib.format.write_array_header_1_0(self.files[k], header)

    def append(self, rows: dict[str, np.ndarray]) -> None:
        for k, fh in self.files.items():
            fh.write(np.ascontiguousarray(rows[k], dtype=self.dtypes[k]).tobytes())

    def __enter__(self) -> _ArrayFiles:
        return self

    def __exit__(self, *exc: object) -> None:
        for fh in self.files.values():
            fh.close()


def build_store(data: Path, split: str, cfg: SampleConfig) -> int:
    """(Re)build the store of one split unless current; returns its number of samples. The
    shards are read one recording at a time and every output is written front to back, so
    memory holds one recording's joint sets and one batch of samples, whatever the split's size."""
    data = Path(data)
    paths = shard_paths(data, split)
    fp = shards_fingerprint(_all_shards(data, split), data, cfg)
    target = store_dir(data, split)
    if is_current(data, split, cfg):
        return int(json.loads((target / "meta.json").read_text())["count"])
    total = int(sum(pq.ParquetFile(p).metadata.num_rows for p in paths))
    joint_paths = {_recording_key(p, data): p for p in shard_paths(data, split, "joint_samples")}
    joints = int(sum(pq.ParquetFile(p).metadata.num_rows for p in joint_paths.values()))
    tmp = target.with_name(f".tmp-{os.getpid()}-{split}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        with _ArrayFiles(tmp, total, cfg) as files, _JointFiles(tmp, joints, cfg) as joint_files:
            index = _TableFile(tmp / "index.parquet")
            at = 0
            for path in paths:
                part = Partition.of(path, data)
                for batch in pq.ParquetFile(path).iter_batches(batch_size=STORE_BATCH):
                    files.append(table_arrays(batch, cfg))
                shard = pq.read_table(path, columns=list(INDEX_COLUMNS))
                m = shard.num_rows
                index.write(shard.append_column("location", pa.array([part.location] * m)).append_column(
                    "dataset", pa.array([part.dataset] * m)))
                ids = shard.column("sample_id").to_pylist()
                joint = joint_paths.pop(_recording_key(path, data), None)
                if joint is not None:  # a recording's joint sets name only its own samples
                    joint_files.append(pq.read_table(joint, columns=list(JOINT_COLUMNS)), ids, at)
                at += len(ids)
            index.close()
            if joint_paths:  # joint sets of a recording that has no samples here
                stray = next(iter(joint_paths.values()))
                raise InputError(stray, "joint samples of a recording without samples in this split; rerun "
                                        "'starnet sample --joint'")
        (tmp / "meta.json").write_text(json.dumps({
            "fingerprint": fp, "shards": shards_state(data, split), "joint_count": joints, **_meta(total, cfg)},
            indent=1))
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return total


#: Samples encoded at a time: about 40 kB each while they are encoded.
STORE_BATCH = 1024
#: The joint shards' columns the store reads, and the files it writes of them.
JOINT_COLUMNS = ("joint_id", "k", "candidate_sample_ids", "context_index")
JOINT_FILES = ("joint_rows.npy", "joint_context.npy", "joint_index.parquet")


def _recording_key(path: Path, data: Path) -> tuple[str, ...]:
    """A shard's partition (less its table) and name: a recording's samples and joint samples share it."""
    return Path(path).relative_to(data).parts[1:]


class _TableFile:
    """A Parquet file written one table at a time (opened at the first)."""

    def __init__(self, path: Path) -> None:
        self.path, self.writer = path, None

    def write(self, table: pa.Table) -> None:
        if self.writer is None:
            self.writer = pq.ParquetWriter(self.path, table.schema)
        self.writer.write_table(table)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class _JointFiles:
    """joint_rows (J, K_max) int32, joint_context (J, K_max, K_max) int16 and joint_index.parquet
    (joint_id, k), appended one recording's joint shard at a time (none: nothing is written)."""

    def __init__(self, folder: Path, count: int, cfg: SampleConfig) -> None:
        self.k_max, self.count = cfg.joint_max_agents, count
        self.rows = self.context = None
        self.index = _TableFile(folder / "joint_index.parquet")
        if count:
            self.rows, self.context = OutputFile(folder / JOINT_FILES[0]), OutputFile(folder / JOINT_FILES[1])
            for fh, dtype, shape in ((self.rows, np.int32, (count, self.k_max)),
                                     (self.context, np.int16, (count, self.k_max, self.k_max))):
                np.lib.format.write_array_header_1_0(fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                                          "fortran_order": False, "shape": shape})

    def append(self, table: pa.Table, sample_ids: list[str], first_row: int) -> None:
        """One recording's joint sets, whose candidates are ``sample_ids`` at store rows from ``first_row``."""
        rows, context = _joint_arrays(table, sample_ids, self.k_max, first_row)
        self.rows.write(rows.tobytes())
        self.context.write(context.tobytes())
        self.index.write(table.select(["joint_id", "k"]))

    def __enter__(self) -> _JointFiles:
        return self

    def __exit__(self, *exc: object) -> None:
        for fh in (self.rows, self.context):
            if fh is not None:
                fh.close()
        self.index.close()


def _joint_arrays(table: pa.Table, sample_ids: list[str], k_max: int, first_row: int = 0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(joint_rows (J, K_max), joint_context (J, K_max, K_max)) of a joint table whose candidates'
    samples are ``sample_ids``, at store rows ``first_row`` on."""
    j = table.num_rows
    row_of = {sid: first_row + r for r, sid in enumerate(sample_ids)}
    rows = np.full((j, k_max), -1, dtype=np.int32)
    context = np.full((j, k_max, k_max), -1, dtype=np.int16)
    columns = (table.column(c).to_pylist() for c in JOINT_COLUMNS)
    for n, (jid, k, sids, ctx) in enumerate(zip(*columns, strict=True)):
        missing = [s for s in sids if s not in row_of]
        if missing or k > k_max:
            problem = f"candidate sample {missing[0]} is not in the split's samples" if missing else \
                f"K = {k} exceeds joint_max_agents = {k_max}"
            raise InputError(f"joint sample {jid}", problem)
        rows[n, :k] = [row_of[s] for s in sids]
        context[n, :k, :k] = np.asarray(ctx, dtype=np.int16).reshape(k, k)
    return rows, context


def open_joint(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(joint_rows (J, K_max), joint_context (J, K_max, K_max)) of a store built with joint samples."""
    path = Path(path)
    if not (path / "joint_rows.npy").is_file():
        raise InputError(path, "this store has no joint samples (run 'starnet sample --joint')")
    return np.load(path / "joint_rows.npy"), np.load(path / "joint_context.npy")


#: Why a sampled folder can have no samples at all.
NO_WINDOW = (f"a sample needs a vehicle on every step of a {SampleConfig().window}-step window, "
             f"{SampleConfig().window * DT:g} s; every recording here is shorter or has none")


def open_store(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, memory-mapped arrays) of a built store folder."""
    path = Path(path)
    meta_file = path / "meta.json"
    if not meta_file.is_file():
        others = sorted(p.parent.name for p in path.parent.glob("*/meta.json")) if path.parent.is_dir() else []
        if others:  # sampled, but no recording fell into this split
            raise InputError(path, f"no {path.name} split in this data (its stores: {', '.join(others)}); "
                                   f"evaluate with --split {others[0]}, or stage recordings into {path.name}")
        if (path.parent.parent / "_samples_manifest.json").is_file():  # sampled, and no window anywhere
            raise InputError(path, f"no tensor store: 'starnet sample' found no sample in this data ({NO_WINDOW})")
        raise InputError(path, "no tensor store here (run 'starnet sample')")
    meta = json.loads(meta_file.read_text())
    if meta.get("version") != STORE_VERSION:
        raise InputError(path, f"tensor store version {meta.get('version')}, this StarNet reads {STORE_VERSION} "
                               "(run 'starnet sample' to rebuild it)")
    # Never train or score on data the shards no longer say (a shard edited, added or removed).
    if meta.get("shards") != shards_state(path.parent.parent, path.name):
        raise InputError(path, "built from sample shards that have changed since; run 'starnet sample' to rebuild it")
    return meta, {k: np.load(path / f"{k}.npy", mmap_mode="r") for k in ARRAYS}
