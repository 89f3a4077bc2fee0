"""The pictures: `starnet plot`, `sample show`, `animate`, the demo's pick and the learning curve.

What a reader of a paper needs of them: the legend lists exactly what is drawn (the modes by
probability), the truth shows above the predictions, the view frames what moves and stays
within the map, colours a colour-blind reader tells apart.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from model.config import TrainConfig
from pipeline.errors import InputError
from pipeline.views.query import run_query
from tests.fakes import CHEAP

matplotlib.use("Agg")
import matplotlib.pyplot as plt

REPO = Path(__file__).resolve().parents[1]
OLD_VIEW_M = 80.0  # the fixed square `starnet plot` drew before


@pytest.fixture(scope="module")
def trained(sim_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from model.training.loop import fit

    run = tmp_path_factory.mktemp("pictures") / "run"
    fit(sim_data, run, "starnet", CHEAP, TrainConfig(epochs=1, batch_size=32, lr=1e-3, schedule="cosine"))
    return run


def _labels(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _drawn_labels(ax) -> list[str]:
    """The labels of the artists drawn into the axes (the legend's proxies for boxes are not)."""
    return [h.get_label() for h in ax.get_legend_handles_labels()[0]]


def _inside(xy: np.ndarray, ax) -> bool:
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    return bool(((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)).all())


def _val_rows(sim_data: Path) -> pl.DataFrame:
    return pl.read_parquet(sim_data / "store" / "val" / "index.parquet")


def test_prediction_picture_lists_what_it_draws_modes_by_probability(sim_data: Path, trained: Path) -> None:
    from model.data import StoreDataset
    from model.inference.prediction_plot import draw_prediction
    from pipeline.views.animate import MODE_COLOURS
    from pipeline.views.sample_plot import KIND_STYLE, NEIGHBOUR_STYLE

    ds = StoreDataset(sim_data / "store" / "val")
    batch = ds.__getitems__(list(range(len(ds))))
    tracks = batch.tracks.numpy()  # (S, N, 3, H): x, y, present
    others = tracks[:, 1:, 2] > 0.5
    reach = np.where(others, np.linalg.norm(tracks[:, 1:, :2], axis=2), 0.0).max(axis=(1, 2))
    v0 = batch.scalars[:, 0].numpy()
    alone = int(np.flatnonzero(~others.any(axis=(1, 2)))[0])
    slow_near = int(np.flatnonzero((v0 < 1.0) & (reach < 30.0) & others.any(axis=(1, 2)))[0])
    ids = _val_rows(sim_data)["sample_id"].to_list()
    for row in (alone, slow_near):
        fig, ax = plt.subplots()
        draw_prediction(ax, trained, sim_data, ids[row])
        labels = _labels(ax)
        assert labels[:2] == ["target: past 2.5 s", "recorded future 3 s"]
        assert labels[2].startswith("constant velocity: FDE ")
        modes = [lab for lab in labels if lab.startswith("mode ")]
        assert [m.split(":")[0] for m in modes] == [f"mode {k + 1}" for k in range(len(modes))] and len(modes) == 3
        assert labels[3:6] == modes  # right after the truth and constant velocity
        probs = [float(re.search(r"p = ([\d.]+)", m).group(1)) for m in modes]
        assert probs == sorted(probs, reverse=True)
        lines = {ln.get_label(): ln for ln in ax.lines}
        assert [lines[m].get_color() for m in modes] == list(MODE_COLOURS[:3])  # by rank, Okabe-Ito
        assert [lines[m].get_linewidth() for m in modes] == sorted([lines[m].get_linewidth() for m in modes],
                                                                   reverse=True)
        truth = lines["recorded future 3 s"]
        assert truth.get_zorder() > max(lines[m].get_zorder() for m in modes) and truth.get_path_effects()
        # Exactly the drawn things: every line entry is a drawn, labelled line and the other way round;
        # the neighbours' entry only where a neighbour is drawn; only the map kinds present.
        boxes = [lab for lab in labels if lab.endswith(" at t0")]
        assert sorted(_drawn_labels(ax)) == sorted(lab for lab in labels if lab not in boxes) and boxes
        drew_neighbours = any(ln.get_color() == NEIGHBOUR_STYLE["color"] for ln in ax.lines)
        assert ("other agents' past" in labels) == drew_neighbours == (row != alone)
        kinds = {k.replace("_", " ") for i, k in enumerate(KIND_STYLE)
                 if (batch.map[row, :, 0, 4 + i] > 0.5).any()}
        assert {lab for lab in labels if lab in ("road boundary", "centerline")} == kinds
        # The view: square, at least 30 m across, framing the future, the modes and constant velocity.
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert x1 - x0 == pytest.approx(y1 - y0) and x1 - x0 >= 30.0
        for name in ["recorded future 3 s", labels[2], *modes]:
            assert _inside(lines[name].get_xydata(), ax), name
        if row == slow_near:
            assert x1 - x0 < OLD_VIEW_M  # a slow target, others near: zoomed in from the old 80 m square
        plt.close(fig)


def test_square_view_frames_the_points_with_a_margin_and_a_minimum() -> None:
    from pipeline.views.sample_plot import square_view

    x0, x1, y0, y1 = square_view([np.array([[0.0, 0.0], [2.0, 1.0]]), np.array([[np.nan, 5.0]])])
    assert (x1 - x0, y1 - y0) == (30.0, 30.0) and (x0 + x1) / 2 == 1.0 and (y0 + y1) / 2 == 0.5
    x0, x1, y0, y1 = square_view([np.array([[-40.0, 0.0], [20.0, 10.0]])], margin=5.0)
    assert (x0, x1) == (-45.0, 25.0) and y1 - y0 == 70.0


def test_joint_sample_picture_has_a_compact_legend(sim_data: Path) -> None:
    from pipeline.views.sample_plot import draw_sample

    joint_id = run_query(sim_data, "SELECT joint_id FROM joint_samples WHERE k >= 3 ORDER BY joint_id LIMIT 1")[0, 0]
    fig, ax = plt.subplots()
    draw_sample(ax, sim_data, joint_id)
    labels = _labels(ax)
    assert labels[0].startswith("virtual ego ") and re.fullmatch(r"\d+ candidates \(.*\): past, future dashed",
                                                                 labels[1])
    assert len(labels) <= 2 + 1 + 6 + 2  # ego, candidates, others, a class each, map kinds: not one per line
    assert len(labels) == len(set(labels))
    plt.close(fig)
    sid = run_query(sim_data, "SELECT sample_id FROM samples ORDER BY num_neighbours, sample_id LIMIT 1")[0, 0]
    fig, ax = plt.subplots()
    draw_sample(ax, sim_data, sid)
    labels = _labels(ax)
    assert labels[:2] == ["target: past 2.5 s", "target: recorded future 3 s"]
    boxes = [lab for lab in labels if lab.endswith(" at t0")]
    assert sorted(_drawn_labels(ax)) == sorted(lab for lab in labels if lab not in boxes)
    plt.close(fig)


def _scene(sim_data: Path, first: int, last: int, predictions=None, follow=None):
    from pipeline.views.animate import load_scene

    recording = _val_rows(sim_data)["recording"][0]
    return load_scene(sim_data, recording, first, last, predictions, follow)


def test_animation_view_zooms_within_the_map_and_follows_a_track(sim_data: Path) -> None:
    from pipeline.views.animate import map_bounds, view

    scene = _scene(sim_data, 0, 599)
    mx0, mx1, my0, my1 = map_bounds(scene)
    x0, x1, y0, y1 = view(scene)
    assert mx0 <= x0 < x1 <= mx1 and my0 <= y0 < y1 <= my1
    shown = scene.tracks.filter(pl.col("step").is_between(scene.steps[0], scene.steps[-1]))
    old = (np.ptp(shown["x"].to_numpy()) + 20) * (np.ptp(shown["y"].to_numpy()) + 20)  # every agent, 10 m around
    assert (x1 - x0) * (y1 - y0) < old and min(x1 - x0, y1 - y0) >= 20.0
    track = shown.group_by("track_id").len().sort("len", "track_id", descending=[True, False])["track_id"][0]
    followed = _scene(sim_data, 0, 599, follow=str(track))
    path = shown.filter(pl.col("track_id") == track)
    fx0, fx1, fy0, fy1 = view(followed)
    assert mx0 <= fx0 and fx1 <= mx1 and my0 <= fy0 and fy1 <= my1
    inside = ((path["x"] >= fx0) & (path["x"] <= fx1) & (path["y"] >= fy0) & (path["y"] <= fy1)).to_numpy()
    assert inside.all()
    with pytest.raises(InputError) as err:
        _scene(sim_data, 10, 20, follow="9999")
    assert str(err.value) == "--follow 9999: no such track in steps 10..20"


def test_animate_refuses_a_missing_follow_in_one_line(sim_data: Path, tmp_path: Path) -> None:
    recording = _val_rows(sim_data)["recording"][0]
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "animate", "--data", str(sim_data), "--recording",
                           recording, "--from", "30", "--to", "39", "--follow", "9999", "--out",
                           str(tmp_path / "a.gif")], capture_output=True, text=True, cwd=REPO, timeout=300)
    text = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 1 and len(text.splitlines()) == 1, text
    assert "--follow 9999: no such track in steps 30..39" in text and not (tmp_path / "a.gif").exists()


