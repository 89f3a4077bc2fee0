"""``starnet predict``'s data side: inference windows of a staged recording, and the
``predictions`` table they become (declared here once, next to its encoder).

Inference windows need only the past: at every ``every``-th step every vehicle present on all H
past steps is a target, whether or not the recording goes on for F more steps. Their samples
are cut by the sampler's own code (pipeline.sampling.sample_tables, the inference window rule of
pipeline.sampling.windows) and encoded in memory by the tensor store's encoder, so a model reads them
exactly as it reads training samples. The model side (model/inference/recordings.py) turns them into
predictions; this module never imports torch.

    DATA/predictions/run=<run>/dataset=<dataset>/location=<location>/<recording>.parquet
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from pipeline.config import DT, SampleConfig
from pipeline.frames import to_global, wrap
from pipeline.infra.partitions import Partition
from pipeline.sampling.sample_tables import build_samples
from pipeline.sampling.sampler import RecordingJob, load_recording
from pipeline.sampling.windows import inference_windows

TABLE = "predictions"

#: One row per (target, t0, mode, future step), in the MAP frame.
PREDICTIONS_SCHEMA = pa.schema([
    ("recording", pa.string()), ("track_id", pa.int64()), ("agent_class", pa.string()),
    ("t0_step", pa.int32()), ("t0_s", pa.float64()),  # the recording's 10 Hz step at t0, and its time
    ("scene_id", pa.string()),  # joint runs: the joint scene (its virtual ego's); NULL for single-agent runs
    ("mode", pa.int8()),  # 0..m-1; in a joint scene one index is one joint future of all its agents
    ("probability", pa.float32()),  # the agent's probability of this mode
    ("step", pa.int8()), ("time_s", pa.float64()),  # 1..F after t0, and its time
    ("x", pa.float64()), ("y", pa.float64()),  # predicted position, map frame (m)
    ("heading", pa.float32()), ("speed", pa.float32()),  # from the kinematic layer: rad (map frame), m/s
    ("gt_x", pa.float64()), ("gt_y", pa.float64()),  # the recorded position at that step; NULL where none
])


def partition(run: str, job: RecordingJob) -> str:
    """A recording's predictions file of run ``run``, relative to the data folder."""
    return Partition(TABLE, job.info.dataset, job.info.location, run=run).file(job.info.recording)


@dataclass
class InferenceWindows:
    """A recording's inference samples (the ``samples`` schema), their joint scenes (or None), and
    each sample's recorded future in the map frame (S, F, 2), NaN where the recording has none."""

    samples: pa.Table | None
    joint: pa.Table | None
    truth: np.ndarray


def cut_windows(job: RecordingJob, cfg: SampleConfig, every: int, joint: bool = True) -> InferenceWindows:
    """The inference windows of one recording, t0 every ``every`` steps (``joint``: with their
    joint scenes, for a joint run)."""
    grid, chunks = load_recording(job, cfg, extra_steps=cfg.future)
    samples, scenes = build_samples(grid, chunks, job.info, cfg, inference_windows(grid, cfg, every), joint)
    if samples is None:
        return InferenceWindows(None, None, np.zeros((0, cfg.future, 2)))
    agent = np.searchsorted(grid.track_id, samples.column("track_id").to_numpy())
    steps = samples.column("t0_step").to_numpy().astype(np.int64) - grid.first_step
    future = steps[:, None] + np.arange(1, cfg.future + 1)[None, :]
    truth = np.stack([grid.x[agent[:, None], future], grid.y[agent[:, None], future]], axis=-1)
    truth[~grid.present[agent[:, None], future]] = np.nan
    return InferenceWindows(samples, scenes, truth)


@dataclass
class Forecast:
    """A model's answer for S samples in their local frames: positions (S, m, F, 2), mode
    probabilities (S, m), speed (S, m, F) and local heading (S, m, F) after each step; for a joint
    run, the scene of each row (S,) (its joint_id)."""

    pos: np.ndarray
    probs: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    scene_id: list[str] | None = None


def predictions_table(samples: pa.Table, origin: np.ndarray, truth: np.ndarray, forecast: Forecast) -> pa.Table:
    """The ``predictions`` rows of S predicted samples: ``samples`` (S rows of the samples table,
    or any table with its recording, track_id, agent_class and t0_step), their local frames
    ``origin`` (S, 3: x0, y0, psi0) and recorded futures ``truth`` (S, F, 2, map frame)."""
    s, m, f, _ = forecast.pos.shape
    psi0 = origin[:, 2]
    world = to_global(forecast.pos.astype(np.float64), origin[:, :2], psi0)  # (S, m, F, 2)
    per_sample = np.repeat(np.arange(s), m * f)  # row -> sample
    mode = np.tile(np.repeat(np.arange(m), f), s)
    step = np.tile(np.arange(1, f + 1), s * m)
    t0_step = samples.column("t0_step").to_numpy().astype(np.int64)
    gt = truth[per_sample, step - 1]
    columns = {
        "recording": samples.column("recording").take(pa.array(per_sample)),
        "track_id": samples.column("track_id").to_numpy()[per_sample],
        "agent_class": samples.column("agent_class").take(pa.array(per_sample)),
        "t0_step": t0_step[per_sample], "t0_s": t0_step[per_sample] * DT,
        "scene_id": pa.nulls(len(per_sample), pa.string()) if forecast.scene_id is None
        else pa.array(forecast.scene_id).take(pa.array(per_sample)),
        "mode": mode, "probability": forecast.probs[per_sample, mode],
        "step": step, "time_s": (t0_step[per_sample] + step) * DT,
        "x": world[..., 0].reshape(-1), "y": world[..., 1].reshape(-1),
        "heading": wrap(forecast.heading + psi0[:, None, None]).reshape(-1), "speed": forecast.speed.reshape(-1),
        "gt_x": pa.array(gt[:, 0], from_pandas=True), "gt_y": pa.array(gt[:, 1], from_pandas=True),
    }
    return pa.table([pa.array(columns[f.name], f.type) if not isinstance(columns[f.name], pa.Array | pa.ChunkedArray)
                     else columns[f.name].cast(f.type) for f in PREDICTIONS_SCHEMA], schema=PREDICTIONS_SCHEMA)
