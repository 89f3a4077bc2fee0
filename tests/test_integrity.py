"""The staged data stays true under edits, moves, failures and kills. Each test mutates a
small release after a clean run and compares the staged folder (hashes, tables, stores) with
what the current inputs say."""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest

from pipeline.errors import InputError
from pipeline.infra import parallel
from pipeline.sampling.sampler import sample
from pipeline.sampling.tensor_store import open_store, store_dir
from pipeline.staging.prepare import prepare
from pipeline.views.query import connect
from tests.fakes import write_interaction_release

REPO = Path(__file__).resolve().parents[1]
TRACKS = "recorded_trackfiles/DR_TEST_Road"
VAL_LIST = "recorded_trackfiles/validation-set-list_INTERACTION-dataset_v1.txt"


def _snapshot(root: Path) -> dict[str, str]:
    """Every file under ``root`` but the lock: path -> sha256."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != ".starnet.lock"}


def _staged(tmp_path: Path, recordings: int = 3) -> tuple[Path, Path]:
    raw = write_interaction_release(tmp_path / "raw", recordings=recordings)
    data = tmp_path / "staged"
    prepare("interaction", raw, data, workers=1)
    sample(data, workers=1)
    return raw, data


def _shards(data: Path) -> dict[str, str]:
    """Sample shard -> its split, from the folder layout."""
    return {p.stem: p.parent.name.split("=", 1)[1] for p in sorted((data / "samples").rglob("*.parquet"))}


def _store_recordings(data: Path, split: str) -> dict[str, int]:
    index = pl.read_parquet(store_dir(data, split) / "index.parquet")
    return dict(index.group_by("recording").len().sort("recording").iter_rows())


def _view_recordings(data: Path, split: str) -> dict[str, int]:
    rows = connect(data).execute("SELECT recording, count(*) FROM samples WHERE split = ? GROUP BY 1 ORDER BY 1",
                                 [split]).fetchall()
    return dict(rows)


def test_a_split_change_moves_the_recording_and_leaks_nothing(tmp_path: Path) -> None:
    """16.1: editing the validation list restages the recording with its new split; its shard
    lives in exactly one split and the stores hold it once."""
    raw, data = _staged(tmp_path)
    assert _shards(data) == {"000": "train", "001": "val", "002": "train"}
    val_list = raw / VAL_LIST
    val_list.write_text(val_list.read_text().replace("vehicle_tracks_001", "vehicle_tracks_001\nvehicle_tracks_002"))
    report = prepare("interaction", raw, data, workers=1)
    assert report.staged == ["tracks/dataset=interaction/location=DR_TEST_Road/002.parquet"]
    splits = dict(connect(data).execute("SELECT recording, split FROM recordings").fetchall())
    assert splits == {"000": "train", "001": "val", "002": "val"}
    sample(data, workers=1)
    assert _shards(data) == {"000": "train", "001": "val", "002": "val"}
    for split in ("train", "val"):
        assert _store_recordings(data, split) == _view_recordings(data, split)
    assert set(_store_recordings(data, "val")) == {"001", "002"} and set(_store_recordings(data, "train")) == {"000"}


def test_a_deleted_recording_leaves_every_stage(tmp_path: Path) -> None:
    """16.2: prepare prunes its tracks, sample its shards, and the store holds exactly the rest."""
    raw, data = _staged(tmp_path)
    before = len(open_store(store_dir(data, "train"))[1])
    (raw / TRACKS / "vehicle_tracks_002.csv").unlink()
    assert prepare("interaction", raw, data, workers=1).removed == [
        "tracks/dataset=interaction/location=DR_TEST_Road/002.parquet"]
    report = sample(data, workers=1)
    assert report.removed == ["samples/dataset=interaction/location=DR_TEST_Road/split=train/002.parquet"]
    assert _shards(data) == {"000": "train", "001": "val"}
    assert _store_recordings(data, "train") == _view_recordings(data, "train") == {"000": report.stores["train"]}
    assert report.stores["train"] < before
    (raw / TRACKS / "vehicle_tracks_001.csv").unlink()  # the only val recording: the val store goes too
    prepare("interaction", raw, data, workers=1)
    assert set(sample(data, workers=1).stores) == {"train"} and not store_dir(data, "val").exists()


def test_manifests_key_on_content_not_on_how_a_path_is_spelled(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    """16.4: another spelling of --raw, a moved raw folder and a moved staged folder restage nothing."""
    monkeypatch.chdir(tmp_path)
    write_interaction_release(Path("raw"), recordings=3)
    prepare("interaction", Path("raw"), Path("staged"), workers=1)
    sample(Path("staged"), workers=1)
    before = _snapshot(tmp_path / "staged")
    again = prepare("interaction", tmp_path / "raw", tmp_path / "staged", workers=1)
    assert again.staged == [] and len(again.current) == 4
    shutil.move(tmp_path / "raw", tmp_path / "moved-raw")
    assert prepare("interaction", tmp_path / "moved-raw", Path("staged"), workers=1).staged == []
    shutil.move(tmp_path / "staged", tmp_path / "moved-staged")
    report = sample(tmp_path / "moved-staged", workers=1)
    assert report.staged == 0 and report.current == 3
    assert _snapshot(tmp_path / "moved-staged") == before


def test_a_failing_run_changes_no_staged_output(tmp_path: Path) -> None:
    """16.5: a bad recording next to a valid edit of another: exit 1, nothing lands (two workers),
    and the fixed rerun stages both."""
    raw, data = _staged(tmp_path)
    before = _snapshot(data)
    good = raw / TRACKS / "vehicle_tracks_000.csv"
    lines = good.read_text().splitlines()
    good.write_text("\n".join(lines[:-1]) + "\n")  # a valid edit
    bad = raw / TRACKS / "vehicle_tracks_002.csv"
    original = bad.read_text()
    bad.write_text(original.replace(",car,", ",spaceship,", 1))
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "prepare", "interaction", "--raw", str(raw),
                           "--out", str(data), "--workers", "2"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 1 and "vehicle_tracks_002.csv: line 2: unknown agent class" in proc.stderr
    assert _snapshot(data) == before
    bad.write_text(original)
    fixed = prepare("interaction", raw, data, workers=2)
    assert sorted(fixed.staged) == ["tracks/dataset=interaction/location=DR_TEST_Road/000.parquet"]
    assert not (data / ".staging").exists()


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads worker states from /proc (Linux)")
def test_workers_die_with_their_parent(tmp_path: Path) -> None:
    """16.7: kill -9 of the command's main process takes its worker processes with it."""
    script = ("from pipeline.infra.parallel import run_jobs; from tests.fakes import sleepy_job\n"
              f"list(run_jobs(sleepy_job, [r'{tmp_path}', r'{tmp_path}'], workers=2, size=lambda j: 0))\n")
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
        assert len(workers) == 2 and all(_alive(w) for w in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "orphaned workers still running"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(parent.pid, signal.SIGKILL)


@pytest.mark.skipif(not hasattr(signal, "pthread_sigmask"), reason="signal masks are POSIX")
def test_a_ctrl_c_while_a_worker_is_still_importing_is_held_not_raised() -> None:
    """A Ctrl-C that reaches a spawned worker before its initializer runs kills it (a traceback
    from inside its imports) unless the worker was started the way run_jobs starts it."""
    exitcodes = []
    for start in (contextlib.nullcontext, parallel._born_deaf):
        with parallel._main_not_rerun(), start():
            worker = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(0.2,))
            worker.start()  # returns once the worker's interpreter is exec'd, long before its imports end
        os.kill(worker.pid, signal.SIGINT)
        worker.join(60)
        exitcodes.append(worker.exitcode)
    assert exitcodes[0] != 0 and exitcodes[1] == 0, exitcodes


