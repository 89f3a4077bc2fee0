"""`starnet predict` (inference windows, the predictions table, resume, errors)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from model.config import TrainConfig
from model.inference.evaluate import evaluate_run
from model.inference.recordings import PredictSettings, predict_recordings
from model.training.loop import fit
from pipeline.errors import InputError
from pipeline.views.query import run_query
from tests.fakes import CHEAP

REPO = Path(__file__).resolve().parents[1]


def _documented_min_fde_sql() -> str:
    """data/README.md's query: minFDE3 per location from `predictions` joined with `tracks`
    (the indented block after "recomputed from `predictions`")."""
    text = (REPO / "data" / "README.md").read_text()
    after = text[text.index("minFDE3 per run (the run folder's name) and location, recomputed"):]
    lines = after.split("\n\n", 2)[1].splitlines()
    return "\n".join(line[4:] for line in lines)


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


def _documented_queries() -> list[str]:
    """Every SQL block of data/README.md: its indented blocks that start a SELECT or WITH."""
    text = (REPO / "data" / "README.md").read_text()
    blocks = [b for b in text.split("\n\n") if b.startswith("    ") and b.split()[0] in ("SELECT", "WITH")]
    return ["\n".join(line[4:] for line in block.splitlines()) for block in blocks]


def test_every_documented_query_runs_as_written(data: Path, trained: Path, tmp_path: Path) -> None:
    """The SQL of data/README.md, as printed, over staged, sampled and predicted data: each runs
    and answers with rows."""
    predict_recordings(trained, data, tmp_path / "predictions")
    queries = _documented_queries()
    assert len(queries) >= 8
    for sql in queries:
        assert run_query(data, sql, predictions=tmp_path / "predictions").height > 0, sql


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
    sql = _documented_min_fde_sql()
    ours = run_query(data, sql)
    assert ours["run"].unique().to_list() == [trained.name]
    assert int(ours["targets"].sum()) == len(samples)
    reference = evaluate_run(trained, data, "val")
    for row in ours.iter_rows(named=True):
        assert row["minFDE3"] == pytest.approx(reference[f"inD/{row['location']}"]["minFDE"], abs=2e-3)
    overall = float((ours["minFDE3"] * ours["targets"]).sum() / ours["targets"].sum())
    assert overall == pytest.approx(reference["overall"]["minFDE"], abs=2e-3)


def test_predict_resumes_and_redoes_what_is_stale(data: Path, trained: Path, tmp_path: Path) -> None:
    out = tmp_path / "pred"
    first = predict_recordings(trained, data, out, PredictSettings(split=None))
    assert first.recordings == 2 and first.current == 0  # both recordings (train and val)
    files = sorted(out.rglob("*.parquet"))
    before = {p: p.read_bytes() for p in files}
    again = predict_recordings(trained, data, out, PredictSettings(split=None))
    assert (again.recordings, again.current) == (0, 2)
    files[0].unlink()  # a lost file (or a kill before it landed) is predicted again, the same bytes
    third = predict_recordings(trained, data, out, PredictSettings(split=None))
    assert (third.recordings, third.current) == (1, 1) and files[0].read_bytes() == before[files[0]]
    # Other t0s are other predictions: the recording is redone.
    val = predict_recordings(trained, data, out, PredictSettings(split="val"))
    stride_targets = val.targets + pl.read_parquet(out / "**" / "*.parquet").filter(
        pl.col("recording").is_in(_val_samples(data)["recording"].unique())).select("track_id", "t0_step").n_unique()
    fourth = predict_recordings(trained, data, out, PredictSettings(split="val", every=5))
    assert (val.recordings, val.current, fourth.recordings) == (0, 1, 1)
    assert fourth.targets > 2.5 * stride_targets
    assert not list(out.rglob(".tmp*")) and not list(out.rglob("*.tmp"))


def test_predict_refuses_in_one_line(data: Path, trained: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no staged recording of that name"):
        predict_recordings(trained, data, tmp_path / "a", PredictSettings(recording="nope"))
    with pytest.raises(InputError, match="no staged recording in this split"):
        predict_recordings(trained, data, tmp_path / "b", PredictSettings(split="test"))
    # A run whose model reads another history than this starnet's windows.
    other = tmp_path / "other"
    shutil.copytree(trained, other)
    config = json.loads((other / "config.json").read_text())
    config["model_config"]["history"] = 20
    (other / "config.json").write_text(json.dumps(config))
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "predict", str(other), "--data", str(data),
                           "--out", str(tmp_path / "c")], capture_output=True, text=True, cwd=REPO, timeout=300)
    text = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 1 and "Traceback" not in text and len(text.splitlines()) == 1
    assert "history = 20" in text and not list((tmp_path / "c").rglob("*.parquet"))


def test_joint_run_predicts_every_candidate_set_with_common_modes(data: Path, tmp_path: Path) -> None:
    run = tmp_path / "joint"
    fit(data, run, "joint-starnet", CHEAP, TrainConfig(epochs=1, batch_size=8, lr=1e-3, max_val_samples=40))
    out = tmp_path / "pred"
    report = predict_recordings(run, data, out, PredictSettings(batch_size=64))
    df = pl.read_parquet(out / "**" / "*.parquet", hive_partitioning=True)
    assert df["scene_id"].null_count() == 0 and report.rows == len(df)
    # One scene per (t0, virtual ego): every target with a whole past is the ego of one scene.
    egos = df.filter(pl.col("scene_id").str.ends_with("j" + pl.col("track_id").cast(pl.String)))
    targets = df.select("recording", "track_id", "t0_step").unique()
    assert egos.select("recording", "track_id", "t0_step").unique().height == targets.height
    # Every agent of a scene has the scene's m modes (one joint future per mode index) over F steps,
    # and a scene holds at most K_max agents, all at the scene's t0.
    per_agent = df.group_by("scene_id", "track_id").agg(pl.len().alias("n"), pl.col("mode").n_unique().alias("m"))
    assert (per_agent["n"] == 3 * 30).all() and (per_agent["m"] == 3).all()
    scenes = df.group_by("scene_id").agg(pl.col("track_id").n_unique().alias("k"), pl.col("t0_step").n_unique())
    assert scenes["k"].max() > 1 and scenes["k"].max() <= 8 and (scenes["t0_step"] == 1).all()


def test_python_api_docstring_examples_run(data: Path, trained: Path, sim_data: Path, tmp_path: Path) -> None:
    """Every call of starnet.py (the Python API) has a docstring example, and each runs as written
    (doctest; ``data`` a sampled folder, ``raw`` simulated inD recordings, ``run`` a trained run)."""
    import dataclasses
    import doctest
    from dataclasses import replace

    import starnet

    globs = {"starnet": starnet, "np": np, "pl": pl, "replace": replace, "data": data, "run": trained,
             "raw": sim_data.parent / "raw", "tmp": tmp_path}
    finder, runner = doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    first = ["prepare", "sample"]  # sample's example samples what prepare's staged
    for name in first + sorted(set(starnet.__all__) - set(first)):
        obj = getattr(starnet, name)
        if not callable(obj) or isinstance(obj, dict):
            continue
        # A class's example is its constructor's; a dataclass (generated constructor) has it on the class.
        target = obj.__init__ if isinstance(obj, type) and not dataclasses.is_dataclass(obj) else obj
        tests = [t for t in finder.find(target, name, globs=globs) if t.examples]
        assert tests, f"starnet.{name} has no docstring example"
        for test in tests:
            result = runner.run(test, clear_globs=False)
            assert result.failed == 0, f"starnet.{name}'s example failed"


def test_in_memory_encoding_is_the_stores(data: Path) -> None:
    """predict's windows go through the tensor store's encoder in memory; on training samples
    (a shard, sliced to start mid-table as Arrow batches do) it gives the store's own arrays."""
    import pyarrow.parquet as pq

    from pipeline.config import SampleConfig
    from pipeline.sampling.layout import ARRAYS
    from pipeline.sampling.tensor_store import in_memory, open_store, shard_paths

    shard = shard_paths(data, "val")[0]
    table = pq.read_table(shard).slice(7)
    meta, arrays, _ = in_memory(table, None, SampleConfig())
    stored_meta, stored = open_store(data / "store" / "val")
    assert meta["count"] == len(table) and meta["config"] == stored_meta["config"]
    rows = np.arange(7, 7 + len(table))  # the split's first shard is the store's first rows
    for name in ARRAYS:
        np.testing.assert_array_equal(arrays[name], stored[name][rows], err_msg=name)


