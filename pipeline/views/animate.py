"""``starnet animate``: a recording as a moving picture, in the map frame.

Each frame is one 10 Hz step. It shows the map (lanelet borders, centrelines, road boundaries,
crosswalks), every agent as an oriented box coloured by its class (vehicles in greys, so that
the predictions stand out), with its id and a trail of its past. Given a ``predictions`` table
of the recording (``starnet predict``, or the model side computing it on the fly), each target's
modes from the latest t0 are drawn too, ranked by probability (colour by rank, line width by
probability), with the recorded future dashed above them. The view frames where the vehicles
are over the shown steps (or the path of the track ``follow`` names), within the map's extent.
GIF (Pillow, always there with matplotlib), self-contained HTML (matplotlib's JavaScript
player) or MP4 (only where ffmpeg exists).
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.errors import InputError
from pipeline.geometry import box_corners
from pipeline.infra.partitions import Partition, table_files
from pipeline.infra.store import atomic_path, sweep_dead_temporaries

#: Okabe & Ito's colour-blind safe palette.
OKABE_ITO = {"black": "#000000", "orange": "#E69F00", "sky_blue": "#56B4E9", "green": "#009E73",
             "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00", "purple": "#CC79A7"}
#: Agent class -> box colour: vehicles (the prediction targets) in neutral greys, the others in
#: Okabe-Ito colours that no mode uses first.
CLASS_COLOURS = {"car": "0.80", "van": "0.64", "truck_bus": "0.48", "motorcycle": OKABE_ITO["orange"],
                 "bicycle": OKABE_ITO["yellow"], "pedestrian": OKABE_ITO["purple"]}
#: Predicted modes by rank (most likely first): Okabe-Ito, the first three apart from every class colour.
MODE_COLOURS = tuple(OKABE_ITO[k] for k in ("vermillion", "blue", "green", "sky_blue", "orange", "purple"))
VEHICLES = ("car", "van", "truck_bus", "motorcycle")
TRAIL_COLOUR = "0.45"  # vehicles' trails (the others': their class colour)
#: Drawn size (m) of an agent whose size is unknown (INTERACTION's pedestrians and bicycles).
UNKNOWN_SIZE = {"pedestrian": (0.6, 0.6), "bicycle": (1.8, 0.6)}
FORMATS = (".gif", ".html", ".mp4")
TRAIL_STEPS = 25  # the model's past: 2.5 s
#: The view: the central share of the vehicles' positions (percentiles), a margin, a minimum span (m).
VIEW_PERCENTILES, VIEW_MARGIN_M, VIEW_MIN_SPAN_M = (5.0, 95.0), 10.0, 40.0
#: The least and the greatest height / width of the view (before the map's bounding box cuts it).
VIEW_ASPECTS = (0.5, 1.5)
#: Frames' resolution (dots per inch) and width (inches).
DPI, WIDTH_IN = 100, 7.5
#: Inches below the axes: their tick labels and x label, then each row of the legend.
AXIS_LABELS_IN, LEGEND_ROW_IN = 0.65, 0.25


def outlined(width: float, colour: str = "w") -> list:
    """Path effects drawing a ``width``-point outline under a line or a text (ids over the map)."""
    from matplotlib import patheffects

    return [patheffects.withStroke(linewidth=width, foreground=colour)]


@dataclass(frozen=True)
class Scene:
    """One recording's steps to draw: its tracks (those steps), map and predictions (or None)."""

    tracks: pl.DataFrame
    lanelets: pl.DataFrame
    polylines: pl.DataFrame
    predictions: pl.DataFrame | None
    steps: np.ndarray
    title: str
    follow: str | None = None


def find_recording(data: Path, recording: str) -> tuple[str, str, str]:
    """(dataset, location, recording) of ``recording`` (``RECORDING`` when its name is unique in
    the staged data, else ``LOCATION/RECORDING``)."""
    recs = pl.read_parquet(table_files(data, "recordings"), hive_partitioning=True, glob=False)
    location, _, name = recording.rpartition("/")
    hits = recs.filter((pl.col("recording") == name) & ((pl.col("location") == location) if location else True))
    if hits.height == 1:
        return hits["dataset"][0], hits["location"][0], name
    if not hits.height:
        raise InputError(recording, f"no staged recording of that name in {data}")
    options = ", ".join(f"{loc}/{name}" for loc in hits["location"].to_list()[:4])
    raise InputError(recording, f"{hits.height} staged recordings have that name: name one as LOCATION/RECORDING "
                                f"(e.g. {options})")


