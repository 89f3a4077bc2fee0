"""Pictures of samples (``starnet sample show``): what the model sees, in the target's frame.

A joint sample is drawn in its virtual ego's frame with every candidate: each candidate's own
context is mapped back to the map frame through its (x0, y0, psi0) and into the ego's frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from pipeline.config import SampleConfig
from pipeline.errors import InputError
from pipeline.frames import to_global, to_local
from pipeline.partitions import find
from pipeline.vectorize import KINDS

KIND_STYLE = {"road_boundary": dict(color="0.25", lw=1.4), "centerline": dict(color="#7fb3d5", lw=0.8, ls="--")}
CANDIDATE_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"]


def _parse(sample_id: str) -> tuple[str, str, str]:
    parts = sample_id.split(":")
    if len(parts) != 5:
        raise InputError(sample_id, "not a sample id (dataset:location:recording:t0_step:track_id, 'j' before "
                                    "the track id for a joint sample)")
    return parts[0], parts[1], parts[2]


def _rows(data: Path, table: str, column: str, ids: list[str]) -> pl.DataFrame:
    dataset, location, recording = _parse(ids[0])
    files = find(data, table, dataset, location, name=recording)
    if not files:
        raise InputError(data, f"no {table} shard for {dataset}/{location}/{recording} (run 'starnet sample"
                               f"{' --joint' if table == 'joint_samples' else ''}')")
    df = pl.concat([pl.read_parquet(f, glob=False) for f in files]).filter(pl.col(column).is_in(ids))
    missing = set(ids) - set(df[column].to_list())
    if missing:
        raise InputError(sorted(missing)[0], f"not found in {table}")
    return df


def sample_row(data: Path, sample_id: str) -> dict:
    """A single-agent sample's row of the samples table."""
    return _rows(data, "samples", "sample_id", [sample_id]).row(0, named=True)


def draw_local(ax, tracks: np.ndarray, future: np.ndarray, map_vectors: np.ndarray | None, colour: str,
               label: str, place=lambda xy: xy) -> None:
    """Draw one context from arrays: tracks (N, 3, H), future (F, 2), map (Q, L, 4 + kinds) or None.

    ``place`` maps (P, 2) local points into the picture's frame.
    """
    if map_vectors is not None:
        for c in range(map_vectors.shape[0]):
            valid = map_vectors[c, :, 4:].sum(-1) > 0.5
            if not valid.any():
                continue
            kind = KINDS[int(map_vectors[c, 0, 4:].argmax())]
            seg = place(map_vectors[c, valid, :4].reshape(-1, 2)).reshape(-1, 4)
            pts = np.concatenate([seg[:, :2], seg[-1:, 2:]])
            ax.plot(pts[:, 0], pts[:, 1], **KIND_STYLE[kind], zorder=1)
    for a in range(1, tracks.shape[0]):
        present = tracks[a, 2] > 0.5
        if present.any():
            xy = place(tracks[a, :2].T[present])
            ax.plot(xy[:, 0], xy[:, 1], color="#e6a04c", lw=1.0, alpha=0.8, zorder=2)
            ax.scatter(xy[-1:, 0], xy[-1:, 1], s=10, color="#e6a04c", zorder=3)
    past = place(tracks[0, :2].T)
    fut = place(future)
    ax.plot(past[:, 0], past[:, 1], color=colour, lw=2.2, zorder=4, label=f"{label} past")
    ax.plot(fut[:, 0], fut[:, 1], color=colour, lw=1.6, ls=":", zorder=4, label=f"{label} future (3 s)")
    ax.scatter(past[-1:, 0], past[-1:, 1], s=40, color=colour, edgecolor="k", zorder=5)