def test_animation_ranks_modes_by_probability_apart_from_the_agents(sim_data: Path) -> None:
    from pipeline.views.animate import CLASS_COLOURS, MODE_COLOURS, OKABE_ITO, _Artists, view

    base = _scene(sim_data, 0, 60)
    first = base.tracks.filter(pl.col("step") == 30)
    tid, x, y = first["track_id"][0], first["x"][0], first["y"][0]
    probability = {0: 0.2, 1: 0.5, 2: 0.3}  # the model's mode 1 is the most likely
    rows = [dict(recording=base.tracks["recording"][0] if "recording" in base.tracks.columns else None, t0_step=30,
                 track_id=tid, mode=m, step=s, x=x + s * (1 + m), y=y + s * m, probability=p,
                 gt_x=x + s, gt_y=y) for m, p in probability.items() for s in range(1, 31)]
    predictions = pl.DataFrame(rows)
    scene = base.__class__(**{**base.__dict__, "predictions": predictions})
    fig, ax = plt.subplots()
    x0, x1, y0, y1 = view(scene)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    artists = _Artists(ax, scene)
    labels = [h.get_label() for h in artists.legend()]
    assert [lab for lab in labels if lab.startswith("mode")] == ["mode 1 (most likely)", "mode 2", "mode 3"]
    assert "recorded future (3 s)" in labels
    artists.update(30)
    colours = [matplotlib.colors.to_hex(c) for c in artists.modes.get_colors()]
    widths = list(artists.modes.get_linewidths())
    by_width = [c.upper() for _, c in sorted(zip(widths, colours, strict=True), reverse=True)]
    assert by_width == [c.upper() for c in MODE_COLOURS[:3]]  # the widest (most likely) in the first colour
    ends = {matplotlib.colors.to_hex(c).upper(): seg[-1] for c, seg in zip(colours, artists.modes.get_segments(),
                                                                            strict=True)}
    np.testing.assert_allclose(ends[MODE_COLOURS[0].upper()], [x + 30 * 2, y + 30])  # the model's mode 1
    assert artists.truth.get_zorder() > artists.modes.get_zorder() and artists.truth.get_path_effects()
    for clipped in (artists.modes, artists.truth, artists.boxes, artists.trails, *artists.ids):  # to the axes
        assert clipped.get_clip_on() and clipped.get_clip_box().bounds == ax.bbox.bounds
    vehicles = {matplotlib.colors.to_hex(CLASS_COLOURS[c]) for c in ("car", "van", "truck_bus")}
    assert all(len(set(v[1:])) <= 2 for v in vehicles)  # greys
    assert not {c.lower() for c in MODE_COLOURS[:3]} & {matplotlib.colors.to_hex(c) for c in CLASS_COLOURS.values()}
    assert set(MODE_COLOURS) <= set(OKABE_ITO.values())
    ids = [t for t in artists.ids if t.get_visible()]
    assert ids and all(t.get_fontsize() >= 10 and t.get_path_effects() for t in ids)
    plt.close(fig)


