"""``starnet predict``: a trained run's predictions for staged recordings, in the map frame.

Per recording, in named steps: cut its inference windows (pipeline.sampling.inference_windows: the sampler's
code, past only), encode them as the tensor store does, in memory, run the model over them
(single-agent runs: every target; joint runs: every virtual ego's candidate set), and write the
``predictions`` table (pipeline.sampling.inference_windows.PREDICTIONS_SCHEMA) atomically, one file per
recording. A manifest records what each file was made from (the run's weights, the recording's
staged files, the settings), so a rerun, or a run after a kill, predicts only what is missing or
stale.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from model.data import JointStoreDataset, StoreDataset
from model.inference.predict import forward_batches, predict_scenes
from model.layers.decoder import kinematic_start
from model.layers.kinematic_layer import states
from model.registry import JOINT
from model.run import LoadedRun, RunConfig, load_run_weights
from pipeline.config import DT, SAMPLE_SCHEMA_VERSION, SampleConfig, config_hash
from pipeline.errors import InputError
from pipeline.frames import to_global
from pipeline.infra.incremental import Freshness, plan, run_recorded
from pipeline.infra.lock import folder_lock
from pipeline.infra.ownership import check_output
from pipeline.infra.partitions import Partition
from pipeline.infra.store import Inputs, Manifest, remove_stale_temporaries, stamp_files, write_parquet
from pipeline.sampling.inference_windows import (
    PREDICTIONS_SCHEMA,
    Forecast,
    InferenceWindows,
    cut_windows,
    partition,
    predictions_table,
)
from pipeline.sampling.inference_windows import TABLE as PREDICTIONS_TABLE
from pipeline.sampling.layout import decoded
from pipeline.sampling.sampler import RecordingJob, check_staged, recording_jobs
from pipeline.sampling.tensor_store import in_memory

MANIFEST = "_predictions_manifest.json"


@dataclass(frozen=True)
class PredictSettings:
    """What ``starnet predict`` was asked for besides the run and the data."""

    split: str | None = "val"  # None: every split
    recording: str | None = None  # one recording's name (any split)
    every: int = 0  # steps between t0s (0: the sampling stride)
    batch_size: int = 256  # samples (or, for joint runs, a quarter as many scenes) per forward pass
    device: str = "cpu"
    workers: int = 1  # processes cutting windows beside the one that predicts


@dataclass
class PredictReport:
    out: Path
    recordings: int = 0  # predicted now
    current: int = 0  # already current, skipped
    targets: int = 0  # (target, t0) pairs predicted now
    rows: int = 0  # predictions rows written now
    seconds: float = 0.0
    files: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)  # predictions of recordings no longer staged


def predict_recordings(run: Path, data: Path, out: Path | None = None,
                       settings: PredictSettings = PredictSettings()) -> PredictReport:
    """Predict every chosen staged recording with ``run`` into ``out`` (default
    DATA/predictions); see the module docstring.

    >>> report = starnet.predict_recordings(run, data, tmp / "predictions")
    >>> df = pl.read_parquet(tmp / "predictions" / "**" / "*.parquet", hive_partitioning=True)
    >>> df.height == report.rows, df["run"].unique().to_list() == [run.name]
    (True, True)
    """
    t_start = time.perf_counter()
    data, run = Path(data), Path(run)
    check_staged(data)
    cfg = SampleConfig()
    loaded = _load_fitting(run, cfg, settings.device)
    model, config = loaded.model, loaded.config
    every = settings.every or cfg.stride
    if every < 1:
        raise InputError("--every", f"must be at least 1 step, not {every}")
    out = Path(out) if out is not None else data / "predictions"
    if out.resolve() != (data / "predictions").resolve():  # the default, the staged folder's own
        check_output(out, "--out", "predictions", inputs=(data, run))
    staged = recording_jobs(data)
    jobs = _chosen(staged, settings, data)
    chash = _config_hash(loaded, cfg, every)
    report = PredictReport(out)
    with folder_lock(out, "predict"):
        remove_stale_temporaries(out)
        manifest = Manifest(out, MANIFEST)
        report.removed = _prune(out, run, staged, manifest)
        fresh = Freshness(chash, outputs=lambda j: (_file(run, j),), inputs=lambda j: _inputs(j, data), empty_ok=True)
        planned = plan(jobs, fresh, manifest)
        report.current = len(planned.current)

        def record(job: RecordingJob, result: tuple[dict[str, list], InferenceWindows]) -> int:
            stamps, windows = result
            table = _predict_one(model, config, windows, cfg, settings)
            rel = _file(run, job)
            if table is not None:
                write_parquet(table, out / rel, cfg.row_group_bytes)
                report.files.append(rel)
            else:
                (out / rel).unlink(missing_ok=True)
            rows = 0 if table is None else table.num_rows
            manifest.record(rel, chash, stamps, meta={"rows": rows})
            manifest.save()
            report.recordings += 1
            report.rows += rows
            targets = 0 if windows.samples is None else windows.samples.num_rows
            report.targets += targets
            return targets

        # A worker process cuts the next recordings' windows while this one predicts.
        cut = partial(_stamped_windows, data=data, cfg=cfg, every=every, joint=config.model in JOINT)
        run_recorded(planned.todo, cut, record, label=f"predict {run.name}", unit="targets", workers=settings.workers,
                     size=lambda j: j.tracks.stat().st_size, ahead=1, inline=False)
    report.seconds = time.perf_counter() - t_start
    return report


def _stamped_windows(job: RecordingJob, data: Path, cfg: SampleConfig, every: int, joint: bool
                     ) -> tuple[dict[str, list], InferenceWindows]:
    """(the stamps of its inputs, taken first, so an edit meanwhile makes it stale; its windows):
    one recording's work in a worker process."""
    return stamp_files(_inputs(job, data)), cut_windows(job, cfg, every, joint)


