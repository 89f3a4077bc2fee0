"""The commands agree with each other: a run's own data is every reader's default, --data is
spelled the same everywhere, defaults are named where they caused an error, and predictions are
queryable wherever they were written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from model.config import TrainConfig
from model.training.loop import fit
from tests.fakes import CHEAP

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, str(REPO / "cli.py")]


def _cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=cwd, timeout=600,
                          env=os.environ | {"COLUMNS": "200"})


def _output(proc: subprocess.CompletedProcess) -> str:
    return " ".join((proc.stdout + proc.stderr).split())


@pytest.fixture(scope="module")
def run(sim_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("runs") / "starnet"
    fit(sim_data, folder, "starnet", CHEAP, TrainConfig(epochs=1, batch_size=32, lr=1e-3, schedule="cosine"))
    return folder


def test_readers_of_a_run_default_to_its_own_data(run: Path, sim_data: Path, tmp_path: Path) -> None:
    """Run from a folder without staged/, evaluate, plot, predict and animate read the data the
    run was trained on; the figures are those of naming it."""
    named = _cli("evaluate", str(run), "--data", str(sim_data))
    default = _cli("evaluate", str(run), cwd=tmp_path)
    assert named.returncode == default.returncode == 0, _output(default)
    assert default.stdout == named.stdout and "starnet" in default.stdout
    sample_id = next(line for line in _cli("query", "SELECT sample_id FROM samples WHERE split = 'val' LIMIT 1",
                                           "--data", str(sim_data), "--format", "csv").stdout.splitlines()[1:])
    assert _cli("plot", str(run), sample_id, "--png", str(tmp_path / "p.png"), cwd=tmp_path).returncode == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000
    recording = _cli("query", "SELECT recording FROM recordings LIMIT 1", "--data", str(sim_data),
                     "--format", "csv").stdout.splitlines()[1]
    proc = _cli("animate", "--recording", recording, "--from", "300", "--to", "330", "--run", str(run), "--out",
                str(tmp_path / "a.gif"), cwd=tmp_path)
    assert proc.returncode == 0, _output(proc)
    assert _output(proc).endswith(f"wrote {tmp_path / 'a.gif'} (31 frames)")


def test_animate_takes_data_as_an_option_and_the_old_positional_with_a_note(sim_data: Path, tmp_path: Path) -> None:
    recording = _cli("query", "SELECT recording FROM recordings LIMIT 1", "--data", str(sim_data),
                     "--format", "csv").stdout.splitlines()[1]
    new = _cli("animate", "--data", str(sim_data), "--recording", recording, "--to", "10", "--out",
               str(tmp_path / "new.gif"))
    old = _cli("animate", str(sim_data), "--recording", recording, "--to", "10", "--out", str(tmp_path / "old.gif"))
    assert new.returncode == old.returncode == 0, _output(old)
    assert "deprecated" not in _output(new)
    assert f"note: `starnet animate DATA` is deprecated and goes in the next release: use --data {sim_data}" \
        in _output(old)
    assert (tmp_path / "new.gif").read_bytes() == (tmp_path / "old.gif").read_bytes()
    both = _cli("animate", str(sim_data), "--data", str(sim_data), "--recording", recording, "--out",
                str(tmp_path / "x.gif"))
    assert both.returncode == 1 and "give the data folder once, as --data" in _output(both)


@pytest.mark.parametrize("args, option", [(("fit", "--out", "run"), "--data"), (("sample",), "--data"),
                                          (("query", "SELECT 1"), "--data"), (("evaluate",), "--data")])
def test_an_error_about_the_default_folder_says_it_is_the_default(tmp_path: Path, args: tuple[str, ...],
                                                                  option: str) -> None:
    proc = _cli(*args, cwd=tmp_path)
    out = _output(proc)
    assert proc.returncode == 1 and out.startswith("error: staged"), out
    assert out.endswith(f"(staged/ is the default {option}; name the data with {option} DIR)")
    named = _output(_cli(*args, "--data", "staged", cwd=tmp_path))
    assert named.startswith("error: staged") and "is the default" not in named


def test_query_reads_predictions_written_elsewhere(run: Path, sim_data: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "preds"
    recording = _cli("query", "SELECT recording FROM recordings LIMIT 1", "--data", str(sim_data),
                     "--format", "csv").stdout.splitlines()[1]
    proc = _cli("predict", str(run), "--recording", recording, "--out", str(elsewhere))
    assert proc.returncode == 0, _output(proc)
    assert f"--data {sim_data} --predictions {elsewhere}" in _output(proc)  # how to query them
    counted = _cli("query", "SELECT count(DISTINCT track_id) AS n FROM predictions", "--data", str(sim_data),
                   "--predictions", str(elsewhere), "--format", "csv")
    assert counted.returncode == 0, _output(counted)
    assert int(counted.stdout.splitlines()[1]) > 0
    # Only the folder named: the staged folder's own predictions (none here) are not read instead.
    missing = _cli("query", "SELECT count(*) FROM predictions", "--data", str(sim_data))
    assert missing.returncode == 1 and "no predictions under" in _output(missing)
    gone = _cli("query", "SELECT 1", "--data", str(sim_data), "--predictions", str(tmp_path / "nothing"))
    assert gone.returncode == 1 and "predictions folder not found" in _output(gone)


def test_prepare_takes_the_dataset_in_any_case_and_shows_it_as_spelled() -> None:
    usage = _output(_cli("prepare", "--help"))
    assert "interaction or inD" in usage and "<interaction|ind>" not in usage
    bad = _output(_cli("prepare", "highD", "--raw", "x"))
    assert "'highD' is not one of interaction, inD" in bad
    for spelling in ("IND", "ind", "Interaction"):
        assert "is not one of" not in _output(_cli("prepare", spelling, "--raw", "/nonexistent-raw"))
