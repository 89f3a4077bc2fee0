"""``starnet plot RUN SAMPLE_ID``: a run's predicted modes (with probabilities) over the map and
the ground truth, in the target's local frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from model.data import JointStoreDataset, StoreDataset
from model.predict import open_run_split, predict
from model.run import load_run
from pipeline.errors import InputError
from pipeline.plot import draw_agent_boxes, draw_local, finish_axes, sample_row

MODE_COLOURS = ["#d62728", "#9467bd", "#2ca02c", "#8c564b", "#e377c2", "#17becf"]


def find_sample(data: Path, sample_id: str) -> tuple[Path, int]:
    """(store folder, row) of a sample id in any split's store."""
    for store in sorted((Path(data) / "store").glob("*")):
        index = store / "index.parquet"
        if index.is_file():
            ids = pq.read_table(index, columns=["sample_id"])["sample_id"].to_pylist()
            if sample_id in ids:
                return store, ids.index(sample_id)
    raise InputError(sample_id, f"not found in the tensor stores under {Path(data) / 'store'}")


def plot_prediction(run: Path, data: Path, sample_id: str, png: Path) -> None:
    """Write a PNG of a run's predicted modes for one sample, over the map, with the truth.

    >>> sample_id = starnet.query(data, "SELECT sample_id FROM samples WHERE split = 'val' LIMIT 1")[0, 0]
    >>> starnet.plot_prediction(run, data, sample_id, tmp / "prediction.png")
    >>> (tmp / "prediction.png").stat().st_size > 10_000
    True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    store, row = find_sample(data, sample_id)
    model, config = load_run(run)
    source = open_run_split(config.model, config.model_config, store, run)
    ds = StoreDataset(store, joint_rows=isinstance(source, JointStoreDataset))  # draw what the model reads
    batch = ds.__getitems__([row])
    if isinstance(source, JointStoreDataset):  # the scene whose virtual ego this sample is
        scenes = np.flatnonzero(source.rows[:, 0] == row)
        if not len(scenes):
            raise InputError(sample_id, "is no joint scene's virtual ego (sample with --joint)")
        pred, prob = predict(model, source, scenes[:1])
    else:
        pred, prob = predict(model, ds, np.array([row]))
    fig, ax = plt.subplots(figsize=(8, 8))
    draw_local(ax, batch["tracks"][0].numpy(), batch["future"][0].numpy(), batch["map"][0].numpy(), "#1f77b4",
               "target")
    sample = sample_row(data, sample_id)  # the agents of its context (joint runs: and its joint rows) at t0
    joint_rows = sample["num_joint_only"] if isinstance(source, JointStoreDataset) else 0
    draw_agent_boxes(ax, data, sample, 1 + sample["num_neighbours"] + joint_rows)
    gt = batch["future"][0].numpy()
    for k in np.argsort(-prob[0]):
        p = pred[0, k]
        err = float(np.linalg.norm(p - gt, axis=-1).mean())
        ax.plot(p[:, 0], p[:, 1], color=MODE_COLOURS[k % len(MODE_COLOURS)], lw=1.8, zorder=6,
                label=f"mode {k + 1}: p = {prob[0, k]:.2f}, ADE {err:.2f} m")
        ax.scatter(p[-1:, 0], p[-1:, 1], s=25, color=MODE_COLOURS[k % len(MODE_COLOURS)], zorder=7)
    finish_axes(ax, f"{config.model} ({Path(run).name}) on {sample_id}", 40.0)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
