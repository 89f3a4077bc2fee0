"""StarNet behaviour: padding invariance, overfitting, checkpoints, seeds, resume, the CLI."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from model.batch import Batch
from model.config import RECIPES, TrainConfig
from model.data import StoreDataset
from model.inference.predict import predict
from model.run import RunConfig, load_run
from model.starnet import StarNet
from model.training.loop import fit
from pipeline.errors import InputError
from tests.fakes import CHEAP, SMALL, fit_batch

REPO = Path(__file__).resolve().parents[1]


def _batch(data: Path, n: int = 16, split: str = "train") -> Batch:
    ds = StoreDataset(data / "store" / split)
    return ds.__getitems__(list(range(0, min(len(ds), n * 3), 3))[:n])


def test_padding_changes_no_output(sim_data: Path) -> None:
    torch.manual_seed(0)
    model = StarNet(SMALL).eval()
    batch = _batch(sim_data)
    padded = replace(batch)
    # Garbage in padded agent rows and padded map vectors must not matter.
    agents = batch.agent_mask
    tracks = batch.tracks.clone()
    tracks[~agents] = torch.randn_like(tracks[~agents]) * 50
    padded = replace(padded, tracks=tracks)
    mp = batch.map.clone()
    mp[~batch.map_mask] = torch.randn_like(mp[~batch.map_mask]) * 50
    padded = replace(padded, map=mp)
    with torch.no_grad():
        a, la, _ = model(batch)
        b, lb, _ = model(padded)
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(la, lb)


def test_ablation_flags_ignore_map_and_neighbours(sim_data: Path) -> None:
    torch.manual_seed(0)
    model = StarNet(replace(SMALL, use_map=False, use_neighbours=False)).eval()
    batch = _batch(sim_data)
    other = replace(batch)
    other = replace(other, map=batch.map + 7.0)
    other = replace(other, tracks=batch.tracks.clone())
    other.tracks[:, 1:, :2] += 5.0
    with torch.no_grad():
        torch.testing.assert_close(model(batch)[0], model(other)[0])


def test_small_model_overfits_32_real_samples(sampled_interaction: Path) -> None:
    torch.manual_seed(0)
    ds = StoreDataset(sampled_interaction / "store" / "train")
    batch = ds.__getitems__(list(range(0, 32 * 997, 997)))
    cfg = CHEAP
    model = StarNet(cfg)
    ade = fit_batch(model, batch, 200)
    assert ade < 0.15, ade  # from about 1.3 m at the start
    with torch.no_grad():
        _, _, actions = model(batch)
    assert actions[..., 1].abs().max() <= np.pi / 4 and actions[..., 0].abs().max() <= cfg.max_accel


def _fit(data: Path, out: Path, **kw) -> None:
    cfg = TrainConfig(epochs=kw.pop("epochs", 1), batch_size=16, lr=1e-3, seed=kw.pop("seed", 0),
                      schedule=kw.pop("schedule", "plateau"), cpu_budget_min=kw.pop("cpu_budget_min", 0.0))
    fit(data, out, "starnet", kw.pop("model_cfg", CHEAP), cfg, **kw)


def test_cosine_schedule_anneals_over_the_epochs(sim_data: Path, tmp_path: Path) -> None:
    _fit(sim_data, tmp_path / "cos", epochs=2, schedule="cosine")
    with (tmp_path / "cos" / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    steps = int(rows[0]["steps"])
    # The lr logged after an epoch is the one its last step used: step s of 2 * steps.
    for epoch, row in enumerate(rows, start=1):
        s = epoch * steps - 1
        assert float(row["lr"]) == pytest.approx(1e-3 * 0.5 * (1 + np.cos(np.pi * s / (2 * steps))), rel=1e-6)
        assert float(row["cpu_s"]) > 0 and float(row["wall_s"]) > 0
    with pytest.raises(InputError, match="schedule"):
        _fit(sim_data, tmp_path / "bad", schedule="linear")


def test_cpu_budget_stops_training_and_ends_the_cosine(sim_data: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    # A fake CPU clock, 10 ms per reading (fit reads it twice a step), makes the budget
    # independent of this machine's speed and load.
    clock = iter(np.arange(1_000_000) * 0.01)
    monkeypatch.setattr("model.training.loop.time.process_time", lambda: float(next(clock)))
    budget_s = 2.4  # about 120 steps: a few epochs of the simulated data (31 steps each)
    _fit(sim_data, tmp_path / "cpu", epochs=1000, schedule="cosine", cpu_budget_min=budget_s / 60)
    with (tmp_path / "cpu" / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # It stopped on the budget after ~120 steps (not 1000 epochs), at the step that crossed it,
    # where the cosine has annealed to (almost) zero rather than to where 1000 epochs put it.
    assert 1 < len(rows) < 10
    last = rows[-1]
    assert float(last["cpu_s"]) >= budget_s
    assert float(last["lr"]) < 1e-3 * 0.01
    # Resuming a run whose budget is spent trains nothing more.
    before = (tmp_path / "cpu" / "last.pt").read_bytes()
    _fit(sim_data, tmp_path / "cpu", epochs=1000, schedule="cosine", cpu_budget_min=budget_s / 60, resume=True)
    assert (tmp_path / "cpu" / "last.pt").read_bytes() == before
    with (tmp_path / "cpu" / "metrics.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == len(rows)


def _losses(run: Path) -> list[float]:
    with (run / "metrics.csv").open() as fh:
        return [float(r["train_loss"]) for r in csv.DictReader(fh)]


def test_seed_checkpoint_and_resume(sim_data: Path, tmp_path: Path) -> None:
    _fit(sim_data, tmp_path / "a")
    _fit(sim_data, tmp_path / "b")
    _fit(sim_data, tmp_path / "c", seed=1)
    assert _losses(tmp_path / "a") == _losses(tmp_path / "b")  # same seed, same first-epoch loss
    assert _losses(tmp_path / "a") != _losses(tmp_path / "c")
    # Checkpoint round trip: the loaded best weights predict exactly what the saved model did.
    model, _ = load_run(tmp_path / "a")
    ds = StoreDataset(sim_data / "store" / "val")
    p1, s1 = predict(model, ds, np.arange(20))
    again, _ = load_run(tmp_path / "a")
    p2, s2 = predict(again, ds, np.arange(20))
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(s1, s2)
    # Resume: a second epoch continues the first run and equals an uninterrupted 2-epoch run.
    _fit(sim_data, tmp_path / "a", epochs=2, resume=True)
    _fit(sim_data, tmp_path / "d", epochs=2)
    assert len(_losses(tmp_path / "a")) == 2
    np.testing.assert_allclose(_losses(tmp_path / "a"), _losses(tmp_path / "d"), rtol=1e-6)


def test_cli_fit_evaluate_plot(sim_data: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    cli = [sys.executable, str(REPO / "cli.py")]
    proc = subprocess.run([*cli, "fit", "--data", str(sim_data), "--out", str(run), "--epochs", "1", "--batch-size",
                           "32"], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert {"config.json", "metrics.csv", "best.pt", "last.pt", "curve.png"} <= {p.name for p in run.iterdir()}
    assert (run / "curve.png").read_bytes()[:4] == b"\x89PNG"
    proc = subprocess.run([*cli, "evaluate", str(run), "--data", str(sim_data), "--json", str(tmp_path / "m.json")],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "starnet (run)" in proc.stdout and "cv" in proc.stdout
    import pyarrow.parquet as pq

    sid = pq.read_table(sim_data / "store" / "val" / "index.parquet")["sample_id"][0].as_py()
    png = tmp_path / "p.png"
    proc = subprocess.run([*cli, "plot", str(run), sid, "--data", str(sim_data), "--png", str(png)],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_checkpoints_are_written_atomically_and_corrupt_ones_named(sim_data: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "run"
    _fit(sim_data, run)
    before = (run / "last.pt").read_bytes()

    def killed(obj, f, *args, **kwargs):  # a kill halfway through writing the checkpoint
        f.write(b"half a checkpoint")
        raise KeyboardInterrupt

    monkeypatch.setattr("model.run.torch.save", killed)
    with pytest.raises(KeyboardInterrupt):
        _fit(sim_data, run, epochs=2, resume=True)
    monkeypatch.undo()
    assert (run / "last.pt").read_bytes() == before and not list(run.glob(".*partial"))
    (run / "last.pt").write_bytes(b"\x00" * 10)  # what a full disk or a foreign tool leaves
    with pytest.raises(InputError, match=r"last\.pt.*with --overwrite"):
        _fit(sim_data, run, epochs=2, resume=True)
    (run / "best.pt").write_bytes(b"garbage")
    with pytest.raises(InputError, match=r"best\.pt: not a readable StarNet checkpoint"):
        load_run(run)


class _Foreign:
    """A class a weights_only load refuses (pickles of arbitrary objects can run code)."""


def test_foreign_checkpoints_and_corrupt_run_folders_are_one_line(sim_data: Path, tmp_path: Path) -> None:
    """Every way a run folder can be wrong ends in one line naming the file, never a
    traceback nor an invitation to load with weights_only=False."""
    run = tmp_path / "run"
    _fit(sim_data, run)
    config, best = (run / "config.json").read_text(), (run / "best.pt").read_bytes()
    torch.save({"model": _Foreign()}, run / "best.pt")
    with pytest.raises(InputError, match=r"best\.pt: not a readable StarNet checkpoint") as err:
        load_run(run)
    assert "weights_only" not in str(err.value)
    other = tmp_path / "other"
    _fit(sim_data, other, model_cfg=replace(CHEAP, d_track=16))
    (run / "best.pt").write_bytes((other / "best.pt").read_bytes())
    with pytest.raises(InputError, match=r"best\.pt: was written by another run"):
        load_run(run)
    # The same weights, with this run's id, are then refused for their shapes.
    foreign = torch.load(other / "best.pt", weights_only=True) | {"run_id": RunConfig.load(run).run_id}
    torch.save(foreign, run / "best.pt")
    with pytest.raises(InputError, match=r"best\.pt: does not fit the run's config\.json \(size mismatch"):
        load_run(run)
    (run / "best.pt").write_bytes(best)
    for text, why in (('{"model": "starnet", ', "config.json: corrupt"), ("[1, 2]", "not a 'starnet fit' config"),
                      (config.replace('"d_track"', '"d_trak"'), "model setting 'd_trak' is unknown")):
        (run / "config.json").write_text(text)
        with pytest.raises(InputError, match=why):
            load_run(run)
        proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "evaluate", str(run), "--data", str(sim_data)],
                              capture_output=True, text=True, cwd=REPO, timeout=300)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 1 and len(lines) == 1 and why in lines[0], proc.stderr


def test_data_without_a_val_split(sim_data: Path, tmp_path: Path) -> None:
    """Fit says once that it trains without validation and still writes best.pt;
    evaluate names the missing split and the ones there are."""
    import shutil

    data = tmp_path / "staged"
    shutil.copytree(sim_data, data)
    shutil.rmtree(data / "store" / "val")
    for shard in (data / "samples").rglob("split=val"):
        shutil.rmtree(shard)
    for shard in (data / "joint_samples").rglob("split=val"):
        shutil.rmtree(shard)
    cli = [sys.executable, str(REPO / "cli.py")]
    run = tmp_path / "run"
    proc = subprocess.run([*cli, "fit", "--data", str(data), "--out", str(run), "--model", "mlp", "--epochs", "1"],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    said = proc.stdout + proc.stderr
    assert said.count("no val split in this data") == 1
    assert "no val split: best.pt is the last epoch" in said and "{}" not in said
    assert (run / "best.pt").is_file() and (run / "curve.png").is_file()
    proc = subprocess.run([*cli, "evaluate", str(run), "--data", str(data)], capture_output=True, text=True, cwd=REPO,
                          timeout=600)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1 and len(lines) == 1 and "no val split in this data (its stores: train)" in lines[0]


def test_import_starnet_is_the_python_entry_point(sim_data: Path, tmp_path: Path) -> None:
    """The calls of starnet.py's docstring, on simulated data (a tiny model and one epoch)."""
    import starnet

    n = starnet.query(sim_data, "SELECT count(*) AS n FROM samples WHERE split = 'val'")["n"][0]
    starnet.fit(sim_data, tmp_path / "run", "starnet", CHEAP, TrainConfig(epochs=1, batch_size=16, lr=1e-3))
    model, config = starnet.load_run(tmp_path / "run")
    ds = starnet.StoreDataset(sim_data / "store" / "val")
    positions, probabilities = starnet.predict(model, ds, np.arange(len(ds)))
    assert len(ds) == n and config.model == "starnet" and config.train_config.epochs == 1
    assert positions.shape == (n, 3, 30, 2) and np.allclose(probabilities.sum(axis=1), 1.0, atol=1e-5)
    with pytest.raises(InputError, match="statements are refused"):
        starnet.query(sim_data, "COPY (SELECT 1) TO 'x.csv'")