def test_the_demo_picks_a_turn_or_a_yield_with_others_and_a_map(sim_data: Path) -> None:
    from model.demo import PICK_BRAKE_MPS, PICK_NEAR_M, PICK_TURN_RAD, pick_interacting_sample
    from pipeline.sampling.layout import decoded, scalar
    from pipeline.sampling.tensor_store import open_store

    pick = pick_interacting_sample(sim_data)
    assert pick == pick_interacting_sample(sim_data)
    ids = pq.read_table(sim_data / "store" / "val" / "index.parquet")["sample_id"].to_pylist()
    row = ids.index(pick)
    _meta, arrays = open_store(sim_data / "store" / "val")
    rows = int(arrays["context_rows"][row])
    present = arrays["tracks_mask"][row, 1:rows, -1] > 0
    assert present.any() and (arrays["map_kind"][row] >= 0).any()
    nearest = np.linalg.norm(decoded(arrays, "tracks_xy", np.array([row]))[0, 1:rows, -1][present], axis=-1).min()
    turn = abs(np.angle(np.exp(1j * scalar(arrays, "heading_end_local")[row])))
    braking = scalar(arrays, "v0")[row] - scalar(arrays, "speed_end")[row]
    assert turn >= PICK_TURN_RAD or (braking >= PICK_BRAKE_MPS and nearest <= PICK_NEAR_M)
    assert scalar(arrays, "v0")[row] >= 2.0  # moving: not a car waiting in a queue