def test_a_stale_old_manifest_is_refused_by_sample(tmp_path: Path) -> None:
    """A staged folder of an older starnet (manifest version 1) is restaged, never trusted."""
    raw, data = _staged(tmp_path)
    manifest = data / "_manifest.json"
    manifest.write_text(manifest.read_text().replace('"version": 2', '"version": 1'))
    with pytest.raises(InputError, match="staged by an older starnet: rerun 'starnet prepare'"):
        sample(data, workers=1)
    assert len(prepare("interaction", raw, data, workers=1).staged) == 4


def _edit_line(path: Path, line: int, old: str, new: str) -> None:
    """Replace ``old`` by ``new`` once in the 1-based ``line`` of a text file."""
    lines = path.read_text().splitlines()
    assert old in lines[line - 1], (path, lines[line - 1])
    lines[line - 1] = lines[line - 1].replace(old, new, 1)
    path.write_text("\n".join(lines) + "\n")


def _prepare_cli(dataset: str, raw: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "cli.py"), "prepare", dataset, "--raw", str(raw), "--out",
                           str(out), "--workers", "1", *extra], capture_output=True, text=True, cwd=REPO, timeout=120)


def _one_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert needle in errors[0], errors[0]


INTERACTION_BAD = {  # 16.12 on INTERACTION files: (file, line, old, new) -> the error's text
    "x = 1e30": ("vehicle_tracks_001.csv", 5, ",1.750,", ",1e30,", "vehicle_tracks_001.csv: line 5: column 'y': "
                 "1e+30 is outside [-1e+06, 1e+06]"),
    "negative length": ("vehicle_tracks_002.csv", 9, ",4.500,", ",-4.500,", "vehicle_tracks_002.csv: line 9: "
                        "column 'length': -4.5 is outside [0.001, 100]"),
    "negative width": ("vehicle_tracks_000.csv", 3, ",1.800", ",-1.800", "vehicle_tracks_000.csv: line 3: column "
                       "'width': -1.8 is outside [0.001, 100]"),
}


