"""``starnet sample``: staged tables -> sample shards (Parquet) and the training tensor store.

One job per recording (its tracks and its location's map), run over worker processes, each
streaming one shard per table, so memory stays bounded by the biggest recording. Outputs::

    samples/dataset=D/location=L/split=S/R.parquet
    joint_samples/dataset=D/location=L/split=S/R.parquet      (with --joint)
    store/<split>/...                                          (pipeline.sampling.tensor_store)
    _samples_manifest.json                                     reruns skip what is current
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa

from pipeline.config import SAMPLE_SCHEMA_VERSION, PrepareConfig, SampleConfig, config_hash
from pipeline.errors import InputError
from pipeline.infra.incremental import Freshness, open_staged, plan, run_recorded
from pipeline.infra.lock import folder_lock
from pipeline.infra.partitions import SAMPLE_TABLES, Partition, RecordingInfo, find, table_files
from pipeline.infra.store import (
    MANIFEST,
    Inputs,
    Manifest,
    StagingArea,
    remove_stale_temporaries,
    stamp_files,
    write_parquet,
)
from pipeline.maps.vectorize import KINDS, MapChunks, vectorize
from pipeline.sampling.sample_tables import build_samples
from pipeline.sampling.tensor_store import build_store, shard_paths, store_dir
from pipeline.sampling.windows import MAX_GRID_CELLS, Grid, build_grid, training_grids

SAMPLES_MANIFEST = "_samples_manifest.json"
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class RecordingJob:
    """One staged recording: where it belongs, its steps, its tracks and its location's map."""

    info: RecordingInfo
    first_step: int
    last_step: int
    tracks: Path
    polylines: Path
    joint: bool

    def inputs(self, data: Path) -> Inputs:
        return Inputs(data, (self.tracks, self.polylines))

    def outputs(self) -> tuple[str, ...]:
        i = self.info
        return tuple(Partition(t, i.dataset, i.location, i.split).file(i.recording) for t in SAMPLE_TABLES)


@dataclass
class SampleReport:
    samples: int = 0
    joint_samples: int = 0
    staged: int = 0  # recordings whose shards landed (resumed included)
    resumed: int = 0  # of them, sampled by an earlier, killed run
    current: int = 0
    seconds: float = 0.0
    stores: dict[str, int] = field(default_factory=dict)
    removed: list[str] = field(default_factory=list)  # shards no current recording produces


def check_staged(data: Path) -> None:
    """The staged folder has every table sampling needs, staged with this version's config."""
    for table in ("tracks", "recordings", "polylines"):
        if not any((data / table).rglob("*.parquet")):
            raise InputError(data, f"missing staged table '{table}' (run 'starnet prepare' first)")
    manifest = Manifest(data)
    if manifest.outdated:
        raise InputError(data / MANIFEST, "staged by an older starnet: rerun 'starnet prepare'")
    if not manifest.entries:
        raise InputError(data / MANIFEST, "missing or empty: the folder was not staged by 'starnet prepare'")
    expected = config_hash(PrepareConfig())
    other = sorted({e["config_hash"] for e in manifest.entries.values()} - {expected})
    if other:
        raise InputError(data / MANIFEST, f"staged with another configuration ({other[0]}, this version expects "
                                          f"{expected}): rerun 'starnet prepare'")


def load_chunks(job: RecordingJob, cfg: SampleConfig) -> MapChunks:
    """The map chunks of a recording's location."""
    pol = pl.read_parquet(job.polylines, glob=False)
    return vectorize([np.column_stack([x, y]) for x, y in zip(pol["x"].to_list(), pol["y"].to_list(), strict=True)],
                     [KINDS.index(k) for k in pol["kind"]], pol["polyline_id"].to_list(),
                     cfg.vector_length_m, cfg.chunk_vectors)


def load_recording(job: RecordingJob, cfg: SampleConfig, extra_steps: int = 0) -> tuple[Grid, MapChunks]:
    """A recording's dense grid (``extra_steps`` absent steps after its last: room for a future
    that an inference window near the end lacks) and its location's map chunks."""
    tracks = pl.read_parquet(job.tracks, glob=False)
    return build_grid(tracks, job.first_step, job.last_step + extra_steps), load_chunks(job, cfg)


def recording_samples(job: RecordingJob, cfg: SampleConfig, max_cells: int = MAX_GRID_CELLS
                      ) -> tuple[pa.Table | None, pa.Table | None]:
    """A recording's samples and joint samples (None: none), cut from grids of its windows
    (pipeline.sampling.windows.training_grids), so memory follows the agents a window can hold."""
    tracks = pl.read_parquet(job.tracks, glob=False)
    chunks = load_chunks(job, cfg)
    parts = [build_samples(grid, chunks, job.info, cfg)
             for grid in training_grids(tracks, job.first_step, job.last_step, cfg, max_cells)]
    tables = [[part[i] for part in parts if part[i] is not None] for i in (0, 1)]
    return tuple(None if not t else t[0] if len(t) == 1 else pa.concat_tables(t).combine_chunks() for t in tables)


def _run(job: RecordingJob, root: Path, cfg: SampleConfig, data: Path) -> dict:
    """One recording's shards under ``root``; its counts and its inputs' stamps (taken first)."""
    stamps = stamp_files(job.inputs(data))
    table, joint = recording_samples(job, cfg)
    single_out, joint_out = job.outputs()
    n = 0 if table is None else table.num_rows
    for out, tab, wanted in ((single_out, table, True), (joint_out, joint, job.joint)):
        if wanted and tab is not None:
            write_parquet(tab, root / out, cfg.row_group_bytes)
        elif wanted:
            (root / out).unlink(missing_ok=True)  # nothing to sample now: no stale shard
    return {"samples": n, "joint_samples": 0 if joint is None or not job.joint else joint.num_rows, "stamps": stamps}


