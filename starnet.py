"""``import starnet``: the Python entry point, a thin index of the functions a notebook needs (each
lives in its own module; nothing is defined here).

    from dataclasses import replace
    import numpy as np
    import starnet

    starnet.prepare("interaction", "raw", "staged")          # raw CSV + maps -> staged Parquet
    starnet.sample("staged", joint=True)                     # samples, shards, tensor stores
    starnet.query("staged", "SELECT count(*) FROM samples")  # a polars DataFrame
    cpu = starnet.RECIPES["cpu"]                             # what `starnet fit` trains by default
    starnet.fit("staged", "runs/starnet", "starnet", cpu.model, replace(cpu.train, cpu_budget_min=10))
    model, config = starnet.load_run("runs/starnet")
    ds = starnet.StoreDataset("staged/store/val")
    batch = ds.__getitems__([0, 1])  # a starnet.Batch of named tensors: batch.tracks (2, N, 3, H), batch.to("cuda")
    positions, probabilities = starnet.predict(model, ds, np.arange(len(ds)))  # (S, 3, 30, 2), (S, 3)
    df = starnet.predict_frame(model, ds)             # the same in the map frame, a polars DataFrame
    starnet.predict_recordings("runs/starnet", "staged")  # `starnet predict`: staged/predictions/
    sid = starnet.query("staged", "SELECT sample_id FROM samples WHERE split = 'val' LIMIT 1")[0, 0]
    starnet.plot_prediction("runs/starnet", "staged", sid, "prediction.png")  # or plot_sample: the data alone

Positions from ``predict`` are in each target's local frame (x along its heading at t0), in
metres. Every function here has a docstring example that the tests run
(tests/test_predict.py).
"""

from __future__ import annotations

from model.batch import Batch, SceneBatch
from model.config import RECIPES
from model.data import JointStoreDataset, StoreDataset
from model.inference.evaluate import evaluate_run
from model.inference.predict import predict, predict_scenes
from model.inference.prediction_plot import plot_prediction
from model.inference.recordings import predict_frame, predict_recordings
from model.run import load_run
from model.training.loop import fit
from pipeline.sampling.sampler import sample
from pipeline.simulate.simulator import simulate
from pipeline.staging.prepare import prepare
from pipeline.views.query import run_query as query
from pipeline.views.sample_plot import plot_sample

__all__ = ["RECIPES", "Batch", "JointStoreDataset", "SceneBatch", "StoreDataset", "evaluate_run", "fit", "load_run",
           "plot_prediction", "plot_sample", "predict", "predict_frame", "predict_recordings", "predict_scenes",
           "prepare", "query", "sample", "simulate"]