def load_scene(data: Path, recording: str, first: int | None, last: int | None,
               predictions: pl.DataFrame | None, follow: str | None = None) -> Scene:
    """The recording's tracks between steps ``first`` and ``last`` (default: its first minute);
    ``follow``: the track_id whose path the view frames (one present in those steps)."""
    data = Path(data)
    dataset, location, name = find_recording(data, recording)
    tracks = pl.read_parquet(data / Partition("tracks", dataset, location).file(name), glob=False)
    lo = int(tracks["step"].min()) if first is None else first
    hi = lo + 599 if last is None else last
    if hi < lo:
        raise InputError(f"--from {lo} --to {hi}", "the last step comes before the first")
    window = tracks.filter(pl.col("step").is_between(lo - TRAIL_STEPS, hi))
    steps = np.arange(max(lo, int(tracks["step"].min())), min(hi, int(tracks["step"].max())) + 1)
    if not len(steps):
        raise InputError(f"--from {lo} --to {hi}", f"outside the recording's steps {tracks['step'].min()}.."
                                                   f"{tracks['step'].max()}")
    lanelets = pl.read_parquet(data / Partition("lanelets", dataset, location).file("map"), glob=False)
    polylines = pl.read_parquet(data / Partition("polylines", dataset, location).file("map"), glob=False)
    if follow is not None and not window.filter(pl.col("step").is_between(steps[0], steps[-1])
                                                & (pl.col("track_id").cast(pl.String) == str(follow))).height:
        raise InputError(f"--follow {follow}", f"no such track in steps {steps[0]}..{steps[-1]}")
    if predictions is not None:
        predictions = predictions.filter(pl.col("recording") == name)
    return Scene(window, lanelets, polylines, predictions, steps, f"{dataset} {location} {name}", follow)