@pytest.mark.parametrize("case", sorted(INTERACTION_BAD))
def test_implausible_values_are_one_line_at_prepare(tmp_path: Path, case: str) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=3)
    name, line, old, new, needle = INTERACTION_BAD[case]
    _edit_line(raw / TRACKS / name, line, old, new)
    _one_error(_prepare_cli("interaction", raw, tmp_path / "staged"), needle)
    assert not (tmp_path / "staged").exists()
    skipped = _prepare_cli("interaction", raw, tmp_path / "staged", "--skip-bad")
    assert skipped.returncode == 0 and needle in skipped.stderr, skipped.stderr
    staged = sorted(p.name for p in (tmp_path / "staged" / "tracks").rglob("*.parquet"))
    assert staged == sorted(f"{r:03d}.parquet" for r in range(3) if f"{r:03d}" not in name)


def test_spaces_after_commas_and_bytes_that_are_not_utf8(tmp_path: Path) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=3)
    clean = tmp_path / "clean"
    prepare("interaction", raw, clean, workers=1)
    csv = raw / TRACKS / "vehicle_tracks_001.csv"
    text = csv.read_text()
    csv.write_text(text.replace(",", ", ", 10**6))  # header and rows: "track_id, frame_id, ..."
    spaced = tmp_path / "spaced"
    prepare("interaction", raw, spaced, workers=1)
    table = "tracks/dataset=interaction/location=DR_TEST_Road/001.parquet"
    assert pl.read_parquet(spaced / table).equals(pl.read_parquet(clean / table))
    data = csv.read_bytes().splitlines(keepends=True)
    data[6] = data[6].replace(b"car", b"c\xffr")
    csv.write_bytes(b"".join(data))
    _one_error(_prepare_cli("interaction", raw, tmp_path / "bad"), "vehicle_tracks_001.csv: line 7: not UTF-8 text")
    skipped = _prepare_cli("interaction", raw, tmp_path / "bad", "--skip-bad")
    assert skipped.returncode == 0 and "line 7: not UTF-8" in skipped.stderr, skipped.stderr
    assert sorted(p.stem for p in (tmp_path / "bad" / "tracks").rglob("*.parquet")) == ["000", "002"]


def test_a_node_off_the_globe(tmp_path: Path) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=1)
    osm = raw / "maps" / "DR_TEST_Road.osm"
    osm.write_text(osm.read_text().replace("<node id='2' lat='0.0' lon='0.002' />",
                                           "<node id='2' lat='95.0' lon='500' />"))
    _one_error(_prepare_cli("interaction", raw, tmp_path / "staged"),
               "DR_TEST_Road.osm: line 3: node 2: lat 95 / lon 500 is off the globe")


@pytest.fixture(scope="module")
def ind_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline.simulate.simulator import simulate

    root = tmp_path_factory.mktemp("ind")
    simulate(root / "raw", "intersection", minutes=0.5, recordings=2, seed=5)
    return root / "raw"


IND_BAD = {  # 16.12 on inD files: (file, line, old, new) -> the error's text
    "duplicate trackId in tracksMeta": ("00_tracksMeta.csv", 3, "0,1,", "0,0,", "00_tracksMeta.csv: line 3: column "
                                        "'trackId': 0 repeats an earlier row"),
    "frameRate 1e-9": ("01_recordingMeta.csv", 2, ",25.0,", ",1e-9,", "01_recordingMeta.csv: line 2: column "
                       "'frameRate': 1e-09 is outside [1, 1000]"),
    "recordingMeta without a map": ("01_recordingMeta.csv", 2, "1,5,", "1,9,", "01_recordingMeta.csv: no map "
                                    "maps/lanelets/*/location9.osm"),
}