@pytest.mark.parametrize("encoder", ["mlp", "actornet"])
def test_dense_form_for_export_gives_the_same_outputs(data: Path, encoder: str) -> None:
    """StarNet.dense (every row encoded, padding multiplied out, no context-free shortcut) is the
    default form's function, padding included, with and without context."""
    from dataclasses import replace

    import torch

    from model.data import StoreDataset
    from model.starnet import StarNet
    from tests.fakes import SMALL

    torch.manual_seed(0)
    sparse = StarNet(replace(SMALL, track_encoder=encoder, context_residual=True, map_chunks=8, neighbours=4)).eval()
    dense = StarNet(sparse.cfg).eval()
    dense.load_state_dict(sparse.state_dict())
    dense.dense = True
    for p in sparse.mha.out_proj.parameters():  # a trained residual: not zero
        torch.nn.init.normal_(p)
    dense.mha.out_proj.load_state_dict(sparse.mha.out_proj.state_dict())
    batch = StoreDataset(data / "store" / "val").__getitems__(list(range(40)))
    assert not batch.agent_mask.all()  # padding rows are in the batch
    with torch.no_grad():
        for b in (batch, batch.target_only()):
            torch.testing.assert_close(dense(b)[0], sparse(b)[0], atol=1e-5, rtol=1e-5)