def agent_sizes(frame: pl.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Each agent's length and width, the class's drawn size where the recording has none."""
    length, width = frame["length"].to_numpy().astype(float), frame["width"].to_numpy().astype(float)
    for cls, (dl, dw) in UNKNOWN_SIZE.items():
        unknown = (frame["agent_class"] == cls).to_numpy() & ~np.isfinite(length)
        length[unknown], width[unknown] = dl, dw
    length[~np.isfinite(length)], width[~np.isfinite(width)] = 4.5, 1.8
    return length, width


def _draw_map(ax, scene: Scene) -> None:
    """The map as a few collections (one artist each, so a frame redraws it fast)."""
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Polygon

    borders, centres, crosswalks = [], [], []
    for row in scene.lanelets.iter_rows(named=True):
        if row["subtype"] == "crosswalk":
            crosswalks.append(Polygon(np.column_stack([row["left_x"] + row["right_x"][::-1],
                                                       row["left_y"] + row["right_y"][::-1]]), closed=True))
            continue
        borders += [np.column_stack([row[f"{side}_x"], row[f"{side}_y"]]) for side in ("left", "right")]
        if row["drivable"]:
            centres.append(np.column_stack([row["center_x"], row["center_y"]]))
    boundaries = [np.column_stack([r["x"], r["y"]])
                  for r in scene.polylines.filter(pl.col("kind") == "road_boundary").iter_rows(named=True)]
    ax.add_collection(LineCollection(borders, colors="0.72", linewidths=0.6, zorder=1))
    ax.add_collection(LineCollection(centres, colors="#9ecae1", linewidths=0.5, linestyles=(0, (4, 4)), zorder=1))
    ax.add_collection(LineCollection(boundaries, colors="0.25", linewidths=1.2, zorder=1))
    if crosswalks:
        ax.add_collection(PatchCollection(crosswalks, facecolor="none", edgecolor="0.5", hatch="////",
                                          linewidths=0.5, zorder=1))


def map_bounds(scene: Scene) -> tuple[float, float, float, float] | None:
    """(x0, x1, y0, y1) of the map's lanelets and polylines; None without a map."""
    xs, ys = [], []
    for df, columns in ((scene.lanelets, ("left", "right", "center")), (scene.polylines, ("",))):
        for c in columns:
            x, y = (f"{c}_x", f"{c}_y") if c else ("x", "y")
            if df.height and x in df.columns:
                xs.append(df[x].explode().drop_nulls().to_numpy())
                ys.append(df[y].explode().drop_nulls().to_numpy())
    x, y = np.concatenate(xs or [np.zeros(0)]), np.concatenate(ys or [np.zeros(0)])
    if not len(x):
        return None
    return float(x.min()), float(x.max()), float(y.min()), float(y.max())


def view(scene: Scene) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the frames: the followed track's path over the shown steps, else the
    central VIEW_PERCENTILES of the vehicles' positions over them (every agent's where there is
    no vehicle), VIEW_MARGIN_M around it, at least VIEW_MIN_SPAN_M each way; then intersected
    with the map's bounding box (nothing drawn past the map). The shorter side is widened to
    keep the height / width within VIEW_ASPECTS."""
    shown = scene.tracks.filter(pl.col("step").is_between(scene.steps[0], scene.steps[-1]))
    if scene.follow is not None:
        path = shown.filter(pl.col("track_id").cast(pl.String) == str(scene.follow))
        xy = np.column_stack([path["x"].to_numpy(), path["y"].to_numpy()])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
    else:
        vehicles = shown.filter(pl.col("agent_class").is_in(VEHICLES))
        agents = vehicles if vehicles.height else shown
        xy = np.column_stack([agents["x"].to_numpy(), agents["y"].to_numpy()])
        lo, hi = np.percentile(xy, VIEW_PERCENTILES, axis=0) if len(xy) else (np.zeros(2), np.zeros(2))
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2 + VIEW_MARGIN_M, VIEW_MIN_SPAN_M / 2)
    half[1] = max(half[1], VIEW_ASPECTS[0] * half[0])  # not a sliver: the shorter side widened
    half[0] = max(half[0], half[1] / VIEW_ASPECTS[1])
    x0, y0 = centre - half
    x1, y1 = centre + half
    bounds = map_bounds(scene)
    if bounds is not None:
        mx0, mx1, my0, my1 = bounds
        if max(x0, mx0) < min(x1, mx1) and max(y0, my0) < min(y1, my1):
            x0, x1, y0, y1 = max(x0, mx0), min(x1, mx1), max(y0, my0), min(y1, my1)
    return float(x0), float(x1), float(y0), float(y1)


def render(scene: Scene, out: Path, fps: int = 10) -> Path:
    """Write the animation (format by ``out``'s suffix), atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    if out.suffix not in FORMATS:
        raise InputError(out, f"unknown animation format {out.suffix!r}: {', '.join(FORMATS)}")
    if out.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise InputError(out, "MP4 needs ffmpeg, which is not installed here: write a .gif or .html instead")
    x0, x1, y0, y1 = view(scene)
    # WIDTH_IN across; the height follows the view's aspect, the legend gets a strip below, the clock above
    left, right, above = 0.1, 0.97, 0.35
    fig, ax = plt.subplots(figsize=(WIDTH_IN, 6.0), dpi=DPI)
    _draw_map(ax, scene)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map frame)")
    ax.set_ylabel("y (m)")
    artists = _Artists(ax, scene)
    legend = artists.legend()
    columns = min(len(legend), 4)
    fig.legend(handles=legend, loc="lower center", fontsize=9, ncol=columns, frameon=False,
               title="predicted modes ranked by probability, line width by probability" if artists.n_modes else None,
               title_fontsize=9)
    # the strip below: tick labels and x label, then the legend's rows (and title)
    strip = AXIS_LABELS_IN + LEGEND_ROW_IN * (-(-len(legend) // columns) + bool(artists.n_modes))
    high = min(max(WIDTH_IN * (right - left) * (y1 - y0) / (x1 - x0), 1.5), 10.0) + strip + above
    fig.set_size_inches(WIDTH_IN, high)
    fig.subplots_adjust(left=left, right=right, top=1 - above / high, bottom=strip / high)
    out.parent.mkdir(parents=True, exist_ok=True)
    sweep_dead_temporaries(out)
    tmp = atomic_path(out).with_suffix(out.suffix)
    try:
        ENCODERS[out.suffix](_frames(fig, ax, artists, scene.steps), tmp, fps)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return out


def _frames(fig, ax, artists: _Artists, steps: np.ndarray) -> Iterator:
    """PIL images of the frames: the static map, axes and legend drawn once, each frame's artists
    drawn over a copy of it (blitting: a frame costs its agents, not the whole figure)."""
    from PIL import Image

    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    size = canvas.get_width_height()
    for step in steps:
        canvas.restore_region(background)
        for artist in artists.update(int(step)):
            ax.draw_artist(artist)
        yield Image.frombuffer("RGBA", size, bytes(canvas.buffer_rgba())).convert("RGB")


def _gif(frames: Iterator, path: Path, fps: int) -> None:
    from PIL import Image

    quantized = [f.quantize(colors=96, method=Image.Quantize.FASTOCTREE) for f in frames]
    quantized[0].save(path, format="GIF", save_all=True, append_images=quantized[1:], duration=1000 // fps, loop=0)


def _html(frames: Iterator, path: Path, fps: int) -> None:
    """A self-contained page: the frames as embedded PNGs, a slider, play / pause (no server)."""
    import base64
    import io

    encoded = []
    for frame in frames:
        buf = io.BytesIO()
        frame.quantize(colors=96, method=2).save(buf, format="PNG")
        encoded.append(base64.b64encode(buf.getvalue()).decode("ascii"))
    path.write_text(HTML_PLAYER.replace("FRAMES", json.dumps(encoded)).replace("DELAY", str(1000 // fps)))


def _mp4(frames: Iterator, path: Path, fps: int) -> None:
    first = next(frames)
    w, h = first.size
    cmd = ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r",
           str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-f", "mp4",
           str(path)]
    with subprocess.Popen(cmd, stdin=subprocess.PIPE) as proc:
        for frame in itertools.chain([first], frames):
            proc.stdin.write(frame.tobytes())
        proc.stdin.close()
    if proc.returncode:
        raise InputError(path, f"ffmpeg failed (exit {proc.returncode})")


ENCODERS = {".gif": _gif, ".html": _html, ".mp4": _mp4}

HTML_PLAYER = """<!doctype html><html><head><meta charset="utf-8"><title>starnet animate</title></head>
<body style="font-family:sans-serif"><img id="f" style="max-width:100%"><br>
<button id="p">pause</button> <input id="s" type="range" min="0" value="0" style="width:70%"> <span id="n"></span>
<script>
const frames = FRAMES, img = document.getElementById("f"), slider = document.getElementById("s");
const label = document.getElementById("n"), button = document.getElementById("p");
slider.max = frames.length - 1; let i = 0, playing = true;
function show(k) { i = k; img.src = "data:image/png;base64," + frames[i]; slider.value = i;
                   label.textContent = (i + 1) + " / " + frames.length; }
slider.oninput = () => show(Number(slider.value));
button.onclick = () => { playing = !playing; button.textContent = playing ? "pause" : "play"; };
setInterval(() => { if (playing) show((i + 1) % frames.length); }, DELAY);
show(0);
</script></body></html>
"""


class _Artists:
    """The artists one frame changes: boxes, trails, ids, predicted modes, recorded futures."""

    def __init__(self, ax, scene: Scene) -> None:
        from matplotlib.collections import LineCollection, PolyCollection

        self.ax, self.scene = ax, scene
        self.by_step = {s: f for (s,), f in scene.tracks.partition_by("step", as_dict=True).items()}
        self.boxes = ax.add_collection(PolyCollection([], edgecolors="k", linewidths=0.6, zorder=4))
        self.trails = ax.add_collection(LineCollection([], linewidths=2.0, colors=TRAIL_COLOUR, alpha=0.5, zorder=3))
        self.modes = ax.add_collection(LineCollection([], zorder=5, capstyle="round"))
        self.truth = ax.add_collection(LineCollection([], colors="k", linewidths=1.4, linestyles=(0, (3, 1.6)),
                                                      zorder=6, path_effects=outlined(3.4)))
        self.ids: list = []
        self.clock = ax.set_title("", fontsize=9)
        self.t0s = np.array([]) if scene.predictions is None else np.unique(scene.predictions["t0_step"].to_numpy())
        self.n_modes = 0 if scene.predictions is None else scene.predictions["mode"].n_unique()
        self.drawn_t0: int | None = None

    def legend(self) -> list:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        scene = self.scene
        shown = scene.tracks.filter(pl.col("step").is_between(scene.steps[0], scene.steps[-1]))
        present = set(shown["agent_class"].unique().to_list())
        handles = [Patch(facecolor=c, edgecolor="k", label=k.replace("_", "/")) for k, c in CLASS_COLOURS.items()
                   if k in present]
        handles.append(Line2D([], [], color=TRAIL_COLOUR, lw=2, alpha=0.5,
                              label=f"trail: past {TRAIL_STEPS / 10:.1f} s"))
        handles += [Line2D([], [], color=MODE_COLOURS[r % len(MODE_COLOURS)], lw=2.5,
                           label=f"mode {r + 1}" + (" (most likely)" if r == 0 else "")) for r in range(self.n_modes)]
        if self.n_modes and scene.predictions["gt_x"].null_count() < scene.predictions.height:
            handles.append(Line2D([], [], color="k", lw=1.4, ls=(0, (3, 1.6)), path_effects=outlined(3.4),
                                  label="recorded future (3 s)"))
        return handles

    def update(self, step: int) -> list:
        frame = self.by_step.get(step, self.scene.tracks.clear())
        length, width = agent_sizes(frame)
        corners = box_corners(frame["x"].to_numpy(), frame["y"].to_numpy(), frame["heading"].to_numpy(),
                              length, width)
        self.boxes.set_verts(list(corners))
        self.boxes.set_facecolors([CLASS_COLOURS.get(c, "0.5") for c in frame["agent_class"].to_list()])
        past = self.scene.tracks.filter(pl.col("step").is_between(step - TRAIL_STEPS, step))
        groups = past.sort("step").partition_by("track_id")
        self.trails.set_segments([np.column_stack([g["x"].to_numpy(), g["y"].to_numpy()]) for g in groups])
        self.trails.set_colors([TRAIL_COLOUR if g["agent_class"][0] in VEHICLES else CLASS_COLOURS.get(
            g["agent_class"][0], TRAIL_COLOUR) for g in groups])
        self._label(frame)
        self._predictions(step)
        self.clock.set_text(f"{self.scene.title}   step {step} ({step / 10:.1f} s)")
        return [self.trails, self.boxes, self.modes, self.truth, *self.ids, self.clock]

    def _label(self, frame: pl.DataFrame) -> None:
        while len(self.ids) < frame.height:
            self.ids.append(self.ax.text(0, 0, "", fontsize=10, zorder=7, clip_on=True, color="0.05",
                                         fontweight="bold", path_effects=outlined(3.0)))
        for text, (tid, x, y) in zip(self.ids, frame.select("track_id", "x", "y").iter_rows(), strict=False):
            text.set_position((x + 1.0, y + 1.0))
            text.set_text(str(tid))
            text.set_visible(True)
        for text in self.ids[frame.height:]:
            text.set_visible(False)

    def _predictions(self, step: int) -> None:
        """The modes of the latest t0 at or before ``step``, until that t0's future ends."""
        earlier = self.t0s[self.t0s <= step]
        t0 = int(earlier[-1]) if len(earlier) and step <= earlier[-1] + 30 else None
        if t0 == self.drawn_t0:
            return
        self.drawn_t0 = t0
        if t0 is None:
            self.modes.set_segments([])
            self.truth.set_segments([])
            return
        pred = self.scene.predictions.filter(pl.col("t0_step") == t0)
        # Each target's modes by rank: the most likely first (drawn last, on top of the others).
        first = pred.group_by("track_id", "mode").agg(pl.col("probability").first()).sort("track_id", "mode")
        by_p = pl.col("probability").rank("ordinal", descending=True).over("track_id")
        rank = first.with_columns((by_p - 1).alias("rank"))
        pred = pred.join(rank.select("track_id", "mode", "rank"), on=["track_id", "mode"]).sort(
            "track_id", "rank", "step", descending=[False, True, False])
        segments, widths, colours, truth = [], [], [], []
        for (_tid, r), g in pred.group_by("track_id", "rank", maintain_order=True):
            segments.append(np.column_stack([g["x"].to_numpy(), g["y"].to_numpy()]))
            widths.append(0.8 + 3.2 * float(g["probability"][0]))
            colours.append(MODE_COLOURS[int(r) % len(MODE_COLOURS)])
            if r == 0 and g["gt_x"].null_count() < g.height:
                truth.append(np.column_stack([g["gt_x"].to_numpy(), g["gt_y"].to_numpy()]))
        self.modes.set_segments(segments)
        self.modes.set_linewidths(widths)
        self.modes.set_colors(colours)
        self.truth.set_segments(truth)