def _load_fitting(run: Path, cfg: SampleConfig, device: str) -> LoadedRun:
    """:func:`load_run_weights`, once the run is known to read windows of ``cfg`` (checked
    before the weights load: their shapes follow the history)."""
    _check_fits(RunConfig.load(run), cfg, Path(run))
    return load_run_weights(run, device)


def _check_fits(config: RunConfig, cfg: SampleConfig, run: Path) -> None:
    """The run reads windows of this starnet's sampling config."""
    mc = config.model_config
    for name, theirs, ours in (("history", mc.history, cfg.history), ("future", mc.future, cfg.future)):
        if theirs != ours:
            raise InputError(run / "config.json", f"the run's model reads {name} = {theirs} steps, this starnet's "
                                                  f"windows have {ours}: train the run again on this data")


def _chosen(jobs: list[RecordingJob], settings: PredictSettings, data: Path) -> list[RecordingJob]:
    if settings.recording is not None:
        chosen = [j for j in jobs if j.info.recording == settings.recording]
        if not chosen:
            names = ", ".join(sorted({j.info.recording for j in jobs})[:8])
            raise InputError(settings.recording, f"no staged recording of that name in {data} (some: {names})")
        return chosen
    chosen = [j for j in jobs if settings.split is None or j.info.split == settings.split]
    if not chosen:
        splits = ", ".join(sorted({j.info.split for j in jobs}))
        raise InputError(settings.split, f"no staged recording in this split (splits here: {splits})")
    return chosen


def _prune(out: Path, run: Path, staged: list[RecordingJob], manifest: Manifest) -> list[str]:
    """Delete this run's predictions of recordings that are no longer staged (as sample prunes
    its shards), so the predictions table follows its inputs; returns what it removed."""
    keep = {_file(run, job) for job in staged}
    level = Path(Partition(PREDICTIONS_TABLE, "*", "*", run=run.name).folder).parts[1]  # run=<name>
    folder = out / level
    on_disk = {p.relative_to(out).as_posix() for p in folder.rglob("*.parquet")} if folder.is_dir() else set()
    mine = {rel for rel in manifest.entries if rel.startswith(f"{level}/")} | on_disk
    removed = sorted(mine - keep)
    for rel in removed:
        (out / rel).unlink(missing_ok=True)
        manifest.forget(rel)
    if removed:
        manifest.save()
    return removed


def _file(run: Path, job: RecordingJob) -> str:
    """The recording's predictions file, relative to the predictions folder."""
    return partition(run.name, job).split("/", 1)[1]


def _inputs(job: RecordingJob, data: Path) -> Inputs:
    return Inputs(data, (job.tracks, job.polylines))


def _config_hash(loaded: LoadedRun, cfg: SampleConfig, every: int) -> str:
    """What a predictions file depends on besides its recording: the weights (the bytes that were
    loaded, not the file as it may be now), windows and model."""
    config = loaded.config
    return config_hash(cfg, schema_version=SAMPLE_SCHEMA_VERSION) + hashlib.sha256(
        f"{loaded.weights_sha256}:{every}:{config.model}:{config.model_config}".encode()).hexdigest()[:12]


def _predict_one(model: torch.nn.Module, config: RunConfig, windows: InferenceWindows, cfg: SampleConfig,
                 settings: PredictSettings) -> pa.Table | None:
    """One recording's predictions table (None: it has no target with a whole past)."""
    if windows.samples is None:
        return None
    joint = config.model in JOINT
    meta, arrays, joint_arrays = in_memory(windows.samples, windows.joint if joint else None, cfg)
    if joint:
        return _joint_table(model, JointStoreDataset.from_arrays(meta, arrays, joint_arrays), windows, arrays,
                            settings)
    forecast, origin = _forecast(model, StoreDataset.from_arrays(meta, arrays), np.arange(len(windows.samples)),
                                 settings), arrays["origin"]
    return predictions_table(windows.samples, origin, windows.truth, forecast)


