"""Paths are data, never patterns or code; queries stay within a memory bound and show a
bounded number of rows; a missing table says which command makes it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.staging.prepare import prepare
from pipeline.views.query import run_query
from tests.fakes import write_interaction_release

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=300)


def _error(proc: subprocess.CompletedProcess, needle: str) -> str:
    """Exit 1 and one error line, the last (after any warnings), no traceback."""
    out = (proc.stdout + proc.stderr).strip()
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and "Traceback" not in out, out
    assert len(errors) == 1 and out.endswith(errors[0]) and needle in errors[0], out
    return errors[0]


@pytest.fixture(scope="module")
def twins(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two staged folders, ``st[1]`` (3 recordings) and ``st1`` (2): a glob of the first matches the second."""
    root = tmp_path_factory.mktemp("twins")
    prepare("interaction", write_interaction_release(root / "raw3", recordings=3), root / "st[1]", workers=1)
    prepare("interaction", write_interaction_release(root / "raw2", recordings=2), root / "st1", workers=1)
    return root


def test_a_folder_name_is_never_a_glob_pattern(twins: Path) -> None:
    assert run_query(twins / "st[1]", "SELECT count(DISTINCT recording) AS n FROM tracks")["n"].to_list() == [3]
    assert run_query(twins / "st1", "SELECT count(DISTINCT recording) AS n FROM tracks")["n"].to_list() == [2]
    from pipeline.sampling.sampler import sample

    report = sample(twins / "st[1]", workers=1)
    assert report.staged == 3  # its own recordings, not st1's
    from pipeline.views.animate import load_scene

    scene = load_scene(twins / "st[1]", "002", None, None, None)
    assert len(scene.steps)  # recording 002 exists in st[1] only


def test_a_quote_in_a_folder_name_is_data_in_sql(twins: Path, tmp_path: Path) -> None:
    quoted = tmp_path / "it's here"
    shutil.copytree(twins / "st1", quoted)
    proc = _cli("query", "SELECT count(*) AS n FROM tracks", "--data", str(quoted), "--format", "csv")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["n", "720"]


@pytest.mark.parametrize("scenario, shown", [("DR_a=b", "'='"), ("DR_x[1]", "'['"), (b"DR_caf\xe9", "UTF-8")])
def test_a_name_that_cannot_be_a_partition_is_refused_at_prepare(tmp_path: Path, scenario: str | bytes,
                                                                  shown: str) -> None:
    raw = tmp_path / "raw"
    if isinstance(scenario, bytes):  # a name that is not UTF-8: the scenario's folder and map renamed
        write_interaction_release(raw, recordings=1, scenario="DR_cafe")
        for old, new in (("recorded_trackfiles/DR_cafe", b"recorded_trackfiles/" + scenario),
                         ("maps/DR_cafe.osm", b"maps/" + scenario + b".osm")):
            os.rename(os.fsencode(raw / old), os.fsencode(raw) + b"/" + new)
    else:
        write_interaction_release(raw, recordings=1, scenario=scenario)
    out = _error(_cli("prepare", "interaction", "--raw", str(raw), "--out", str(tmp_path / "staged")), shown)
    assert "rename it" in out
    assert not (tmp_path / "staged").exists()


def test_a_terminal_shows_a_bounded_number_of_rows_and_counts_the_rest(twins: Path) -> None:
    proc = _cli("query", "SELECT * FROM range(1000000000000)", "--data", str(twins / "st1"), "--rows", "5")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "│ 4     │" in proc.stdout and "│ 5     │" not in proc.stdout
    assert lines[-1].startswith("(5 rows shown, more than 9,999,995 left out")
    proc = _cli("query", "SELECT * FROM tracks", "--data", str(twins / "st1"), "--rows", "10")
    assert proc.stdout.splitlines()[-1].startswith("(10 rows shown, 710 left out"), proc.stdout


def test_csv_streams_in_bounded_memory(twins: Path, tmp_path: Path) -> None:
    """Ten million rows written as CSV (about 240 MB as arrays, 190 MB as text) by a process
    that never holds more than a batch of them."""
    from benchmarks._measure import measure

    out = tmp_path / "big.csv"
    sql = "SELECT range AS i, range * 2 AS j, range * 3 AS k FROM range(10000000)"
    # Sampled from /proc while it runs: a child's ru_maxrss would start at the forking test
    # process's own size (Linux keeps the high-water mark across exec).
    run = measure([sys.executable, str(REPO / "cli.py"), "query", sql, "--data", str(twins / "st1"), "--format",
                   "csv", "--output", str(out)], interval=0.01)
    assert run.returncode == 0
    with out.open() as fh:
        assert fh.readline() == "i,j,k\n"
        assert sum(1 for _ in fh) == 10_000_000
    assert run.peak_rss_bytes < 350 * 2**20, f"peak {run.peak_rss_bytes / 2**20:.0f} MB"


def test_memory_limit_is_set_and_can_be_chosen(twins: Path) -> None:
    limit = run_query(twins / "st1", "SELECT current_setting('memory_limit') AS m")["m"][0]
    total_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    value, unit = limit.split()
    assert unit == "GiB" and 0.2 * total_gib < float(value) < 0.3 * total_gib
    proc = _cli("query", "SELECT current_setting('memory_limit') AS m", "--data", str(twins / "st1"), "--format",
                "csv", "--memory-limit", "300MB")
    assert proc.stdout.splitlines() == ["m", "286.1 MiB"], proc.stdout + proc.stderr
    _error(_cli("query", "SELECT 1", "--data", str(twins / "st1"), "--memory-limit", "3XB"), "--memory-limit")


def test_a_missing_table_names_the_command_that_makes_it_and_hints_survive(twins: Path) -> None:
    _error(_cli("query", "SELECT * FROM predictions", "--data", str(twins / "st1")),
           "no predictions under")
    out = _error(_cli("query", "SELECT * FROM predictions", "--data", str(twins / "st1")), "starnet predict")
    assert "Catalog Error" not in out
    _error(_cli("query", "SELECT * FROM trakcs", "--data", str(twins / "st1")), 'Did you mean "tracks"')


@pytest.mark.parametrize("kind", ["folder", "fifo", "dangling link"])
def test_a_tracks_path_that_is_not_a_file_says_what_it_is(tmp_path: Path, kind: str) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=2)
    path = raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_001.csv"
    path.unlink()
    if kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to(tmp_path / "gone.csv")
    needle = {"folder": "is a folder, not a file", "fifo": "is not a regular file",
              "dangling link": "which does not exist"}[kind]
    out = _error(_cli("prepare", "interaction", "--raw", str(raw), "--out", str(tmp_path / "staged")), needle)
    assert "vehicle_tracks_001.csv" in out


def test_data_without_a_single_window_says_so_at_sample_and_fit(tmp_path: Path) -> None:
    from tests.fakes import HEADER, interaction_rows

    raw = tmp_path / "raw"
    write_interaction_release(raw, recordings=1)
    short = raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_000.csv"
    short.write_text("\n".join([HEADER, *interaction_rows(n_tracks=3, n_frames=1)]) + "\n")  # one frame each
    staged = tmp_path / "staged"
    assert _cli("prepare", "interaction", "--raw", str(raw), "--out", str(staged)).returncode == 0
    proc = _cli("sample", "--data", str(staged))
    shown = proc.stdout + proc.stderr
    assert proc.returncode == 0 and "tensor stores: none (a sample needs a vehicle on every step" in shown, shown
    _error(_cli("fit", "--data", str(staged), "--out", str(tmp_path / "run")), "found no sample in this data")