def test_run_config_round_trips_and_refuses_what_it_does_not_know(tmp_path: Path) -> None:
    """RUN/config.json is a typed RunConfig: saved and loaded back equal (tuples, not JSON lists),
    older runs' missing settings at their defaults, unknown or invalid ones one line."""
    cpu = RECIPES["cpu"]
    cfg = RunConfig("starnet", cpu.model, cpu.train, str(tmp_path), threads=1,
                    init={"run": "/runs/a", "checkpoint_sha256": "ab12", "loaded": 3, "new": ["mha.in_proj_weight"]})
    cfg.save(tmp_path)
    again = RunConfig.load(tmp_path)
    assert again == cfg and isinstance(again.model_config.track_widths, tuple)
    assert again.train_config.schedule == "cosine" and not list(tmp_path.glob(".*"))
    raw = json.loads((tmp_path / "config.json").read_text())
    del raw["model_config"]["context_residual"], raw["train_config"]["context_warmup"]  # an older run
    (tmp_path / "config.json").write_text(json.dumps(raw))
    old = RunConfig.load(tmp_path)
    assert old.model_config.context_residual is False and old.train_config.context_warmup == 0.0
    # A run of a lever that is gone loads where it left the lever off.
    retired = json.loads(json.dumps(raw))
    retired["model_config"]["decoder_head"], retired["train_config"]["frozen_epochs"] = "gru", 0
    (tmp_path / "config.json").write_text(json.dumps(retired))
    assert RunConfig.load(tmp_path) == old
    for edit, why in ((lambda r: r["train_config"].update(schedule="step"), "unknown value 'step'"),
                      (lambda r: r["model_config"].update(decoder_head="linear"), "a lever this starnet no longer"),
                      (lambda r: r["train_config"].update(warmup=1), "train setting 'warmup' is unknown"),
                      (lambda r: r.update(recipe="cpu"), "entry 'recipe' is unknown")):
        bad = json.loads(json.dumps(raw))
        edit(bad)
        (tmp_path / "config.json").write_text(json.dumps(bad))
        with pytest.raises(InputError, match=why) as err:
            RunConfig.load(tmp_path)
        assert str(tmp_path / "config.json") in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(InputError, match="--set schedule: unknown value 'step': one of plateau, cosine"):
        TrainConfig(schedule="step")

