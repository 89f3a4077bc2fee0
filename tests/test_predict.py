"""Issue 18: `starnet predict` (inference windows, the predictions table, resume, errors)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from model.config import TrainConfig
from model.evaluate import evaluate_run
from model.predictions import predict_recordings
from model.train import fit
from pipeline.query import run_query
from tests.fakes import CHEAP

REPO = Path(__file__).resolve().parents[1]

#: minFDE3 per location, recomputed from `predictions` joined with `tracks` (data/README.md).
MIN_FDE_SQL = """
WITH err AS (
  SELECT p.location, p.recording, p.track_id, p.t0_step, p.mode, count(*) AS recorded,
         max(CASE WHEN p.step = 30 THEN sqrt((p.x - t.x) ^ 2 + (p.y - t.y) ^ 2) END) AS fde
  FROM predictions p JOIN tracks t
    ON t.dataset = p.dataset AND t.location = p.location AND t.recording = p.recording
   AND t.track_id = p.track_id AND t.step = p.t0_step + p.step
  WHERE p.run = '{run}'
  GROUP BY ALL)
SELECT location, avg(min_fde) AS minFDE3, count(*) AS targets
FROM (SELECT location, recording, track_id, t0_step, min(fde) AS min_fde FROM err WHERE recorded = 30 GROUP BY ALL)
GROUP BY location ORDER BY location
"""


@pytest.fixture(scope="module")
def data(sim_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the simulated data (predictions land inside it; other tests share sim_data)."""
    copy = tmp_path_factory.mktemp("predict") / "staged"
    shutil.copytree(sim_data, copy)
    return copy


@pytest.fixture(scope="module")
def trained(data: Path) -> Path:
    run = data.parent / "runs" / "starnet"
    fit(data, run, "starnet", CHEAP, TrainConfig(epochs=1, batch_size=32, lr=1e-3, schedule="cosine"))
    return run


def _val_samples(data: Path) -> pl.DataFrame:
    return pl.read_parquet(data / "samples" / "**" / "split=val" / "*.parquet",
                           columns=["recording", "track_id", "t0_step"])


def test_predictions_score_as_evaluate_does_and_cover_targets_without_a_future(data: Path, trained: Path) -> None:
    report = predict_recordings(trained, data)
    assert report.recordings >= 1 and report.current == 0 and report.targets > 0
    df = pl.read_parquet(data / "predictions" / "**" / "*.parquet", hive_partitioning=True)
    assert set(df["run"].unique()) == {trained.name} and df["scene_id"].null_count() == len(df)
    key = ["recording", "track_id", "t0_step"]
    per_target = df.group_by(key).agg(pl.len().alias("n"), pl.col("gt_x").count().alias("gt"))
    assert (per_target["n"] == 3 * 30).all() and len(per_target) == report.targets  # 3 modes x 30 steps
    sums = df.filter(pl.col("step") == 1).group_by(key).agg(pl.col("probability").sum())
    np.testing.assert_allclose(sums["probability"].to_numpy(), 1.0, atol=1e-5)
    np.testing.assert_allclose(df["time_s"].to_numpy(), (df["t0_step"] + df["step"]).to_numpy() * 0.1)
    # The targets with a whole recorded future are exactly the val samples (the same windows);
    # the others (near a recording's end, or leaving the scene) are predicted too, without truth.
    full = per_target.filter(pl.col("gt") == 3 * 30).select(key).sort(key)
    samples = _val_samples(data)
    assert full.equals(samples.select(key).sort(key).cast(full.schema))
    assert len(per_target) > len(full)
    # minFDE3 from SQL over predictions and tracks is evaluate's (stored futures: 5 mm rounding).
    ours = run_query(data, MIN_FDE_SQL.format(run=trained.name))
    assert int(ours["targets"].sum()) == len(samples)
    reference = evaluate_run(trained, data, "val")
    for row in ours.iter_rows(named=True):
        assert row["minFDE3"] == pytest.approx(reference[f"inD/{row['location']}"]["minFDE"], abs=2e-3)
    overall = float((ours["minFDE3"] * ours["targets"]).sum() / ours["targets"].sum())
    assert overall == pytest.approx(reference["overall"]["minFDE"], abs=2e-3)