def draw_agent_boxes(ax, data: Path, row: dict, rows: int, place=lambda xy: xy) -> None:
    """The first ``rows`` agents of a sample (``row``: its samples-table row; the target first) as
    oriented boxes at t0, coloured by class, from the staged tracks (sizes and headings the
    sample does not store). ``place`` maps (P, 2) points of the sample's local frame."""
    from matplotlib.collections import PolyCollection

    from pipeline.animate import CLASS_COLOURS, agent_sizes
    from pipeline.geometry import box_corners

    dataset, location, recording = _parse(row["sample_id"])
    ids = [i for i in row["neighbour_ids"][:rows] if i >= 0]
    files = find(data, "tracks", dataset, location, name=recording)
    if not files or not ids:
        return
    at_t0 = pl.read_parquet(files[0], glob=False).filter((pl.col("step") == row["t0_step"])
                                                         & pl.col("track_id").is_in(ids))
    length, width = agent_sizes(at_t0)
    corners = box_corners(at_t0["x"].to_numpy(), at_t0["y"].to_numpy(), at_t0["heading"].to_numpy(), length, width)
    local = to_local(corners.reshape(1, -1, 2), np.array([[row["x0"], row["y0"]]]), np.array([row["psi0"]]))
    boxes = place(local.reshape(-1, 2)).reshape(-1, 4, 2)
    colours = [CLASS_COLOURS.get(c, "0.5") for c in at_t0["agent_class"].to_list()]
    ax.add_collection(PolyCollection(list(boxes), facecolors=colours, edgecolors="k", linewidths=0.6, alpha=0.8,
                                     zorder=4.5))


def finish_axes(ax, title: str, radius: float) -> None:
    ax.plot([], [], color="#e6a04c", label="neighbours' past (padding not drawn)")
    ax.fill([], [], facecolor="#4c72b0", edgecolor="k", alpha=0.8, label="agents at t0 (oriented boxes, by class)")
    for kind, style in KIND_STYLE.items():
        ax.plot([], [], **style, label=kind.replace("_", " "))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, along the heading at t0)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="lower left", fontsize=7)
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius, radius)


def _draw_sample(ax, data: Path, row: dict, cfg: SampleConfig, frame: tuple[np.ndarray, float] | None,
                 colour: str, draw_map: bool, label: str) -> None:
    n, h, f, q, l_ = cfg.max_agents, cfg.history, cfg.future, cfg.max_chunks, cfg.chunk_vectors
    own = (np.array([[row["x0"], row["y0"]]]), np.array([row["psi0"]]))

    def place(xy: np.ndarray) -> np.ndarray:
        if frame is None:
            return xy
        g = to_global(xy.reshape(1, -1, 2), *own)
        return to_local(g, frame[0][None], np.array([frame[1]])).reshape(xy.shape)

    map_vectors = np.asarray(row["map"]).reshape(q, l_, 4 + len(KINDS)) if draw_map else None
    draw_local(ax, np.asarray(row["tracks"]).reshape(n, 3, h), np.asarray(row["future"]).reshape(f, 2),
               map_vectors, colour, label, place)
    draw_agent_boxes(ax, data, row, 1 + row["num_neighbours"] + row["num_joint_only"], place)


def plot_sample(data: Path, sample_id: str, png: Path, cfg: SampleConfig | None = None) -> None:
    """Write a PNG of one single-agent or joint sample.

    >>> sample_id = starnet.query(data, "SELECT joint_id FROM joint_samples WHERE k > 2 LIMIT 1")[0, 0]
    >>> starnet.plot_sample(data, sample_id, tmp / "scene.png")
    >>> (tmp / "scene.png").stat().st_size > 10_000
    True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = cfg or SampleConfig()
    is_joint = sample_id.rsplit(":", 1)[-1].startswith("j")
    fig, ax = plt.subplots(figsize=(8, 8))
    if is_joint:
        joint = _rows(data, "joint_samples", "joint_id", [sample_id]).row(0, named=True)
        ids = joint["candidate_sample_ids"]
        rows = {r["sample_id"]: r for r in _rows(data, "samples", "sample_id", ids).iter_rows(named=True)}
        ego = rows[ids[0]]
        frame = (np.array([ego["x0"], ego["y0"]]), float(ego["psi0"]))
        for k, sid in enumerate(ids):
            _draw_sample(ax, data, rows[sid], cfg, frame, CANDIDATE_COLOURS[k % 8], k == 0,
                         f"{'ego' if k == 0 else 'candidate'} {sid.rsplit(':', 1)[-1]}")
        title = f"joint sample {sample_id}: K = {joint['k']} candidates, virtual ego {joint['virtual_ego']}"
    else:
        row = sample_row(data, sample_id)
        _draw_sample(ax, data, row, cfg, None, CANDIDATE_COLOURS[0], True, "target")
        title = (f"{sample_id}: {row['num_neighbours']} neighbours, {row['num_polylines']} polyline chunks, "
                 f"v0 {row['v0']:.1f} m/s")
    finish_axes(ax, title, cfg.agent_radius_m)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