def sample(data: Path, joint: bool = False, split: str = "all", workers: int | None = None,
           cfg: SampleConfig | None = None) -> SampleReport:
    """Sample every recording of ``split`` (all: every split) that is not current, then prune
    every shard no current recording produces (a deleted recording, a recording whose split
    changed) and rebuild each split's store from exactly its current shards. A run's shards land
    together at its end, so a failing run changes nothing.

    >>> report = starnet.sample(tmp / "staged", joint=True)
    >>> report.samples == report.joint_samples > 0, sorted(report.stores)
    (True, ['train', 'val'])
    """
    data = Path(data)
    check_staged(data)
    if split not in ("all", *SPLITS):
        raise InputError(split, f"unknown split (use all, {', '.join(SPLITS)})")
    with folder_lock(data, "sample"):
        return _sample(data, joint, split, workers, cfg or SampleConfig())


def recording_jobs(data: Path, joint: bool = False) -> list[RecordingJob]:
    """One job per staged recording (every split)."""
    recs = pl.read_parquet(table_files(data, "recordings"), hive_partitioning=True, glob=False)
    jobs = []
    for r in recs.iter_rows(named=True):
        pol = data / Partition("polylines", r["dataset"], r["location"]).file("map")
        trk = data / Partition("tracks", r["dataset"], r["location"]).file(r["recording"])
        for p in (pol, trk):
            if not p.is_file():
                raise InputError(p, "missing staged file (rerun 'starnet prepare')")
        info = RecordingInfo(r["dataset"], r["location"], r["recording"], r["split"])
        jobs.append(RecordingJob(info, r["first_step"], r["last_step"], trk, pol, joint))
    return jobs


def _outputs(job: RecordingJob, joint: bool) -> tuple[str, ...]:
    single, joint_out = job.outputs()
    return (single, joint_out) if joint else (single,)


def _run_all(todo: list[RecordingJob], data: Path, staging: StagingArea, chash: str, workers: int | None,
             cfg: SampleConfig, report: SampleReport) -> None:
    """Sample ``todo`` into the staging area, recording each finished job in its manifest."""
    def record(job: RecordingJob, result: dict) -> int:
        single_out, joint_out = job.outputs()
        staging.manifest.record(single_out, chash, result["stamps"], meta={"rows": result["samples"]})
        if job.joint:
            staging.manifest.record(joint_out, chash, result["stamps"], meta={"rows": result["joint_samples"]})
        staging.manifest.save()
        report.staged += 1
        report.samples += result["samples"]
        report.joint_samples += result["joint_samples"]
        return result["samples"] + result["joint_samples"]

    run_recorded(todo, partial(_run, root=staging.folder, cfg=cfg, data=data), record, label="sample",
                 unit="samples", workers=workers, size=lambda j: j.tracks.stat().st_size)


def _count(report: SampleReport, manifest: Manifest, outputs: tuple[str, ...]) -> None:
    """Add a finished job's sample counts (from its manifest entries) to the report."""
    report.samples += manifest.entries[outputs[0]]["meta"]["rows"]
    report.joint_samples += manifest.entries[outputs[1]]["meta"]["rows"] if len(outputs) > 1 else 0


def _prune(data: Path, jobs: list[RecordingJob], manifest: Manifest, chash: str) -> list[str]:
    """Delete every shard that no current recording produces, or whose entry is not current (a
    joint shard left from an earlier ``--joint`` run whose tracks changed since)."""
    expected = {o: job for job in jobs for o in job.outputs()}
    removed = []
    for table in SAMPLE_TABLES:
        for path in find(data, table):
            rel = path.relative_to(data).as_posix()
            job = expected.get(rel)
            if job is None or not manifest.is_current(rel, chash, job.inputs(data), empty_ok=True):
                path.unlink()
                manifest.forget(rel)
                removed.append(rel)
    return removed


def _sample(data: Path, joint: bool, split: str, workers: int | None, cfg: SampleConfig) -> SampleReport:
    t0 = time.perf_counter()
    for folder in ("samples", "joint_samples", "store"):
        remove_stale_temporaries(data / folder)
    every = recording_jobs(data, joint)
    jobs = [j for j in every if split in ("all", j.info.split)]
    chash = config_hash(cfg, schema_version=SAMPLE_SCHEMA_VERSION)
    manifest, staging = open_staged(data, SAMPLES_MANIFEST)
    report = SampleReport()
    fresh = Freshness(chash, outputs=lambda j: _outputs(j, joint), inputs=lambda j: j.inputs(data), empty_ok=True)
    planned = plan(jobs, fresh, manifest, staging.manifest)
    for job in planned.current:
        report.current += 1
        _count(report, manifest, _outputs(job, joint))
    landing = [o for job in planned.adopted for o in _outputs(job, joint)]  # finished by a killed run
    for job in planned.adopted:
        report.staged += 1
        report.resumed += 1
        _count(report, staging.manifest, _outputs(job, joint))
    todo = planned.todo
    try:
        _run_all(todo, data, staging, chash, workers, cfg, report)
    except InputError:
        staging.discard()
        raise
    staging.land(manifest, landing + [o for job in todo for o in _outputs(job, joint)])
    report.removed = _prune(data, every, manifest, chash)
    manifest.save()
    staging.discard()
    for name in SPLITS:
        if shard_paths(data, name):
            report.stores[name] = build_store(data, name, cfg)
        else:
            shutil.rmtree(store_dir(data, name), ignore_errors=True)  # a split with no recordings left
    report.seconds = time.perf_counter() - t0
    return report