@pytest.mark.parametrize("case", sorted(IND_BAD))
def test_bad_ind_files_are_one_line_and_skippable(ind_raw: Path, tmp_path: Path, case: str) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(ind_raw, raw)
    name, line, old, new, needle = IND_BAD[case]
    _edit_line(raw / "data" / name, line, old, new)
    _one_error(_prepare_cli("inD", raw, tmp_path / "staged"), needle)
    skipped = _prepare_cli("inD", raw, tmp_path / "staged", "--skip-bad")
    assert skipped.returncode == 0 and needle in skipped.stderr, skipped.stderr
    staged = sorted(p.stem for p in (tmp_path / "staged" / "tracks").rglob("*.parquet"))
    assert staged == (["01"] if name.startswith("00") else ["00"])


def _outputs(root: Path) -> dict[str, str]:
    """The data a stage produced (tables, shards, store arrays), by content; manifests hold mtimes."""
    return {k: v for k, v in _snapshot(root).items() if k.endswith((".parquet", ".npy"))}


def _killed_then_finished(call: str, kills: list[int]) -> int:
    """Run ``call`` killed (SIGKILL, no cleanup) just before each n-th atomic rename of ``kills``,
    each run resuming the last, then once to the end; returns how many runs were killed."""
    from tests.fakes import killed_at_rename

    killed = 0
    for n in kills:
        proc = subprocess.run([sys.executable, "-c", killed_at_rename(n, call)], cwd=REPO, capture_output=True,
                              timeout=300)
        assert proc.returncode in (-9, 0), proc.stderr.decode()
        killed += proc.returncode == -9
    proc = subprocess.run([sys.executable, "-c", call], cwd=REPO, capture_output=True, timeout=300)
    assert proc.returncode == 0, proc.stderr.decode()
    return killed


def test_kills_at_random_moments_end_where_an_uninterrupted_run_does(tmp_path: Path) -> None:
    """prepare and sample killed at random moments (seeded) and rerun give the same tables,
    shards and stores as one uninterrupted run, and leave no temporary behind."""
    import numpy as np

    rng = np.random.default_rng(0)
    raw = write_interaction_release(tmp_path / "raw", recordings=4)
    clean, killed = tmp_path / "clean", tmp_path / "killed"
    prepare("interaction", raw, clean, workers=1)
    sample(clean, joint=True, workers=1)
    prep = f"from pipeline.staging.prepare import prepare; prepare('interaction', r'{raw}', r'{killed}', workers=1)"
    samp = f"from pipeline.sampling.sampler import sample; sample(r'{killed}', joint=True, workers=1)"
    assert _killed_then_finished(prep, rng.integers(1, 8, size=3).tolist()) >= 2
    assert _killed_then_finished(samp, rng.integers(1, 8, size=3).tolist()) >= 2
    assert _outputs(killed) == _outputs(clean)
    assert not [p for p in killed.rglob("*") if p.name.startswith(".tmp-") or p.name == ".staging"]


def test_fit_killed_at_random_moments_resumes_to_the_same_weights(sim_data: Path, tmp_path: Path) -> None:
    import numpy as np
    import torch

    from model.config import TrainConfig
    from model.training.loop import fit
    from tests.fakes import CHEAP

    # Killed before its 1st, 2nd or 3rd checkpoint rename (seeded), resumed once to the end: the
    # uninterrupted reference trains in this process, the killed run in two others.
    rng = np.random.default_rng(3)
    fit(sim_data, tmp_path / "clean", "starnet", CHEAP, TrainConfig(epochs=2, batch_size=32, lr=1e-3, seed=0))
    call = ("from model.config import TrainConfig; from model.training.loop import fit; from tests.fakes import CHEAP\n"
            "cfg = TrainConfig(epochs=2, batch_size=32, lr=1e-3, seed=0)\n"
            f"fit(r'{sim_data}', r'{tmp_path / 'killed'}', 'starnet', CHEAP, cfg, resume=True)\n")
    assert _killed_then_finished(call, rng.integers(1, 4, size=1).tolist()) == 1
    for name in ("last.pt", "best.pt"):
        a, b = (torch.load(tmp_path / run / name, weights_only=True)["model"] for run in ("clean", "killed"))
        assert a.keys() == b.keys()
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
