"""Pictures of samples (``starnet sample show``): what the model sees, in the target's frame.

A joint sample is drawn in its virtual ego's frame with every candidate: each candidate's own
context is mapped back to the map frame through its (x0, y0, psi0) and into the ego's frame.
The view frames what moves (the tracks drawn, a margin, square; see :func:`square_view`) and
the legend lists only what is drawn, one entry per kind of thing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from pipeline.config import SampleConfig
from pipeline.errors import InputError
from pipeline.frames import to_global, to_local
from pipeline.geometry import box_corners
from pipeline.infra.partitions import find
from pipeline.maps.vectorize import KINDS
from pipeline.sampling.layout import decode_map, decode_tracks, metres32, row_arrays
from pipeline.views.animate import CLASS_COLOURS, OKABE_ITO, agent_sizes, outlined

KIND_STYLE = {"road_boundary": dict(color="0.2", lw=1.4), "centerline": dict(color="0.68", lw=0.8, ls=(0, (5, 3)))}
#: The recorded (true) path: the past solid, the future dashed, drawn above every prediction.
TRUTH_COLOUR = OKABE_ITO["black"]
#: A joint sample's candidates after its virtual ego (which is drawn in TRUTH_COLOUR).
CANDIDATE_COLOURS = [OKABE_ITO[k] for k in ("blue", "vermillion", "green", "purple", "orange", "sky_blue",
                                             "yellow")]
NEIGHBOUR_STYLE = dict(color="0.5", lw=1.0, alpha=0.9)
#: The view: at least this many metres across, and this margin around what it frames.
MIN_SPAN_M, MARGIN_M = 30.0, 4.0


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


def square_view(points: list[np.ndarray], margin: float = MARGIN_M, min_span: float = MIN_SPAN_M
                ) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1): the square around ``points`` (arrays of (P, 2); non-finite rows left out)
    with ``margin`` metres on each side, at least ``min_span`` across."""
    xy = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in points] or [np.zeros((1, 2))])
    xy = xy[np.isfinite(xy).all(axis=1)]
    if not len(xy):
        xy = np.zeros((1, 2))
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2 + margin, min_span / 2)
    return float(centre[0] - half), float(centre[0] + half), float(centre[1] - half), float(centre[1] + half)


def draw_truth(ax, past: np.ndarray, future: np.ndarray, colour: str = TRUTH_COLOUR, lw: float = 2.0,
               zorder: float = 8.0) -> tuple:
    """A target's recorded past (solid) and future (dashed, with a white outline so that it shows
    over the modes it is drawn above); returns the two lines."""
    (p,) = ax.plot(past[:, 0], past[:, 1], color=colour, lw=lw + 0.4, zorder=zorder, solid_capstyle="round",
                   path_effects=outlined(lw + 2.4))
    ax.scatter(past[-1:, 0], past[-1:, 1], s=36, color=colour, edgecolor="w", linewidths=1.0, zorder=zorder + 0.1)
    (f,) = ax.plot(future[:, 0], future[:, 1], color=colour, lw=lw, ls=(0, (3.5, 1.8)), zorder=zorder,
                   path_effects=outlined(lw + 2.4))
    return p, f


