"""``starnet sample``: staged tables -> sample shards (Parquet) and the training tensor store.

One job per recording (its tracks and its location's map), run over worker processes, each
streaming one shard per table, so memory stays bounded by the biggest recording. Outputs::

    samples/dataset=D/location=L/split=S/R.parquet
    joint_samples/dataset=D/location=L/split=S/R.parquet      (with --joint)
    store/<split>/...                                          (pipeline.tensor_store)
    _samples_manifest.json                                     reruns skip what is current
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.config import SAMPLE_SCHEMA_VERSION, PrepareConfig, SampleConfig, config_hash
from pipeline.errors import InputError
from pipeline.lock import folder_lock
from pipeline.parallel import run_jobs
from pipeline.progress import human_rate, progress_bar
from pipeline.samples import RecordingInfo, build_samples
from pipeline.store import MANIFEST, Manifest, remove_stale_temporaries, write_parquet
from pipeline.tensor_store import build_store
from pipeline.vectorize import KINDS, vectorize
from pipeline.windows import build_grid

SAMPLES_MANIFEST = "_samples_manifest.json"
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class _Job:
    info: RecordingInfo
    first_step: int
    last_step: int
    tracks: Path
    polylines: Path
    joint: bool

    def outputs(self) -> tuple[str, str]:
        part = f"dataset={self.info.dataset}/location={self.info.location}/split={self.info.split}"
        name = f"{self.info.recording}.parquet"
        return f"samples/{part}/{name}", f"joint_samples/{part}/{name}"


@dataclass
class SampleReport:
    samples: int = 0
    joint_samples: int = 0
    staged: int = 0
    current: int = 0
    seconds: float = 0.0
    stores: dict[str, int] = field(default_factory=dict)


def check_staged(data: Path) -> None:
    """The staged folder has every table sampling needs, staged with this version's config."""
    for table in ("tracks", "recordings", "polylines"):
        if not any((data / table).rglob("*.parquet")):
            raise InputError(data, f"missing staged table '{table}' (run 'starnet prepare' first)")
    manifest = Manifest(data)
    if not manifest.entries:
        raise InputError(data / MANIFEST, "missing or empty: the folder was not staged by 'starnet prepare'")
    expected = config_hash(PrepareConfig())
    other = sorted({e["config_hash"] for e in manifest.entries.values()} - {expected})
    if other:
        raise InputError(data / MANIFEST, f"staged with another configuration ({other[0]}, this version expects "
                                          f"{expected}): rerun 'starnet prepare'")


def _run(job: _Job, root: Path, cfg: SampleConfig) -> dict[str, int]:
    tracks = pl.read_parquet(job.tracks)
    pol = pl.read_parquet(job.polylines)
    chunks = vectorize([np.column_stack([x, y]) for x, y in zip(pol["x"].to_list(), pol["y"].to_list(), strict=True)],
                       [KINDS.index(k) for k in pol["kind"]], pol["polyline_id"].to_list(),
                       cfg.vector_length_m, cfg.chunk_vectors)
    grid = build_grid(tracks, job.first_step, job.last_step)
    table, joint = build_samples(grid, chunks, job.info, cfg)
    single_out, joint_out = job.outputs()
    n = 0 if table is None else table.num_rows
    for out, tab, wanted in ((single_out, table, True), (joint_out, joint, job.joint)):
        if wanted and tab is not None:
            write_parquet(tab, root / out, cfg.row_group_bytes)
        elif wanted:
            (root / out).unlink(missing_ok=True)  # nothing to sample now: no stale shard
    return {"samples": n, "joint_samples": 0 if joint is None or not job.joint else joint.num_rows}


def sample(data: Path, joint: bool = False, split: str = "all", workers: int | None = None,
           cfg: SampleConfig | None = None) -> SampleReport:
    data = Path(data)
    check_staged(data)
    with folder_lock(data, "sample"):
        return _sample(data, joint, split, workers, cfg or SampleConfig())


def _sample(data: Path, joint: bool, split: str, workers: int | None, cfg: SampleConfig) -> SampleReport:
    t0 = time.perf_counter()
    for folder in ("samples", "joint_samples", "store"):
        remove_stale_temporaries(data / folder)
    if split not in ("all", *SPLITS):
        raise InputError(split, f"unknown split (use all, {', '.join(SPLITS)})")
    recs = pl.read_parquet(data / "recordings" / "**" / "*.parquet", hive_partitioning=True)
    if split != "all":
        recs = recs.filter(pl.col("split") == split)
    jobs = []
    for r in recs.iter_rows(named=True):
        base = f"dataset={r['dataset']}/location={r['location']}"
        pol = data / "polylines" / base / "map.parquet"
        trk = data / "tracks" / base / f"{r['recording']}.parquet"
        for p in (pol, trk):
            if not p.is_file():
                raise InputError(p, "missing staged file (rerun 'starnet prepare')")
        info = RecordingInfo(r["dataset"], r["location"], r["recording"], r["split"])
        jobs.append(_Job(info, r["first_step"], r["last_step"], trk, pol, joint))

    chash = config_hash(cfg, schema_version=SAMPLE_SCHEMA_VERSION)
    manifest = Manifest(data, SAMPLES_MANIFEST)
    report = SampleReport()
    todo = []
    for job in jobs:
        single_out, joint_out = job.outputs()
        inputs = [job.tracks, job.polylines]
        current = manifest.is_current(single_out, chash, inputs, empty_ok=True) and (
            not joint or manifest.is_current(joint_out, chash, inputs, empty_ok=True))
        if current:
            report.current += 1
            report.samples += manifest.entries[single_out]["meta"]["rows"]
            report.joint_samples += manifest.entries[joint_out]["meta"]["rows"] if joint else 0
        else:
            todo.append(job)
    try:
        with progress_bar() as bar:
            task = bar.add_task("sample", total=len(todo), rate="")
            done = 0
            run = partial(_run, root=data, cfg=cfg)
            for job, result in run_jobs(run, todo, workers, size=lambda j: j.tracks.stat().st_size):
                if isinstance(result, InputError):
                    raise result
                single_out, joint_out = job.outputs()
                manifest.record(single_out, chash, [job.tracks, job.polylines], {"rows": result["samples"]})
                if job.joint:
                    manifest.record(joint_out, chash, [job.tracks, job.polylines], {"rows": result["joint_samples"]})
                manifest.save()
                report.staged += 1
                report.samples += result["samples"]
                report.joint_samples += result["joint_samples"]
                done += result["samples"] + result["joint_samples"]
                bar.update(task, advance=1, rate=human_rate(done, time.perf_counter() - t0, "samples"))
    finally:
        manifest.save()
    for name in sorted(set(recs["split"].to_list())):
        report.stores[name] = build_store(data, name, cfg)
    report.seconds = time.perf_counter() - t0
    return report
