"""Reruns, staleness, interruption and bad recordings of `starnet prepare`."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

from pipeline.errors import InputError
from pipeline.staging.prepare import prepare
from pipeline.views.query import connect
from tests.fakes import HEADER, interaction_rows, killed_at_rename, write_interaction_release

REPO = Path(__file__).resolve().parents[1]


def _snapshot(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*.parquet"))}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


def test_rerun_is_noop_touch_is_noop_and_an_edit_redoes_one(tmp_path: Path) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=3)
    out = tmp_path / "staged"
    first = prepare("interaction", raw, out, workers=1)
    assert len(first.staged) == 4  # one map + three recordings
    assert first.rows == sum(80 * (4 + r) for r in range(3))
    before = _snapshot(out)
    again = prepare("interaction", raw, out, workers=1)
    assert again.staged == [] and len(again.current) == 4
    assert _snapshot(out) == before
    csv = raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_001.csv"
    st = csv.stat()
    os.utime(csv, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    touched = prepare("interaction", raw, out, workers=1)
    assert touched.staged == [] and _snapshot(out) == before  # same content: current
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join([lines[0], *lines[1:-1]]) + "\n")  # the last row gone
    edited = prepare("interaction", raw, out, workers=1)
    assert edited.staged == ["tracks/dataset=interaction/location=DR_TEST_Road/001.parquet"]


def test_splits_and_missing_validation_entries(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=3, val=(1, 7))
    out = tmp_path / "staged"
    prepare("interaction", raw, out, workers=1)
    err = capsys.readouterr().err
    assert "scenario DR_ABSENT_Scenario, which is not present: skipped" in err
    assert "DR_TEST_Road/vehicle_tracks_007, which is not present: skipped" in err
    splits = dict(connect(out).execute("SELECT recording, split FROM recordings").fetchall())
    assert splits == {"000": "train", "001": "val", "002": "train"}


def test_interrupted_run_leaves_no_partial_file_and_resumes(tmp_path: Path) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=6)
    out = tmp_path / "staged"
    # Renames go output, manifest, output, manifest, ...: killed on the third output's rename.
    script = killed_at_rename(5, "from pipeline.staging.prepare import prepare; "
                                 f"prepare('interaction', r'{raw}', r'{out}', workers=1)")
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, timeout=120)
    assert proc.returncode == -9
    leftovers = [p for p in out.rglob("*") if p.is_file() and p.name.startswith(".tmp-")]
    assert leftovers, "the kill should have happened mid-write"
    for p in out.rglob("*.parquet"):  # whatever was renamed into place is complete
        pl.read_parquet(p)
    report = prepare("interaction", raw, out, workers=1)
    assert not [p for p in out.rglob("*") if p.name.startswith(".tmp-")]
    assert len(report.current) == 0 and len(report.resumed) == 2 and len(report.staged) == 7
    assert connect(out).execute("SELECT count(*) FROM recordings").fetchone()[0] == 6


def _bad(rows: list[str]) -> str:
    return "\n".join(rows) + "\n"


GOOD = interaction_rows(n_tracks=3, n_frames=60)
BAD_FILES = {
    "missing column": (_bad([HEADER.replace(",psi_rad", ""), *[r.rsplit(",", 3)[0] + ",4.5,1.8" for r in GOOD]]),
                       r"missing column\(s\) psi_rad"),
    "NaN value": (_bad([HEADER, *GOOD[:10], GOOD[10].replace(",1.750,", ",nan,"), *GOOD[11:]]),
                  r"line 12: column 'y': NaN"),
    "non-numeric value": (_bad([HEADER, *GOOD[:4], GOOD[4].replace(",1.750,", ",abc,"), *GOOD[5:]]),
                          r"line 6: column 'y': 'abc' is not a valid"),
    "empty value": (_bad([HEADER, *GOOD[:7], GOOD[7].replace(",1.750,", ",,"), *GOOD[8:]]),
                    r"line 9: column 'y': empty value"),
    "duplicate frame": (_bad([HEADER, *GOOD[:20], GOOD[19], *GOOD[20:]]),
                        r"line 22: duplicate \(track, frame\): track 1, frame 20"),
    "unsorted frames": (_bad([HEADER, *GOOD[:5], GOOD[6], GOOD[5], *GOOD[7:]]),
                        r"line 8: rows not sorted by frame"),
    "gap in frames": (_bad([HEADER, *GOOD[:30], *GOOD[31:]]),
                      r"line 32: frames not contiguous"),
    "track split in two blocks": (_bad([HEADER, *GOOD[60:90], *GOOD[:60], *GOOD[90:]]),
                                  r"rows not sorted by track: track 2 appears again"),
    "empty file": ("", r"empty file"),
    "header only": (HEADER + "\n", r"no data rows"),
    "unknown agent class": (_bad([HEADER, *GOOD[:3], GOOD[3].replace(",car,", ",spaceship,"), *GOOD[4:]]),
                            r"line 5: unknown agent class 'spaceship'"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_recording_fails_with_one_line_and_keeps_outputs(tmp_path: Path, case: str) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=3)
    out = tmp_path / "staged"
    prepare("interaction", raw, out, workers=1)
    before = _snapshot(out)
    text, pattern = BAD_FILES[case]
    bad = raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_002.csv"
    bad.write_text(text)
    proc = _cli("prepare", "interaction", "--raw", str(raw), "--out", str(out), "--workers", "1")
    assert proc.returncode == 1
    error_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(error_lines) == 1, proc.stderr
    assert "vehicle_tracks_002.csv: " in error_lines[0]
    with pytest.raises(InputError, match=pattern):
        prepare("interaction", raw, out, workers=1)
    assert _snapshot(out) == before
    assert not [p for p in out.rglob("*") if p.name.startswith(".tmp-")]


def test_skip_bad_stages_the_rest(tmp_path: Path) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=3)
    bad = raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_000.csv"
    bad.write_text(BAD_FILES["duplicate frame"][0])
    out = tmp_path / "staged"
    proc = _cli("prepare", "interaction", "--raw", str(raw), "--out", str(out), "--workers", "2", "--skip-bad")
    assert proc.returncode == 0, proc.stderr
    assert "skipped: " in proc.stderr and "vehicle_tracks_000.csv: line 22: duplicate" in proc.stderr
    recs = connect(out).execute("SELECT recording FROM recordings ORDER BY 1").fetchall()
    assert recs == [("001",), ("002",)]


def test_unknown_layout_and_missing_folder(tmp_path: Path) -> None:
    (tmp_path / "weird").mkdir()
    proc = _cli("prepare", "interaction", "--raw", str(tmp_path / "weird"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 1 and "not an INTERACTION release" in proc.stderr
    proc = _cli("prepare", "inD", "--raw", str(tmp_path / "weird"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 1 and "not an inD release" in proc.stderr
    proc = _cli("prepare", "inD", "--raw", str(tmp_path / "absent"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 1 and "raw data folder not found" in proc.stderr


@pytest.mark.parametrize("value", ["[/]", "[bold]truck:smile:", "[red]x[/red]"])
def test_user_data_in_errors_is_printed_literally(tmp_path: Path, value: str) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=1)
    bad = raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_000.csv"
    bad.write_text(_bad([HEADER, *GOOD[:3], GOOD[3].replace(",car,", f",{value},"), *GOOD[4:]]))
    proc = _cli("prepare", "interaction", "--raw", str(raw), "--out", str(tmp_path / "staged"), "--workers", "1")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    error_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(error_lines) == 1 and f"unknown agent class '{value}'" in error_lines[0], proc.stderr


def test_one_command_per_folder_and_stale_temporaries_swept(tmp_path: Path) -> None:
    from pipeline.infra.lock import folder_lock
    from pipeline.sampling.sampler import sample

    raw = write_interaction_release(tmp_path / "raw", recordings=2)
    out = tmp_path / "staged"
    prepare("interaction", raw, out, workers=1)
    with folder_lock(out, "sample"):  # as if another sample run were working here
        for args in (("sample", "--data", str(out)), ("prepare", "interaction", "--raw", str(raw), "--out", str(out))):
            proc = _cli(*args, "--workers", "1")
            assert proc.returncode == 1 and "Traceback" not in proc.stderr
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            assert len(lines) == 1 and f"in use by starnet sample (pid {os.getpid()})" in lines[0], proc.stderr
    assert (out / ".starnet.lock").read_text() == ""  # released, and nothing of the holder left in it
    # A killed store build's temporary folder (the PID of a dead run) is swept by the next run.
    stale = out / "store" / ".tmp-999999-train"
    stale.mkdir(parents=True)
    (stale / "tracks_xy.npy").write_bytes(b"\0" * 4096)
    sample(out, workers=1)
    assert not stale.exists() and (out / "store" / "train" / "meta.json").is_file()


def test_failed_commands_leave_no_folder_behind(tmp_path: Path) -> None:
    proc = _cli("prepare", "interaction", "--raw", str(tmp_path / "nothing"), "--out", str(tmp_path / "new"))
    assert proc.returncode == 1 and not (tmp_path / "new").exists()
    (tmp_path / "file").write_text("x")
    proc = _cli("prepare", "interaction", "--raw", str(tmp_path / "nothing"), "--out", str(tmp_path / "file"))
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1 and len(lines) == 1 and "not a folder" in lines[0], proc.stderr
