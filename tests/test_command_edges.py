"""The edges of every command: Ctrl-C, a full disk, read-only and wrong output paths, outputs of
one command inside another's folder, a simulate folder of other recordings, dead temporaries."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from pipeline.errors import InputError
from pipeline.infra.lock import LOCK_NAME
from pipeline.infra.store import sweep_dead_temporaries
from pipeline.simulate.simulator import simulate

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, str(REPO / "cli.py")]


def _cli(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=REPO, timeout=timeout)


def _one_line(proc: subprocess.CompletedProcess, needle: str, code: int = 1) -> str:
    """The command ended with ``code`` and one error line (after any progress lines), no traceback."""
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == code, out
    errors = [line for line in out.splitlines() if line.startswith(("error:", "interrupted:"))]
    assert "Traceback" not in out and len(errors) == 1 and out.endswith(errors[0]), out
    assert needle in errors[0], out
    return errors[0]


def _interrupted(args: list[str], started: Callable[[], bool], min_wait: float = 0.0) -> subprocess.CompletedProcess:
    """Run a command in its own process group, wait until ``started()``, then Ctrl-C the whole
    group (as a terminal does: workers get it too)."""
    proc = subprocess.Popen([*CLI, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while not started() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(min_wait)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def test_ctrl_c_says_what_was_kept_and_a_rerun_resumes(sim_data: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = _interrupted(["fit", "--data", str(sim_data), "--out", str(run), "--epochs", "500", "--batch-size", "8"],
                        (run / "last.pt").exists)
    _one_line(proc, "rerun with --resume to continue", code=130)
    proc = _cli("fit", "--data", str(sim_data), "--out", str(run), "--resume", "--epochs", "1")
    assert proc.returncode == 0 and "resuming" in proc.stdout + proc.stderr, proc.stdout + proc.stderr


def test_ctrl_c_of_workers_prints_no_traceback(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    simulate(raw, "intersection", minutes=3, recordings=4, seed=2)
    staged = tmp_path / "staged"
    assert _cli("prepare", "inD", "--raw", str(raw), "--out", str(staged), "--workers", "1").returncode == 0
    lock = staged / LOCK_NAME  # prepare leaves it empty; the running sample names itself there
    proc = _interrupted(["sample", "--data", str(staged), "--joint", "--workers", "2"],
                        lambda: "sample" in lock.read_text(), min_wait=0.5)
    _one_line(proc, "rerun the same command to resume", code=130)
    proc = _cli("sample", "--data", str(staged), "--joint", "--workers", "2")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ctrl_c_while_the_command_line_still_imports_is_one_line() -> None:
    # A Ctrl-C at the moment the command imports typer, its first slow import.
    script = ("import importlib.abc, os, signal, sys\n"
              "class CtrlCAtTyper(importlib.abc.MetaPathFinder):\n"
              "    def find_spec(self, name, path, target=None):\n"
              "        if name == 'typer':\n"
              "            os.kill(os.getpid(), signal.SIGINT)\n"
              "sys.meta_path.insert(0, CtrlCAtTyper())\n"
              "import cli\n"
              "print('imported')\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 130 and proc.stdout == "" and proc.stderr == "interrupted: nothing was started\n", proc


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Callable[[str], Path]]:
    """Small file systems (``small_disk("400k")``) on which writes run out of space."""
    mounts: list[Path] = []

    def mount(size: str) -> Path:
        folder = tmp_path / f"disk{len(mounts)}"
        folder.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                              capture_output=True)
        if proc.returncode != 0:
            pytest.skip(f"a full disk needs a small file system, and mounting one needs root here: {proc.stderr!r}")
        mounts.append(folder)
        return folder

    yield mount
    for folder in mounts:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def test_a_full_disk_is_one_line_naming_the_file(sim_data: Path, small_disk: Callable[[str], Path],
                                                 tmp_path: Path) -> None:
    disk = small_disk("400k")
    out = _one_line(_cli("simulate", "--out", str(disk / "sim"), "--minutes", "2"), "no space left on device")
    assert "00_tracks.csv" in out and not os.listdir(disk)  # nothing half-written is left
    out = _one_line(_cli("fit", "--data", str(sim_data), "--out", str(small_disk("300k") / "run"), "--epochs", "1"),
                    "no space left on device while writing")
    assert "best.pt" in out or "last.pt" in out
    raw = tmp_path / "raw"
    simulate(raw, "intersection", minutes=1.5, recordings=2, seed=3)
    staged = small_disk("200k") / "staged"
    _one_line(_cli("prepare", "inD", "--raw", str(raw), "--out", str(staged)), "no space left")
    assert not list(staged.glob("tracks/**/*.parquet"))  # outputs land together, or not at all
    # sample: its tensor store is reserved on disk before it is mapped (a map's write would SIGBUS).
    # (room for the shards, not for the store: a disk that fills while the store is built).
    staged = small_disk("10m") / "staged"
    shutil.copytree(sim_data, staged, ignore=shutil.ignore_patterns("samples", "joint_samples", "store",
                                                                    "_samples_manifest.json", "predictions"))
    out = _one_line(_cli("sample", "--data", str(staged), "--joint"), "no space left on device while writing")
    assert ".npy" in out, out


def test_read_only_and_wrong_output_paths_are_one_line(sim_data: Path, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    _one_line(_cli("fit", "--data", str(sim_data), "--out", str(tmp_path / "file"), "--epochs", "1"),
              "is a file, not a folder")
    _one_line(_cli("simulate", "--out", str(tmp_path / "file"), "--minutes", "0.5"), "is a file, not a folder")
    _one_line(_cli("evaluate", "--data", str(sim_data), "--json", str(tmp_path / "missing" / "m.json")),
              "does not exist")
    _one_line(_cli("evaluate", "--data", str(sim_data), "--json", str(tmp_path)), "is a folder")
    if os.geteuid() == 0:
        return  # root writes anywhere: the read-only folder below cannot be made
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    _one_line(_cli("simulate", "--out", str(locked / "sim"), "--minutes", "0.5"), "cannot write here")


def test_simulate_replaces_a_folder_of_recordings_whole_or_refuses_it(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    simulate(out, "intersection", minutes=0.5, recordings=2, seed=1)
    with pytest.raises(InputError, match="holds recordings 00-01: --overwrite replaces them, --first-recording 2"):
        simulate(out, "merge", minutes=0.5, recordings=1, seed=1)
    simulate(out, "merge", minutes=0.5, recordings=1, seed=1, first_recording=2)
    assert sorted(p.name for p in (out / "maps" / "lanelets").iterdir()) == ["05_intersection", "07_merge"]
    simulate(out, "merge", minutes=0.5, recordings=1, seed=1, overwrite=True)
    assert sorted(p.name for p in (out / "data").iterdir()) == ["00_recordingMeta.csv", "00_tracks.csv",
                                                                 "00_tracksMeta.csv"]
    assert [p.name for p in (out / "maps" / "lanelets").iterdir()] == ["07_merge"]
    assert [p.name for p in tmp_path.iterdir()] == ["sim"]  # no temporary left beside it
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"holds 'notes\.txt', which no simulate wrote"):
        simulate(out, "merge", minutes=0.5, recordings=1, seed=1, overwrite=True)


def test_temporaries_of_killed_writers_are_swept(sim_data: Path, tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    left = [tmp_path / f".tmp-{pid}-a.gif.gif", tmp_path / f".tmp-{pid}-a.gif.partial"]
    for p in left:
        p.write_bytes(b"half")
    live = tmp_path / f".tmp-{os.getpid()}-a.gif.partial"
    live.write_bytes(b"being written")
    other = tmp_path / f".tmp-{pid}-b.gif.partial"
    other.write_bytes(b"another file's")
    assert sweep_dead_temporaries(tmp_path / "a.gif") == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other.name])
    # The writers sweep before they write: a killed query --output leaves nothing the next one keeps.
    (tmp_path / f".tmp-{pid}-out.csv.partial").write_bytes(b"half")
    proc = _cli("query", "SELECT 1 AS one", "--data", str(sim_data), "--format", "csv", "--output",
                str(tmp_path / "out.csv"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "out.csv").read_text() == "one\n1\n"
    assert not (tmp_path / f".tmp-{pid}-out.csv.partial").exists()


def test_no_command_writes_inside_another_commands_folder(sim_data: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert _cli("fit", "--data", str(sim_data), "--out", str(run), "--epochs", "1").returncode == 0
    raw = tmp_path / "raw"
    simulate(raw, "intersection", minutes=0.5, recordings=1, seed=1)
    before = {p: p.stat().st_mtime_ns for p in sim_data.rglob("*") if p.is_file()}
    cases = [
        (("fit", "--data", str(sim_data), "--out", str(sim_data / "store" / "train")), "which this command reads"),
        (("fit", "--data", str(sim_data), "--out", str(raw / "runs" / "a")), "a raw recordings folder"),
        (("fit", "--data", str(sim_data), "--out", str(run / "inner")), "a run folder"),
        (("prepare", "inD", "--raw", str(raw), "--out", str(raw / "staged")), "which this command reads"),
        (("prepare", "inD", "--raw", str(raw), "--out", str(run / "staged")), "a run folder"),
        (("predict", str(run), "--data", str(sim_data), "--out", str(sim_data)), "which this command reads"),
        (("predict", str(run), "--data", str(sim_data), "--out", str(run / "p")), "which this command reads"),
        (("query", "SELECT 1", "--data", str(sim_data), "--output", str(sim_data / "tracks" / "x.parquet")),
         "a staged data folder"),
        (("query", "SELECT 1", "--data", str(sim_data), "--output", str(sim_data / "store" / "train" / "meta.json")),
         "a staged data folder"),
        (("evaluate", str(run), "--data", str(sim_data), "--json", str(run / "m.json")), "a run folder"),
        (("simulate", "--out", str(sim_data / "sim"), "--minutes", "0.5"), "a staged data folder"),
        (("export", str(run), "--out", str(sim_data / "m.pt2")), "a staged data folder"),
    ]
    for args, needle in cases:
        _one_line(_cli(*args), needle)
    assert {p: p.stat().st_mtime_ns for p in sim_data.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in run.iterdir() if not p.name.startswith(".")) == [
        "best.pt", "config.json", "curve.png", "last.pt", "metrics.csv"]


BAD_NUMBERS = [
    ("fit", "--batch-size", "0"), ("fit", "--batch-size", "-1"), ("fit", "--lr", "-1"), ("fit", "--lr", "nan"),
    ("fit", "--cpu-budget", "-1"), ("fit", "--cpu-budget", "nan"), ("fit", "--time-budget", "-1"),
    ("fit", "--threads", "-1"), ("fit", "--epochs", "0"), ("fit", "--epochs", "-1"),
    ("prepare", "--workers", "-1"), ("sample", "--workers", "-1"), ("simulate", "--minutes", "nan"),
    ("simulate", "--minutes", "inf"), ("simulate", "--minutes", "0"), ("simulate", "--first-recording", "-1"),
    ("simulate", "--rate", "-5"), ("simulate", "--trucks", "2"), ("simulate", "--pedestrians", "-3"),
    ("simulate", "--recordings", "0"), ("predict", "--batch-size", "0"), ("predict", "--every", "-1"),
    ("predict", "--workers", "-1"), ("animate", "--from", "-1"), ("demo", "--epochs", "0"),
]


@pytest.mark.parametrize("command, option, value", BAD_NUMBERS, ids=[" ".join(c) for c in BAD_NUMBERS])
def test_bad_numbers_are_refused_where_they_are_parsed(tmp_path: Path, command: str, option: str,
                                                       value: str) -> None:
    needs = {"fit": ["--out", str(tmp_path / "run")], "prepare": ["inD", "--raw", str(tmp_path)],
             "simulate": ["--out", str(tmp_path / "sim")], "predict": [str(tmp_path / "run")],
             "animate": ["--recording", "00"], "sample": [], "demo": ["--out", str(tmp_path / "demo")]}[command]
    out = _one_line(_cli(command, *needs, f"{option}={value}"), option, code=2)
    assert "Invalid value" in out and f"'starnet {command} --help'" in out
    assert not any(tmp_path.iterdir())  # refused before any work


BAD_SETTINGS = [("gru_hidden=0", "--set gru_hidden"), ("neighbours=-2", "--set neighbours"),
                ("max_val_samples=-5", "--set max_val_samples"), ("context_warmup=2", "--set context_warmup"),
                ("lr_factor=nan", "--set lr_factor"), ("decoder_state=2", "--set decoder_state"),
                ("star_edges=both", "--set star_edges: unknown value 'both': one of directed, undirected"),
                ("map_chunks", "--set: 'map_chunks' is not KEY=VALUE"), ("epochs=3", "--set: unknown key 'epochs'"),
                ("decoder_head=linear", "was measured and not adopted")]


@pytest.mark.parametrize("setting, needle", BAD_SETTINGS, ids=[s for s, _ in BAD_SETTINGS])
def test_bad_fit_settings_are_one_line_before_any_work(tmp_path: Path, setting: str, needle: str) -> None:
    _one_line(_cli("fit", "--out", str(tmp_path / "run"), "--set", setting), needle)
    assert not any(tmp_path.iterdir())


def test_fit_takes_the_previous_releases_options_with_a_note(sim_data: Path, tmp_path: Path) -> None:
    proc = _cli("fit", "--data", str(sim_data), "--out", str(tmp_path / "run"), "--epochs", "1", "--map-chunks", "4",
                "--no-context-residual", "--frozen-epochs=0")
    out = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 0, out
    assert "note: --map-chunks is deprecated and goes in the next release: use --set map_chunks=4" in out
    assert "use --set context_residual=false" in out and "--frozen-epochs is gone" in out
    config = json.loads((tmp_path / "run" / "config.json").read_text())["model_config"]
    assert (config["map_chunks"], config["context_residual"]) == (4, False)
    # What a person reads: one line per epoch within 100 columns, why it stopped, where, what next.
    lines = (proc.stdout + proc.stderr).splitlines()
    epochs = [line for line in lines if line.startswith("epoch ") and "  loss " in line]  # not the progress bar
    assert len(epochs) == 1 and "val minADE" in epochs[0] and max(len(line) for line in epochs) <= 100
    assert "1 of 1 epochs done" in out and f"run: {tmp_path / 'run'}" in out
    assert f"next: starnet evaluate {tmp_path / 'run'}" in out
    _one_line(_cli("fit", "--out", str(tmp_path / "x"), "--neighbour-loss", "1"), "--neighbour-loss: was measured")
    assert not (tmp_path / "x").exists()


def test_a_read_only_output_folder_is_one_line_for_every_command(sim_data: Path, tmp_path: Path) -> None:
    read_only = tmp_path / "ro"
    read_only.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(read_only)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"a read-only file system needs mounting one, which needs root here: {proc.stderr!r}")
    try:
        run = tmp_path / "run"
        assert _cli("fit", "--data", str(sim_data), "--out", str(run), "--epochs", "1").returncode == 0
        raw = tmp_path / "raw"
        simulate(raw, "intersection", minutes=0.5, recordings=1, seed=1)
        cases = [
            ("prepare", "inD", "--raw", str(raw), "--out", str(read_only / "staged")),
            ("fit", "--data", str(sim_data), "--out", str(read_only / "run"), "--epochs", "1"),
            ("predict", str(run), "--data", str(sim_data), "--out", str(read_only / "p")),
            ("simulate", "--out", str(read_only / "sim"), "--minutes", "0.5"),
            ("animate", "--recording", "00", "--to", "20", "--out", str(read_only / "a.gif"), str(sim_data)),
            ("query", "SELECT 1", "--data", str(sim_data), "--output", str(read_only / "x.csv")),
            ("export", str(run), "--out", str(read_only / "m.pt2")),
        ]
        for args in cases:
            _one_line(_cli(*args), "cannot write here (Read-only file system)")
    finally:
        subprocess.run(["umount", "-l", str(read_only)], check=False)


def test_fit_set_help_lists_every_lever_with_each_recipes_value() -> None:
    from model.config import RECIPES, levers

    proc = _cli("fit", "--out", "unused", "--set", "help")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:3] == ["key", "cpu", "paper"] and max(len(line) for line in lines) <= 100
    rows = {line.split()[0]: line.split()[1:3] for line in lines[1:]}
    assert list(rows) == [key for key, _ in levers()]
    assert rows["map_chunks"] == [str(RECIPES["cpu"].model.map_chunks), "0"] and rows["size"] == ["fast", "paper"]
    assert not Path(REPO / "unused").exists()