def draw_local(ax, tracks: np.ndarray, future: np.ndarray, map_vectors: np.ndarray | None, colour: str = TRUTH_COLOUR,
               place=lambda xy: xy) -> tuple[dict, list[np.ndarray]]:
    """Draw one context from arrays: tracks (N, 3, H), future (F, 2), map (Q, L, 4 + kinds) or None.

    ``place`` maps (P, 2) local points into the picture's frame. Returns the legend's handles of
    what it drew (keys "past", "future", "neighbours" where any, each map kind present) and the
    points a view should frame (the target's past and future, the neighbours' present steps).
    """
    handles: dict = {}
    if map_vectors is not None:
        for c in range(map_vectors.shape[0]):
            valid = map_vectors[c, :, 4:].sum(-1) > 0.5
            if not valid.any():
                continue
            kind = KINDS[int(map_vectors[c, 0, 4:].argmax())]
            seg = place(map_vectors[c, valid, :4].reshape(-1, 2)).reshape(-1, 4)
            pts = np.concatenate([seg[:, :2], seg[-1:, 2:]])
            (line,) = ax.plot(pts[:, 0], pts[:, 1], **KIND_STYLE[kind], zorder=1)
            handles.setdefault(kind, line)
    points = []
    for a in range(1, tracks.shape[0]):
        present = tracks[a, 2] > 0.5
        if present.any():
            xy = place(tracks[a, :2].T[present])
            (line,) = ax.plot(xy[:, 0], xy[:, 1], **NEIGHBOUR_STYLE, zorder=2)
            handles.setdefault("neighbours", line)
            points.append(xy)
    past, fut = place(tracks[0, :2].T[tracks[0, 2] > 0.5]), place(future)
    handles["past"], handles["future"] = draw_truth(ax, past, fut, colour)
    return handles, [past, fut, *points]


def draw_agent_boxes(ax, data: Path, row: dict, rows: int, place=lambda xy: xy) -> list:
    """The first ``rows`` agents of a sample (``row``: its samples-table row; the target first) as
    oriented boxes at t0, coloured by class, from the staged tracks (sizes and headings the
    sample does not store). ``place`` maps (P, 2) points of the sample's local frame. Returns a
    legend patch per class drawn."""
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Patch

    dataset, location, recording = _parse(row["sample_id"])
    ids = [i for i in row["neighbour_ids"][:rows] if i >= 0]
    files = find(data, "tracks", dataset, location, name=recording)
    if not files or not ids:
        return []
    at_t0 = pl.read_parquet(files[0], glob=False).filter((pl.col("step") == row["t0_step"])
                                                         & pl.col("track_id").is_in(ids))
    length, width = agent_sizes(at_t0)
    corners = box_corners(at_t0["x"].to_numpy(), at_t0["y"].to_numpy(), at_t0["heading"].to_numpy(), length, width)
    local = to_local(corners.reshape(1, -1, 2), np.array([[row["x0"], row["y0"]]]), np.array([row["psi0"]]))
    boxes = place(local.reshape(-1, 2)).reshape(-1, 4, 2)
    classes = at_t0["agent_class"].to_list()
    ax.add_collection(PolyCollection(list(boxes), facecolors=[CLASS_COLOURS.get(c, "0.5") for c in classes],
                                     edgecolors="k", linewidths=0.6, alpha=0.85, zorder=4.5))
    return [Patch(facecolor=CLASS_COLOURS.get(c, "0.5"), edgecolor="k", alpha=0.85,
                  label=f"{c.replace('_', '/')} at t0") for c in dict.fromkeys(classes)]


def map_handles(handles: dict) -> list:
    """The legend entries of the map kinds drawn (in KINDS order), labelled."""
    out = []
    for kind in KINDS:
        if kind in handles:
            handles[kind].set_label(kind.replace("_", " "))
            out.append(handles[kind])
    return out


def finish_axes(ax, title: str, view: tuple[float, float, float, float], handles: list,
                xlabel: str = "x (m, along the target's heading at t0)") -> None:
    """Labels, the view and a legend of exactly ``handles`` (each labelled), outside the axes."""
    ax.set_aspect("equal")
    ax.set_xlim(view[0], view[1])
    ax.set_ylim(view[2], view[3])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
              borderaxespad=0.0, handlelength=2.6)


