"""``starnet prepare``: raw recordings and maps -> staged, hive-partitioned Parquet tables.

Work is split into independent jobs (one per map, one per recording) that run in worker
processes; the parent only records finished jobs in the manifest, so an interrupted run
resumes where it stopped and a rerun skips everything that is current.

Layout under OUT (``D`` dataset, ``L`` location, ``R`` recording)::

    tracks/dataset=D/location=L/R.parquet
    recordings/dataset=D/location=L/recordings.parquet
    polylines/dataset=D/location=L/map.parquet
    lanelets/dataset=D/location=L/map.parquet
    _manifest.json
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa

from pipeline.config import PrepareConfig, config_hash
from pipeline.errors import InputError
from pipeline.geometry import polyline_length
from pipeline.infra.incremental import Freshness, open_staged, plan, run_recorded
from pipeline.infra.lock import folder_lock
from pipeline.infra.ownership import check_output
from pipeline.infra.partitions import STAGED_TABLES, Partition, find
from pipeline.infra.progress import console, labelled
from pipeline.infra.store import (
    MANIFEST,
    Inputs,
    StagingArea,
    remove_stale_temporaries,
    stamp_files,
    write_parquet,
)
from pipeline.maps.lanelet_map import LaneletMap
from pipeline.staging.datasets import open_dataset, read_recording
from pipeline.staging.datasets.base import MapSource, RecordingSource


def track_output(rec: RecordingSource) -> str:
    return Partition("tracks", rec.dataset, rec.location).file(rec.recording)


def map_outputs(src: MapSource) -> tuple[str, str]:
    return (Partition("polylines", src.dataset, src.location).file("map"),
            Partition("lanelets", src.dataset, src.location).file("map"))


#: Column order of the ``recordings`` table (the rows come from the manifest's JSON).
RECORDING_COLUMNS = [
    "recording", "split", "source_frame_rate", "first_step", "last_step", "num_steps", "num_tracks",
    "num_vehicles", "num_rows", "source_files", "source_fingerprint",
]


def stage_recording(rec: RecordingSource, target: Path, cfg: PrepareConfig, fingerprint: str) -> dict[str, Any]:
    """Read, validate and write one recording's tracks; returns its ``recordings`` row
    (``fingerprint``: the sha256 of its raw files' bytes, taken as the job stamped them)."""
    df = read_recording(rec)
    write_parquet(df.to_arrow(), target, cfg.row_group_bytes)
    steps = df["step"]
    vehicles = df.filter(pl.col("is_vehicle"))["track_id"].n_unique()
    return {
        "recording": rec.recording,
        "split": rec.split,
        "source_frame_rate": rec.frame_rate,
        "first_step": int(steps.min()),
        "last_step": int(steps.max()),
        "num_steps": int(steps.max()) - int(steps.min()) + 1,
        "num_tracks": df["track_id"].n_unique(),
        "num_vehicles": vehicles,
        "num_rows": df.height,
        "source_files": [p.name for p in rec.files],
        "source_fingerprint": fingerprint,
    }


def _map_tables(lmap: LaneletMap) -> tuple[pa.Table, pa.Table]:
    rows: list[dict[str, Any]] = []
    for b in lmap.boundaries:
        rows.append({"kind": "road_boundary", "type": b.type, "source_id": b.way_id, "xy": b.xy})
    for ll in lmap.lanelets.values():
        if ll.drivable:
            rows.append({"kind": "centerline", "type": ll.subtype, "source_id": ll.id, "xy": ll.centerline})
    polylines = pa.table({
        "polyline_id": pa.array(range(len(rows)), pa.int32()),
        "kind": [r["kind"] for r in rows],
        "type": [r["type"] for r in rows],
        "source_id": pa.array([r["source_id"] for r in rows], pa.int64()),
        "num_points": pa.array([len(r["xy"]) for r in rows], pa.int32()),
        "length_m": [polyline_length(r["xy"]) for r in rows],
        "x": [r["xy"][:, 0].tolist() for r in rows],
        "y": [r["xy"][:, 1].tolist() for r in rows],
    })
    preds: dict[int, list[int]] = {i: [] for i in lmap.lanelets}
    for a, succ in lmap.successors.items():
        for b in succ:
            preds[b].append(a)
    lls = sorted(lmap.lanelets.values(), key=lambda ll: ll.id)
    i64 = pa.list_(pa.int64())
    lanelets = pa.table({
        "lanelet_id": pa.array([ll.id for ll in lls], pa.int64()),
        "subtype": [ll.subtype for ll in lls],
        "drivable": [ll.drivable for ll in lls],
        "one_way": [ll.one_way for ll in lls],
        "left_way_ids": pa.array([list(ll.left.way_ids) for ll in lls], i64),
        "right_way_ids": pa.array([list(ll.right.way_ids) for ll in lls], i64),
        "left_inverted": [ll.left.inverted for ll in lls],
        "right_inverted": [ll.right.inverted for ll in lls],
        "left_x": [ll.left.xy[:, 0].tolist() for ll in lls],
        "left_y": [ll.left.xy[:, 1].tolist() for ll in lls],
        "right_x": [ll.right.xy[:, 0].tolist() for ll in lls],
        "right_y": [ll.right.xy[:, 1].tolist() for ll in lls],
        "center_x": [ll.centerline[:, 0].tolist() for ll in lls],
        "center_y": [ll.centerline[:, 1].tolist() for ll in lls],
        "successors": pa.array([lmap.successors.get(ll.id, []) for ll in lls], i64),
        "predecessors": pa.array([sorted(preds[ll.id]) for ll in lls], i64),
    })
    return polylines, lanelets


def stage_map(src: MapSource, targets: tuple[Path, Path], cfg: PrepareConfig) -> dict[str, Any]:
    """Parse one map and write its polylines and lanelets tables."""
    lmap = src.load(cfg.map)
    polylines, lanelets = _map_tables(lmap)
    write_parquet(polylines, targets[0], cfg.row_group_bytes)
    write_parquet(lanelets, targets[1], cfg.row_group_bytes)
    return {"lanelets": lanelets.num_rows, "polylines": polylines.num_rows}


@dataclass
class PrepareReport:
    """What a run did; printed by the CLI."""

    staged: list[str] = field(default_factory=list)  # outputs that landed (resumed included)
    resumed: list[str] = field(default_factory=list)  # of them, finished by an earlier, killed run
    current: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    rows: int = 0
    seconds: float = 0.0


@dataclass(frozen=True)
class _Job:
    kind: str  # "map" | "recording"
    output: str
    inputs: Inputs
    source: MapSource | RecordingSource

    @property
    def outputs(self) -> tuple[str, ...]:
        return map_outputs(self.source) if isinstance(self.source, MapSource) else (self.output,)

    @property
    def settings(self) -> str:
        """What decides the output besides its files and the config (a recording's split, its
        frame rate and shift; a map's projection), so that changing it restages the output."""
        src = self.source
        if isinstance(src, MapSource):
            return f"utm={src.utm_zone};offset={src.offset_xy};origin={src.origin_lonlat}"
        return f"split={src.split};rate={src.frame_rate};shift={src.shift_xy}"


def _run_job(job: _Job, root: Path, cfg: PrepareConfig) -> tuple[dict[str, list], dict[str, Any]]:
    """(the inputs' stamps, taken before they are read; the job's manifest meta)."""
    combined = hashlib.sha256()  # all the inputs' bytes in order: a recording's source_fingerprint
    stamps = stamp_files(job.inputs, combined)
    if job.kind == "map":
        assert isinstance(job.source, MapSource)
        a, b = map_outputs(job.source)
        return stamps, stage_map(job.source, (root / a, root / b), cfg)
    assert isinstance(job.source, RecordingSource)
    return stamps, stage_recording(job.source, root / job.output, cfg, combined.hexdigest())


def recordings_output(dataset: str, location: str) -> str:
    return Partition("recordings", dataset, location).file("recordings")


def _write_recordings_tables(dataset: str, recs: list[RecordingSource], entries: dict[str, dict[str, Any]],
                             root: Path, cfg: PrepareConfig, changed: set[str]) -> list[str]:
    """Write each changed location's ``recordings`` table under ``root`` from the manifest
    ``entries``; returns the outputs written."""
    by_loc: dict[str, list[dict[str, Any]]] = {}
    for rec in recs:
        entry = entries.get(track_output(rec))
        if entry is not None:
            by_loc.setdefault(rec.location, []).append(entry["meta"])
    written = []
    for loc, rows in by_loc.items():
        if loc not in changed:
            continue
        table = pl.DataFrame(sorted(rows, key=lambda r: r["recording"])).select(RECORDING_COLUMNS)
        write_parquet(table.to_arrow(), root / recordings_output(dataset, loc), cfg.row_group_bytes)
        written.append(recordings_output(dataset, loc))
    return written


def _stale_files(dataset: str, keep: set[str], root: Path) -> list[str]:
    """Staged files of this dataset that no current input produces (their raw inputs are gone)."""
    found = (p.relative_to(root).as_posix() for table in STAGED_TABLES for p in find(root, table, dataset=dataset))
    return sorted(rel for rel in found if rel not in keep)


def prepare(dataset: str, raw: Path, out: Path, workers: int | None = None, skip_bad: bool = False,
            cfg: PrepareConfig | None = None) -> PrepareReport:
    """Stage one raw dataset folder into ``out``. Raises InputError on bad input (unless
    ``skip_bad``, which stages the rest and reports what it skipped); then no staged output
    changes: a run's outputs land together at its end.

    >>> report = starnet.prepare("inD", raw, tmp / "staged")  # raw: inD-format CSV and maps
    >>> report.skipped, sorted(p.name for p in (tmp / "staged").iterdir() if p.is_dir())[:3]
    ([], ['lanelets', 'polylines', 'recordings'])
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder (--out names the staged folder)")
    check_output(out, "--out", "staged", inputs=(Path(raw),))
    with folder_lock(out, "prepare"):
        return _prepare(dataset, Path(raw), out, workers, skip_bad, cfg or PrepareConfig())


def _freshness(chash: str) -> Freshness[_Job]:
    """A prepare job is current when each output was recorded with these settings (the config
    hash and the job's own source settings) from inputs of the same content."""
    return Freshness(chash, outputs=lambda j: j.outputs, inputs=lambda j: j.inputs, source=lambda j: j.settings)


def _run_all(todo: list[_Job], name: str, staging: StagingArea, chash: str, workers: int | None,
             skip: Callable[[Exception], None] | None, cfg: PrepareConfig, report: PrepareReport) -> None:
    """Run ``todo`` into the staging area, recording each finished job in its manifest."""
    def record(job: _Job, result: tuple[dict, dict]) -> int:
        stamps, meta = result
        for output in job.outputs:
            staging.manifest.record(output, chash, stamps, job.settings, meta)
        staging.manifest.save()
        report.staged.append(job.output)
        report.rows += int(meta.get("num_rows", 0))
        return int(meta.get("num_rows", 0))

    run_recorded(todo, partial(_run_job, root=staging.folder, cfg=cfg), record, label=f"prepare {name}",
                 unit="rows", workers=workers, size=lambda j: sum(p.stat().st_size for p in j.inputs.paths), skip=skip)


def _prepare(dataset: str, raw: Path, out: Path, workers: int | None, skip_bad: bool, cfg: PrepareConfig
             ) -> PrepareReport:
    t0 = time.perf_counter()
    remove_stale_temporaries(out)
    report = PrepareReport()

    def skip(exc: Exception) -> None:
        console.print(labelled("skipped:", "red", exc))
        report.skipped.append(str(exc))

    ds = open_dataset(dataset, Path(raw), cfg, warn=lambda m: console.print(labelled("warning:", "yellow", m)),
                      skip=skip if skip_bad else None)
    name, maps, recs = ds.name, ds.maps(), ds.recordings()
    chash = config_hash(cfg)
    manifest, staging = open_staged(out, MANIFEST)
    jobs = [_Job("map", map_outputs(m)[0], Inputs(raw, (m.path, *m.depends_on)), m) for m in maps]
    jobs += [_Job("recording", track_output(r), Inputs(raw, r.files), r) for r in recs]
    planned = plan(jobs, _freshness(chash), manifest, staging.manifest)
    report.current += [j.output for j in planned.current]
    report.resumed += [j.output for j in planned.adopted]
    todo = planned.todo
    try:
        _run_all(todo, name, staging, chash, workers, skip if skip_bad else None, cfg, report)
    except BaseException as exc:
        if isinstance(exc, InputError):
            staging.discard()  # nothing of a failed run lands; a killed run's work stays to resume
        raise
    report.staged = report.resumed + report.staged
    landing = [o for j in jobs if j.output in report.staged for o in j.outputs]
    keep = {o for j in jobs for o in j.outputs} | {recordings_output(name, r.location) for r in recs}
    gone = _stale_files(name, keep, out)
    changed = {j.source.location for j in jobs if j.output in report.staged}
    changed |= {p.split("location=", 1)[1].split("/", 1)[0] for p in gone}
    changed |= {r.location for r in recs if not (out / recordings_output(name, r.location)).is_file()}
    entries = manifest.entries | {o: staging.manifest.entries[o] for o in landing}
    derived = _write_recordings_tables(name, recs, entries, staging.folder, cfg, changed)
    staging.land(manifest, landing, tuple(derived))
    for rel in gone:
        (out / rel).unlink(missing_ok=True)
        manifest.forget(rel)
    report.removed = gone
    manifest.save()
    staging.discard()
    report.seconds = time.perf_counter() - t0
    return report
