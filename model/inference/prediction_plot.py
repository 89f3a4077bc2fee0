"""``starnet plot RUN SAMPLE_ID``: a run's predicted modes (with probabilities) over the map and
the ground truth, in the target's local frame.

The recorded future is drawn above the modes (black, dashed, white outline); constant velocity
is its own line; the modes are listed by probability (mode 1: the most likely), in Okabe-Ito
colours, line width and opacity by probability. The view frames what moves (the target's past
and future, the modes, constant velocity and the other agents' tracks) and the legend lists
only what is drawn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from model.baselines import cv
from model.data import StoreDataset
from model.inference.predict import open_run_split, predict
from model.run import load_run
from pipeline.errors import InputError
from pipeline.views.animate import MODE_COLOURS
from pipeline.views.sample_plot import draw_agent_boxes, draw_local, finish_axes, map_handles, sample_row, square_view

#: Constant velocity's line: neutral, dash-dotted, under the truth and the modes.
CV_STYLE = dict(color="0.35", lw=1.6, ls=(0, (6, 2, 1.5, 2)))


def find_sample(data: Path, sample_id: str) -> tuple[Path, int]:
    """(store folder, row) of a sample id in any split's store."""
    for store in sorted((Path(data) / "store").glob("*")):
        index = store / "index.parquet"
        if index.is_file():
            ids = pq.read_table(index, columns=["sample_id"])["sample_id"].to_pylist()
            if sample_id in ids:
                return store, ids.index(sample_id)
    raise InputError(sample_id, f"not found in the tensor stores under {Path(data) / 'store'}")


def draw_prediction(ax, run: Path, data: Path, sample_id: str) -> None:
    """Draw a run's modes for one sample into ``ax`` over its map, agents and truth, with
    constant velocity (view, labels and legend included)."""
    store, row = find_sample(data, sample_id)
    model, config = load_run(run)
    source = open_run_split(config.model, config.model_config, store, run)
    ds = StoreDataset(store, joint_rows=source.joint)  # draw what the model reads
    batch = ds.__getitems__([row])
    if source.joint:  # the scene whose virtual ego this sample is
        scenes = np.flatnonzero(source.rows[:, 0] == row)
        if not len(scenes):
            raise InputError(sample_id, "is no joint scene's virtual ego (sample with --joint)")
        pred, prob = predict(model, source, scenes[:1])
    else:
        pred, prob = predict(model, ds, np.array([row]))
    gt = batch.future[0].numpy()
    handles, points = draw_local(ax, batch.tracks[0].numpy(), gt, batch.map[0].numpy())
    sample = sample_row(data, sample_id)  # the agents of its context (joint runs: and its joint rows) at t0
    joint_rows = sample["num_joint_only"] if source.joint else 0
    boxes = draw_agent_boxes(ax, data, sample, 1 + sample["num_neighbours"] + joint_rows)
    handles["past"].set_label("target: past 2.5 s")
    handles["future"].set_label("recorded future 3 s")
    velocity = np.array([[sample["vx0_local"], sample["vy0_local"]]], dtype=float)
    line = cv.predict(velocity, gt.shape[0])[0, 0]
    (cv_line,) = ax.plot(line[:, 0], line[:, 1], **CV_STYLE, zorder=5,
                         label=f"constant velocity: FDE {np.linalg.norm(line[-1] - gt[-1]):.2f} m")
    legend = [handles["past"], handles["future"], cv_line]
    order = np.argsort(-prob[0], kind="stable")
    top = float(prob[0, order[0]])
    for rank, k in enumerate(order):  # mode 1: the most likely, drawn on top of the others
        p, pk = pred[0, k], float(prob[0, k])
        colour = MODE_COLOURS[rank % len(MODE_COLOURS)]
        err = float(np.linalg.norm(p - gt, axis=-1).mean())
        (mode_line,) = ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.2 + 3.0 * pk, alpha=0.5 + 0.5 * pk / top,
                               solid_capstyle="round", zorder=7 - 0.01 * rank,
                               label=f"mode {rank + 1}: p = {pk:.2f}, ADE {err:.2f} m")
        ax.scatter(p[-1:, 0], p[-1:, 1], s=22 + 40 * pk, color=colour, edgecolor="w", linewidths=0.8,
                   zorder=7.5 - 0.01 * rank)
        legend.append(mode_line)
        points.append(p)
    if "neighbours" in handles:
        handles["neighbours"].set_label("other agents' past")
        legend.append(handles["neighbours"])
    legend += boxes + map_handles(handles)  # one patch per class drawn
    finish_axes(ax, f"{config.model} ({Path(run).name}) on {sample_id}", square_view([*points, line]), legend)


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

    fig, ax = plt.subplots(figsize=(9.5, 6.5))
    try:
        draw_prediction(ax, run, data, sample_id)
        fig.savefig(png, dpi=100, bbox_inches="tight")
    finally:
        plt.close(fig)