def test_learning_curve_names_its_data_and_shows_the_seed_spread(tmp_path: Path) -> None:
    from matplotlib.container import ErrorbarContainer

    from benchmarks import learning_curve as lc

    fig, ax = plt.subplots()
    table = {("starnet", 5.0): [{"minFDE3": 0.76}, {"minFDE3": 0.74}], ("starnet", 10.0): [{"minFDE3": 0.70}] * 2,
             ("mlp", 5.0): {"minFDE3": 0.8}}
    lc.draw_axes(ax, table, ["starnet", "mlp"], [5.0, 10.0], "INTERACTION val split (7 scenarios)")
    title = ax.get_title()
    assert "GFLOP" not in title and "INTERACTION val split (7 scenarios)" in title and "2 seeds" in title
    bars = {c.get_label(): c for c in ax.containers if isinstance(c, ErrorbarContainer)}
    assert bars["starnet"].has_yerr and not bars["mlp"].has_yerr
    (caps,) = bars["starnet"].lines[2]
    spans = [seg[:, 1] for seg in caps.get_segments()]
    np.testing.assert_allclose(sorted(spans[0]), [0.74, 0.76])  # the two seeds' range at 5 CPU-minutes
    np.testing.assert_allclose(bars["starnet"].lines[0].get_ydata(), [0.75, 0.70])  # their mean
    plt.close(fig)
    run = lc.run_dir(tmp_path, "starnet", 5)
    run.mkdir()
    lc.val_json(run).write_text(json.dumps({"split": "val", "results": {
        "starnet (x)": {"overall": {"samples": 36443}, "interaction/A": {}, "interaction/B": {}}, "cv": {}}}))
    assert lc.data_label(tmp_path, {("starnet", 5.0): {}}) == "INTERACTION val split (2 scenarios, 36,443 targets)"
    lc.val_json(run.with_name(run.name + "-seed1")).write_text("{}")
    (run.with_name(run.name + "-seed1")).mkdir()
    assert lc.seed_runs(run) == [run.with_name(run.name + "-seed1")]
