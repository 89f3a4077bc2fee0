"""``starnet demo``: the whole tool on its own simulated data, on a fresh machine, in minutes.

simulate (inD format) -> prepare -> sample -> fit StarNet briefly -> evaluate against cv -> a picture
of the val sample constant velocity gets most wrong (a turning or braking target, not a car
waiting in a queue) -> an animation of a val recording's first minute with StarNet's predictions.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from model.baselines import cv
from model.config import RECIPES
from model.evaluate import evaluate_cv, evaluate_run, format_table
from model.plot import plot_prediction
from model.predictions import predict_recording
from model.train import fit
from pipeline.animate import load_scene, render
from pipeline.prepare import prepare
from pipeline.progress import console
from pipeline.sampler import sample
from pipeline.simulate.run import simulate
from pipeline.tensor_store import decoded, open_store, scalar

#: Epochs of the demo's StarNet: about a CPU-minute on a laptop core, and the same figures every time.
DEMO_EPOCHS = 50


def demo(out: Path, minutes: float = 4.0, epochs: int = DEMO_EPOCHS, seed: int = 0, workers: int | None = None
         ) -> str:
    """Run the whole tool into ``out``; returns what it prints at the end: the table, the files and
    the next commands. StarNet trains a number of epochs (not a CPU budget, which ends at another
    step on a busier machine), so the same command gives the same figures."""
    out = Path(out)
    console.rule("1/5 simulate: 3 recordings on the generated intersection (inD format)")
    # A rerun writes the same recordings again (the staged data then stays current) and trains anew.
    simulate(out / "raw", "intersection", minutes=minutes, recordings=3, seed=seed, overwrite=True)
    console.rule("2/5 prepare inD")
    prepare("inD", out / "raw", out / "staged", workers=workers)
    console.rule("3/5 sample (single-agent and joint)")
    sample(out / "staged", joint=True, workers=workers)
    console.rule(f"4/5 fit StarNet ({epochs} epochs, one thread)")
    recipe = RECIPES["cpu"]  # `starnet fit`'s default recipe
    cfg = replace(recipe.train, epochs=epochs, seed=seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(recipe.threads)
    try:
        report = fit(out / "staged", out / "run", "starnet", model_cfg=recipe.model, train_cfg=cfg, overwrite=True)
    finally:
        torch.set_num_threads(threads)
    console.print(report.stop_reason)
    console.rule("5/5 evaluate against constant velocity, a picture and an animation")
    results = {"starnet": evaluate_run(out / "run", out / "staged", "val"), "cv": evaluate_cv(out / "staged", "val")}
    table = format_table("val", results)
    pick = hardest_for_cv(out / "staged")
    plot_prediction(out / "run", out / "staged", pick, out / "prediction.png")
    dataset, location, recording = pick.split(":")[:3]
    predictions = predict_recording(out / "run", out / "staged", dataset, location, recording)
    movie = render(load_scene(out / "staged", f"{location}/{recording}", None, None, predictions),
                   out / "animation.gif")
    return "\n".join([
        table,
        f"picture:   {out / 'prediction.png'} (val sample {pick})",
        f"animation: {movie} (recording {recording}, its first minute)",
        f"run:       {out / 'run'} (config.json, best.pt, metrics.csv, curve.png)",
        f"next:      starnet evaluate {out / 'run'}",
        f"           starnet predict {out / 'run'}",
        f"           starnet query \"SELECT count(*) FROM samples\" --data {out / 'staged'}",
    ])


def hardest_for_cv(data: Path) -> str:
    """The sample_id of the val sample whose constant-velocity final error is largest."""
    path = Path(data) / "store" / "val"
    _meta, arrays = open_store(path)
    v = np.stack([scalar(arrays, "vx0_local"), scalar(arrays, "vy0_local")], axis=-1)
    future = decoded(arrays, "future")
    error = np.linalg.norm(future[:, -1] - cv.predict(v, future.shape[1])[:, 0, -1], axis=-1)
    ids = pq.read_table(path / "index.parquet", columns=["sample_id"])["sample_id"]
    return ids[int(np.argmax(error))].as_py()
