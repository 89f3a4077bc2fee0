"""``starnet demo``: the whole tool on its own simulated data, on a fresh machine, in minutes.

simulate (inD format) -> prepare -> sample -> fit StarNet briefly -> evaluate against cv -> a picture
of a val sample where the map and the other agents matter (a turning target, else one braking
near another agent; not a car going straight or waiting in a queue) -> an animation of the minute
of its recording around that moment, with StarNet's predictions.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from model.baselines import cv
from model.config import DEMO_EPOCHS, RECIPES
from model.inference.evaluate import evaluate_cv, evaluate_run, format_table
from model.inference.prediction_plot import plot_prediction
from model.inference.recordings import predict_recording
from model.training.loop import fit
from pipeline.infra.progress import console
from pipeline.sampling.layout import decoded, scalar
from pipeline.sampling.sampler import sample
from pipeline.sampling.tensor_store import open_store
from pipeline.simulate.simulator import simulate
from pipeline.staging.prepare import prepare
from pipeline.views.animate import load_scene, render

#: Steps (10 Hz) the demo's animation starts before the pictured sample's t0.
DEMO_LEAD_STEPS = 150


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
    pick = pick_interacting_sample(out / "staged")
    plot_prediction(out / "run", out / "staged", pick, out / "prediction.png")
    dataset, location, recording, t0 = pick.split(":")[:4]
    first = max(int(t0) - DEMO_LEAD_STEPS, 0)  # a minute around the picture's moment
    predictions = predict_recording(out / "run", out / "staged", dataset, location, recording)
    scene = load_scene(out / "staged", f"{location}/{recording}", first, first + 599, predictions)
    movie = render(scene, out / "animation.gif")
    return "\n".join([
        table,
        f"picture:   {out / 'prediction.png'} (val sample {pick})",
        f"animation: {movie} (recording {recording}, steps {scene.steps[0]}..{scene.steps[-1]})",
        f"run:       {out / 'run'} (config.json, best.pt, metrics.csv, curve.png)",
        f"next:      starnet evaluate {out / 'run'}",
        f"           starnet predict {out / 'run'}",
        f"           starnet query \"SELECT count(*) FROM samples\" --data {out / 'staged'}",
    ])


#: The demo's picked sample: a turn of at least this much over the future (rad), else a target
#: braking by this much (m/s) with another agent this near (m) at t0; moving at least this fast.
PICK_TURN_RAD, PICK_BRAKE_MPS, PICK_NEAR_M, PICK_MIN_SPEED_MPS = np.pi / 4, 2.0, 20.0, 2.0


def pick_interacting_sample(data: Path) -> str:
    """The sample_id of the val sample the demo draws: one where the map and the other agents
    matter. Among the val samples with map vectors and at least one other agent present at t0
    that move (v0 >= PICK_MIN_SPEED_MPS), the turns (heading change over the future >=
    PICK_TURN_RAD) come first, then the targets braking by PICK_BRAKE_MPS or more with another
    agent within PICK_NEAR_M at t0, then the rest of them (then every val sample); of the first
    such group that is not empty, the one whose constant-velocity final error is largest (the
    first on a tie). Reads the store's arrays only: deterministic and cheap."""
    path = Path(data) / "store" / "val"
    _meta, arrays = open_store(path)
    v = np.stack([scalar(arrays, "vx0_local"), scalar(arrays, "vy0_local")], axis=-1)
    future = decoded(arrays, "future")
    error = np.linalg.norm(future[:, -1] - cv.predict(v, future.shape[1])[:, 0, -1], axis=-1)
    others = np.asarray(arrays["tracks_mask"][:, :, -1] > 0)  # present at t0
    others &= np.arange(others.shape[1])[None] < np.asarray(arrays["context_rows"])[:, None].astype(int)
    others[:, 0] = False  # the target itself
    at_t0 = decoded(arrays, "tracks_xy")[:, :, -1]
    nearest = np.where(others, np.linalg.norm(at_t0, axis=-1), np.inf).min(axis=1)
    turn = np.abs(np.angle(np.exp(1j * scalar(arrays, "heading_end_local"))))
    braking = scalar(arrays, "v0") - scalar(arrays, "speed_end")
    eligible = (others.any(axis=1) & (np.asarray(arrays["map_kind"]) >= 0).any(axis=1)
                & (scalar(arrays, "v0") >= PICK_MIN_SPEED_MPS))
    groups = (eligible & (turn >= PICK_TURN_RAD),
              eligible & (braking >= PICK_BRAKE_MPS) & (nearest <= PICK_NEAR_M),
              eligible, np.ones_like(eligible))
    chosen = next(g for g in groups if g.any())
    ids = pq.read_table(path / "index.parquet", columns=["sample_id"])["sample_id"]
    return ids[int(np.argmax(np.where(chosen, error, -np.inf)))].as_py()
