"""Run folders: non-finite numbers are never results, a run is never replaced or continued on
other data unasked, and readers see the weights of one moment, written by that run."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from model.config import TrainConfig
from model.run import load_run, load_run_weights
from model.training.loop import fit
from pipeline.errors import InputError
from pipeline.infra.lock import weights_lock
from tests.fakes import CHEAP

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, str(REPO / "cli.py")]


def _fit(data: Path, run: Path, epochs: int = 1, **kwargs) -> None:
    fit(data, run, "starnet", CHEAP, TrainConfig(epochs=epochs, batch_size=32, lr=1e-3, schedule="cosine"), **kwargs)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=REPO, timeout=600)


def _one_line(proc: subprocess.CompletedProcess, needle: str) -> str:
    """The command failed with exit 1 and one error line (after any progress lines), no traceback."""
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 1, out
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert "Traceback" not in out and len(errors) == 1 and out.endswith(errors[0]), out
    assert needle in errors[0], out
    return errors[0]


@pytest.fixture(scope="module")
def trained(sim_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "starnet"
    _fit(sim_data, run)
    return run


def _poisoned(trained: Path, tmp_path: Path) -> Path:
    """A copy of a run whose weights (best and last) hold a NaN."""
    run = tmp_path / "nan"
    shutil.copytree(trained, run)
    for name in ("best.pt", "last.pt"):
        state = torch.load(run / name, weights_only=True)
        next(iter(state["model"].values())).fill_(float("nan"))
        torch.save(state, run / name)
    return run


def test_non_finite_weights_are_refused_by_every_reader(sim_data: Path, trained: Path, tmp_path: Path) -> None:
    run = _poisoned(trained, tmp_path)
    sid = pq.read_table(sim_data / "store" / "val" / "index.parquet")["sample_id"][0].as_py()
    for args in (("evaluate", str(run), "--data", str(sim_data)),
                 ("predict", str(run), "--data", str(sim_data), "--out", str(tmp_path / "pred")),
                 ("export", str(run), "--out", str(tmp_path / "m.pt2")),
                 ("plot", str(run), sid, "--data", str(sim_data), "--png", str(tmp_path / "p.png"))):
        _one_line(_cli(*args), "non-finite weights")
    assert not (tmp_path / "pred").exists() and not (tmp_path / "m.pt2").exists()
    assert not (tmp_path / "p.png").exists()
    # Resuming it does not train on with NaN.
    _one_line(_cli("fit", "--data", str(sim_data), "--out", str(run), "--resume", "--epochs", "3"),
              "last.pt: holds non-finite weights")


def test_non_finite_outputs_are_refused_even_with_finite_weights(sim_data: Path, trained: Path) -> None:
    from model.data import StoreDataset
    from model.inference.predict import predict

    model, _ = load_run(trained)
    ds = StoreDataset(sim_data / "store" / "val")
    batch = ds.__getitems__([0, 1])
    batch.scalars[:] = float("inf")  # an input no store holds, which no weight check can see
    ds.__getitems__ = lambda idx: batch
    with pytest.raises(InputError, match="outputs are not finite"):
        predict(model, ds, torch.arange(2).numpy())


def test_fit_stops_at_the_first_non_finite_number_and_keeps_the_last_finite_checkpoint(sim_data: Path,
                                                                                       trained: Path,
                                                                                       tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    before = {name: (run / name).read_bytes() for name in ("best.pt", "last.pt", "config.json", "metrics.csv")}
    diverging = TrainConfig(epochs=4, batch_size=32, lr=1e30, schedule="cosine")
    with pytest.raises(InputError, match=r"^epoch 2, step \d+: the (loss|gradient) is not finite: .*keeps epoch 1's"):
        fit(sim_data, run, "starnet", CHEAP, diverging, resume=True)
    assert {name: (run / name).read_bytes() for name in before} == before
    # A fresh run that diverges in its first epoch leaves no weights at all.
    fresh = tmp_path / "fresh"
    with pytest.raises(InputError, match=r"^epoch 1, step \d+: .*has no checkpoint yet"):
        fit(sim_data, fresh, "starnet", CHEAP, diverging)
    assert not (fresh / "best.pt").exists() and not (fresh / "last.pt").exists()


def test_a_fresh_fit_never_replaces_a_run_unasked(sim_data: Path, trained: Path, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    _one_line(_cli("fit", "--data", str(sim_data), "--out", str(run), "--epochs", "1"), "--overwrite replaces it")
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name in before} == before
    # --overwrite, stopped before its first epoch ends, leaves the old run whole and loadable.
    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("model.training.loop._end_epoch", killed)
    with pytest.raises(KeyboardInterrupt):
        _fit(sim_data, run, epochs=1, overwrite=True)
    monkeypatch.undo()
    assert {name: (run / name).read_bytes() for name in before} == before
    load_run(run)
    # Let through, the new run replaces every file with its own.
    _fit(sim_data, run, epochs=1, overwrite=True)
    assert (run / "best.pt").read_bytes() != before["best.pt"]
    assert len((run / "metrics.csv").read_text().splitlines()) == 2  # a header and the new run's one epoch


def test_a_resumed_fit_continues_the_same_model_on_the_same_data(sim_data: Path, trained: Path,
                                                                 tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    config = (run / "config.json").read_bytes()
    other = tmp_path / "other"
    shutil.copytree(sim_data, other)
    _one_line(_cli("fit", "--data", str(other), "--out", str(run), "--resume", "--epochs", "2"), "was trained on")
    _one_line(_cli("fit", "--data", str(sim_data), "--out", str(run), "--resume", "--epochs", "2", "--model", "mlp"),
              "resume it with --model starnet")
    _one_line(_cli("fit", "--data", str(sim_data), "--out", str(run), "--resume", "--epochs", "2", "--set",
                   "size=paper"), "last.pt: does not fit this run's model")
    assert (run / "config.json").read_bytes() == config


def test_weights_of_another_run_are_named(sim_data: Path, trained: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    _fit(sim_data, other, epochs=1)
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    shutil.copy(other / "best.pt", run / "best.pt")
    _one_line(_cli("evaluate", str(run), "--data", str(sim_data)), "best.pt: was written by another run")


def test_readers_see_the_weights_of_one_moment(trained: Path) -> None:
    """A reader waits while fit writes (the weights lock), and fingerprints the bytes it loaded."""
    loaded = []
    with weights_lock(trained, shared=False):
        reader = threading.Thread(target=lambda: loaded.append(load_run_weights(trained)))
        reader.start()
        time.sleep(0.5)
        assert not loaded  # still waiting for the writer
    reader.join(timeout=60)
    assert loaded[0].weights_sha256 == hashlib.sha256((trained / "best.pt").read_bytes()).hexdigest()


def test_a_store_sampled_with_other_windows_is_named(sim_data: Path, trained: Path, tmp_path: Path) -> None:
    from dataclasses import replace as with_

    from pipeline.config import SampleConfig
    from pipeline.sampling.sampler import sample

    other = tmp_path / "staged"
    shutil.copytree(sim_data, other, ignore=shutil.ignore_patterns("samples", "joint_samples", "store",
                                                                   "_samples_manifest.json", "predictions"))
    sample(other, joint=True, workers=1, cfg=with_(SampleConfig(), history=20))
    sid = pq.read_table(other / "store" / "val" / "index.parquet")["sample_id"][0].as_py()
    for args in (("evaluate", str(trained), "--data", str(other)),
                 ("plot", str(trained), sid, "--data", str(other), "--png", str(tmp_path / "p.png")),
                 ("export", str(trained), "--out", str(tmp_path / "m.pt2"), "--data", str(other))):
        _one_line(_cli(*args), "sampled with history = 20 steps, and the run")


def test_the_demo_runs_again_in_its_own_folder_with_the_same_figures(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A second `starnet demo` replaces its own recordings and run, and prints the same figures
    (the pictures are left out here: they are the demo's slowest part and no rule concerns them)."""
    import model.demo as demo

    monkeypatch.setattr(demo, "plot_prediction", lambda *args: None)
    monkeypatch.setattr(demo, "render", lambda scene, out: out)
    first = demo.demo(tmp_path / "demo", minutes=1.0, epochs=3, workers=1)
    config = json.loads((tmp_path / "demo" / "run" / "config.json").read_text())
    metrics = (tmp_path / "demo" / "run" / "metrics.csv").read_text()
    second = demo.demo(tmp_path / "demo", minutes=1.0, epochs=3, workers=1)
    assert "starnet" in first and "cv" in first and f"run:       {tmp_path / 'demo' / 'run'}" in first
    assert second == first  # the same figures, table and files
    again = json.loads((tmp_path / "demo" / "run" / "config.json").read_text())
    assert again["run_id"] != config["run_id"]  # trained anew, not refused
    rerun = (tmp_path / "demo" / "run" / "metrics.csv").read_text()
    val = [line.split(",")[-3:] for line in metrics.splitlines()]  # minADE, minFDE, MR of every epoch
    assert val == [line.split(",")[-3:] for line in rerun.splitlines()]