def _forecast(model: torch.nn.Module, ds: StoreDataset, indices: np.ndarray, settings: PredictSettings) -> Forecast:
    parts = []
    for out in forward_batches(model, ds, indices, settings.batch_size, settings.device, None, "samples"):
        speed, heading = speed_heading(out.pos, out.actions, out.batch.scalars)
        parts.append((out.pos.cpu().numpy(), out.probs.cpu().numpy(), speed.cpu().numpy(), heading.cpu().numpy()))
    return Forecast(*(np.concatenate(column) for column in zip(*parts, strict=True)))


def _joint_table(model: torch.nn.Module, ds: JointStoreDataset, windows: InferenceWindows,
                 arrays: dict[str, np.ndarray], settings: PredictSettings) -> pa.Table:
    """Every candidate row of every joint scene, with its scene's id and the scene's common modes."""
    scenes = predict_scenes(model, ds, np.arange(len(ds)), max(1, settings.batch_size // 4), settings.device)
    scalars = torch.from_numpy(np.asarray(arrays["scalars"][scenes.row]))
    speed, heading = speed_heading(torch.from_numpy(scenes.pos), torch.from_numpy(scenes.actions), scalars)
    scene_ids = windows.joint.column("joint_id").to_numpy(zero_copy_only=False)[scenes.scene].tolist()
    forecast = Forecast(scenes.pos, scenes.probs, speed.numpy(), heading.numpy(), scene_ids)
    rows = pa.array(scenes.row)
    return predictions_table(windows.samples.take(rows), np.asarray(arrays["origin"][scenes.row]),
                             windows.truth[scenes.row], forecast)


def speed_heading(pos: torch.Tensor, actions: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Speed (B, m, F) and local heading (B, m, F) after each step: the kinematic layer's states
    from the actions; for a model without it (``mlp-xy``: no actions), from the positions'
    steps (their direction; the last direction held while standing)."""
    if actions.shape[-2]:
        v0, lr = kinematic_start(scalars)
        return states(v0, actions, lr)
    steps = torch.diff(pos, dim=-2, prepend=torch.zeros_like(pos[..., :1, :]))
    heading = torch.atan2(steps[..., 1], steps[..., 0])
    return steps.norm(dim=-1) / DT, heading


def predict_frame(model: torch.nn.Module, ds: StoreDataset, indices: np.ndarray | None = None,
                  batch_size: int = 256, device: str = "cpu") -> pl.DataFrame:
    """A single-agent model's predictions for samples of a split's store, as a polars DataFrame in
    the map frame: the ``predictions`` table's columns (scene_id NULL; gt_x, gt_y from the stored
    future), one row per (sample, mode, step). ``indices``: store rows (default: all).

    >>> model, config = starnet.load_run(run)
    >>> ds = starnet.StoreDataset(data / "store" / "val")
    >>> df = starnet.predict_frame(model, ds, np.arange(10))
    >>> df.height == 10 * 3 * 30, df.columns[:4]
    (True, ['recording', 'track_id', 'agent_class', 't0_step'])
    """
    if ds.path is None:
        raise InputError("predict_frame", "needs a store opened from its folder (its index names the samples)")
    indices = np.arange(len(ds)) if indices is None else np.asarray(indices)
    index = pq.read_table(ds.path / "index.parquet", columns=["recording", "track_id", "agent_class", "t0_step"])
    origin = decoded(ds.arrays, "origin", indices)
    future = decoded(ds.arrays, "future", indices)
    truth = to_global(future, origin[:, :2], origin[:, 2])
    table = predictions_table(index.take(pa.array(indices)), origin, truth,
                              _forecast(model, ds, indices, PredictSettings(batch_size=batch_size, device=device)))
    return pl.from_arrow(table)


def predict_recording(run: Path, data: Path, dataset: str, location: str, recording: str,
                      settings: PredictSettings = PredictSettings()) -> pl.DataFrame:
    """One staged recording's predictions (the predictions table's rows, in memory), for a joint
    run its virtual egos' only (each target once, in the scene it is the ego of)."""
    cfg = SampleConfig()
    loaded = _load_fitting(run, cfg, settings.device)
    model, config = loaded.model, loaded.config
    jobs = [j for j in recording_jobs(Path(data)) if (j.info.dataset, j.info.location, j.info.recording)
            == (dataset, location, recording)]
    if not jobs:
        raise InputError(recording, f"no staged recording {dataset}/{location}/{recording}")
    joint = config.model in JOINT
    table = _predict_one(model, config, cut_windows(jobs[0], cfg, settings.every or cfg.stride, joint), cfg,
                         settings)
    if table is None:
        return pl.from_arrow(PREDICTIONS_SCHEMA.empty_table())
    df = pl.from_arrow(table)
    if joint:
        df = df.filter(pl.col("scene_id").str.ends_with(pl.lit(":j") + pl.col("track_id").cast(pl.String)))
    return df