def test_export_gives_eagers_positions_and_probabilities(data: Path, trained: Path, tmp_path: Path) -> None:
    import torch

    from model.data import StoreDataset
    from model.inference.export import INPUTS, export_run, load_exported
    from model.run import load_run

    path = export_run(trained, tmp_path / "starnet.pt2")
    exported = load_exported(path)
    model, _ = load_run(trained)
    ds = StoreDataset(data / "store" / "val")
    with torch.no_grad():
        for size in (1, 5, 64):
            batch = ds.__getitems__(list(range(30, 30 + size)))
            pos, logits, _ = model(batch)
            got_pos, got_probs = exported(*(getattr(batch, k) for k in INPUTS))
            torch.testing.assert_close(got_pos, pos, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(got_probs, torch.softmax(logits, -1), atol=1e-5, rtol=1e-5)
    with pytest.raises(InputError, match=r"\.pt2"):
        export_run(trained, tmp_path / "starnet.onnx")
    with pytest.raises(InputError, match="not a readable exported model"):
        load_exported(trained / "best.pt")
    assert not list(tmp_path.glob(".tmp*"))


def test_box_corners_turn_with_the_heading() -> None:
    from pipeline.geometry import box_corners

    flat = box_corners(np.array([10.0]), np.array([5.0]), np.array([0.0]), np.array([4.0]), np.array([2.0]))[0]
    np.testing.assert_allclose(sorted(map(tuple, flat)), [(8, 4), (8, 6), (12, 4), (12, 6)])
    up = box_corners(np.array([0.0]), np.array([0.0]), np.array([np.pi / 2]), np.array([4.0]), np.array([2.0]))[0]
    np.testing.assert_allclose(np.ptp(up, axis=0), [2.0, 4.0], atol=1e-12)  # now 2 m wide in x, 4 m long in y


def test_animate_writes_every_frame_in_each_format(data: Path, trained: Path, tmp_path: Path) -> None:
    from PIL import Image

    cli = [sys.executable, str(REPO / "cli.py"), "animate", "--data", str(data)]
    recording = pl.read_parquet(data / "recordings" / "**" / "*.parquet", hive_partitioning=True).filter(
        pl.col("split") == "val")["recording"][0]
    gif = tmp_path / "scene.gif"
    proc = subprocess.run([*cli, "--recording", recording, "--from", "30", "--to", "69", "--run", str(trained),
                           "--out", str(gif)], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    with Image.open(gif) as im:
        assert im.n_frames == 40 and im.size[0] > 400
    html = tmp_path / "scene.html"
    proc = subprocess.run([*cli, "--recording", recording, "--from", "30", "--to", "39", "--out", str(html)],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    page = html.read_text()
    assert page.count("iVBOR") == 10 and "http" not in page  # 10 embedded PNG frames, nothing fetched
    # Refusals are one line (the CLI prints any InputError so), and write nothing.
    from pipeline.views.animate import load_scene, render

    proc = subprocess.run([*cli, "--recording", "nope"], capture_output=True, text=True, cwd=REPO, timeout=300)
    text = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 1 and "no staged recording" in text and len(text.splitlines()) == 1, text
    with pytest.raises(InputError, match="before the first"):
        load_scene(data, recording, 50, 10, None)
    scene = load_scene(data, recording, 30, 31, None)
    with pytest.raises(InputError, match="unknown animation format"):
        render(scene, tmp_path / "x.avi")
    if shutil.which("ffmpeg") is None:
        with pytest.raises(InputError, match=r"\.gif"):
            render(scene, tmp_path / "x.mp4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.gif", "scene.html"]


def test_sample_pictures_draw_the_agents_as_boxes_at_t0(data: Path) -> None:
    """plot_sample / plot_prediction draw the sample's agents as oriented boxes: one per listed
    agent, the target's centred on its local origin and as long and wide as the sample says."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    from pipeline.views.sample_plot import draw_agent_boxes, sample_row

    sid = run_query(data, "SELECT sample_id FROM samples WHERE num_neighbours >= 3 LIMIT 1")[0, 0]
    row = sample_row(data, sid)
    fig, ax = plt.subplots()
    draw_agent_boxes(ax, data, row, 1 + row["num_neighbours"])
    (boxes,) = [c for c in ax.collections if isinstance(c, PolyCollection)]
    corners = [p.vertices[:4] for p in boxes.get_paths()]
    assert len(corners) == 1 + row["num_neighbours"]
    centres = np.array([c.mean(axis=0) for c in corners])
    assert np.linalg.norm(centres, axis=1).min() < 1e-6  # the target's box is centred on its local origin
    own = corners[int(np.argmin(np.linalg.norm(centres, axis=1)))]
    sides = sorted(np.linalg.norm(np.diff(np.vstack([own, own[:1]]), axis=0), axis=1))
    np.testing.assert_allclose(sides, sorted([row["width"]] * 2 + [row["length"]] * 2), atol=1e-4)
    assert np.linalg.norm(centres, axis=1).max() > 1.0  # the neighbours' boxes are elsewhere
    plt.close(fig)


def test_exported_graph_equals_eager_on_real_batches(sampled_interaction: Path) -> None:
    """torch.export of StarNet (the cpu recipe's form, random weights) on the shared INTERACTION
    val store: batches of 1, 7 and 64 real samples, padded agents and map chunks included."""
    from dataclasses import replace

    import torch

    from model.data import StoreDataset
    from model.inference.export import INPUTS, MAX_BATCH, exportable
    from model.starnet import StarNet

    torch.manual_seed(0)
    eager = StarNet(replace(CHEAP, context_residual=True)).eval()
    for p in eager.mha.out_proj.parameters():
        torch.nn.init.normal_(p, std=0.1)
    graph_model = StarNet(eager.cfg)
    graph_model.load_state_dict(eager.state_dict())
    ds = StoreDataset(sampled_interaction / "store" / "val")
    example = ds.__getitems__(list(range(8)))
    batch_dim = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    with torch.no_grad():
        program = torch.export.export(exportable(graph_model), tuple(getattr(example, k) for k in INPUTS),
                                      dynamic_shapes=tuple({0: batch_dim} for _ in INPUTS))
        graph = program.module()
        for size in (1, 7, 64):
            batch = ds.__getitems__(list(range(500, 500 + 37 * size, 37)))
            assert not batch.agent_mask.all() and not batch.map_mask.all()
            pos, logits, _ = eager(batch)
            got_pos, got_probs = graph(*(getattr(batch, k) for k in INPUTS))
            torch.testing.assert_close(got_pos, pos, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(got_probs, torch.softmax(logits, -1), atol=1e-5, rtol=1e-5)


def test_predictions_of_a_deleted_recording_leave_with_it(sim_data: Path, trained: Path, tmp_path: Path) -> None:
    from pipeline.sampling.sampler import sample
    from pipeline.staging.prepare import prepare

    raw = tmp_path / "raw"
    shutil.copytree(sim_data.parent / "raw", raw)
    staged = tmp_path / "staged"
    prepare("inD", raw, staged, workers=1)
    sample(staged, workers=1)
    everything = PredictSettings(split=None)
    assert predict_recordings(trained, staged, settings=everything).recordings == 2
    recordings = "SELECT DISTINCT recording FROM predictions ORDER BY 1"
    assert run_query(staged, recordings)["recording"].to_list() == ["00", "01"]
    for name in ("01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"):
        (raw / "data" / name).unlink()
    prepare("inD", raw, staged, workers=1)
    sample(staged, workers=1)
    report = predict_recordings(trained, staged, settings=everything)
    assert report.removed == [f"run={trained.name}/dataset=inD/location=05_intersection/01.parquet"]
    assert (report.recordings, report.current) == (0, 1)
    assert run_query(staged, recordings)["recording"].to_list() == ["00"]