def _draw_sample(ax, data: Path, row: dict, cfg: SampleConfig, frame: tuple[np.ndarray, float] | None,
                 colour: str, draw_map: bool) -> tuple[dict, list, list[np.ndarray]]:
    own = (np.array([[row["x0"], row["y0"]]]), np.array([row["psi0"]]))
    arrays = row_arrays(row, cfg)

    def place(xy: np.ndarray) -> np.ndarray:
        if frame is None:
            return xy
        g = to_global(xy.reshape(1, -1, 2), *own)
        return to_local(g, frame[0][None], np.array([frame[1]])).reshape(xy.shape)

    map_vectors = decode_map(arrays, len(KINDS))[0][0] if draw_map else None
    handles, points = draw_local(ax, decode_tracks(arrays, joint_rows=True)[0], metres32(arrays, "future")[0],
                                 map_vectors, colour, place)
    boxes = draw_agent_boxes(ax, data, row, 1 + row["num_neighbours"] + row["num_joint_only"], place)
    return handles, boxes, points


def _merge_classes(patches: list) -> list:
    """One patch per class (the first of each label)."""
    first: dict = {}
    for patch in patches:
        first.setdefault(patch.get_label(), patch)
    return list(first.values())


def draw_sample(ax, data: Path, sample_id: str, cfg: SampleConfig | None = None) -> None:
    """Draw one single-agent or joint sample into ``ax`` (view, labels and legend included)."""
    from matplotlib.lines import Line2D

    cfg = cfg or SampleConfig()
    is_joint = sample_id.rsplit(":", 1)[-1].startswith("j")
    if is_joint:
        joint = _rows(data, "joint_samples", "joint_id", [sample_id]).row(0, named=True)
        ids = joint["candidate_sample_ids"]
        rows = {r["sample_id"]: r for r in _rows(data, "samples", "sample_id", ids).iter_rows(named=True)}
        ego = rows[ids[0]]
        frame = (np.array([ego["x0"], ego["y0"]]), float(ego["psi0"]))
        merged, boxes, points = {}, [], []
        for k, sid in enumerate(ids):
            colour = TRUTH_COLOUR if k == 0 else CANDIDATE_COLOURS[(k - 1) % len(CANDIDATE_COLOURS)]
            handles, own_boxes, own_points = _draw_sample(ax, data, rows[sid], cfg, frame, colour, k == 0)
            boxes += own_boxes
            points += own_points
            for key, h in handles.items():
                merged.setdefault(key, h)
            if k:  # a candidate's id beside its position at t0
                at = handles["past"].get_xydata()[-1]
                ax.annotate(sid.rsplit(":", 1)[-1], at, xytext=(4, 4), textcoords="offset points", fontsize=8,
                            color=colour, zorder=9, path_effects=outlined(2.5), clip_on=True)
        merged["past"].set_label(f"virtual ego {ids[0].rsplit(':', 1)[-1]}: past 2.5 s, future 3 s dashed")
        legend = [merged["past"]]
        if len(ids) > 1:
            legend.append(Line2D([], [], color=CANDIDATE_COLOURS[0], lw=2.2,
                                 label=f"{len(ids) - 1} candidates (a colour each, id at t0): past, future dashed"))
        title = f"joint sample {sample_id}: K = {joint['k']} candidates, virtual ego {joint['virtual_ego']}"
        handles = merged
    else:
        row = sample_row(data, sample_id)
        handles, boxes, points = _draw_sample(ax, data, row, cfg, None, TRUTH_COLOUR, True)
        handles["past"].set_label("target: past 2.5 s")
        handles["future"].set_label("target: recorded future 3 s")
        legend = [handles["past"], handles["future"]]
        n = row["num_neighbours"]
        title = (f"{sample_id}: {n} neighbour{'' if n == 1 else 's'}, {row['num_polylines']} polyline chunks, "
                 f"v0 {row['v0']:.1f} m/s")
    if "neighbours" in handles:
        handles["neighbours"].set_label("other agents' past")
        legend.append(handles["neighbours"])
    legend += _merge_classes(boxes) + map_handles(handles)
    who = "the virtual ego's" if is_joint else "the target's"
    finish_axes(ax, title, square_view(points), legend, f"x (m, along {who} heading at t0)")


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

    fig, ax = plt.subplots(figsize=(9.5, 6.5))
    draw_sample(ax, data, sample_id, cfg)
    fig.savefig(png, dpi=100, bbox_inches="tight")
    plt.close(fig)
