"""`starnet sample` on hand-built scenes with known answers, the tensor store, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from model.data import StoreDataset
from pipeline.config import SampleConfig
from pipeline.errors import InputError
from pipeline.frames import to_global
from pipeline.sampling.layout import ARRAYS, LAYOUT, SCALAR_INDEX, XY, decoded, dim_sizes, scalar, table_arrays
from pipeline.sampling.sample_tables import sample_schema
from pipeline.sampling.sampler import sample
from pipeline.sampling.tensor_store import is_current, open_store
from pipeline.staging.prepare import prepare
from pipeline.views.query import connect
from tests.fakes import HEADER, killed_at_rename, write_interaction_release

REPO = Path(__file__).resolve().parents[1]
CFG = SampleConfig()


def _scene(root: Path, tracks: dict[int, tuple[np.ndarray, np.ndarray]], first_frame: int = 1) -> Path:
    """An INTERACTION-layout release whose recording 000 holds the given cars (x, y per frame)."""
    raw = write_interaction_release(root / "raw", recordings=1, val=())
    rows = [HEADER]
    for tid, (x, y) in sorted(tracks.items()):
        vx = np.gradient(x, 0.1)
        vy = np.gradient(y, 0.1)
        psi = np.arctan2(vy, vx)
        for k in range(len(x)):
            f = first_frame + k
            rows.append(f"{tid},{f},{100 * f},car,{x[k]:.3f},{y[k]:.3f},{vx[k]:.3f},{vy[k]:.3f},{psi[k]:.4f},4.5,1.8")
    (raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_000.csv").write_text("\n".join(rows) + "\n")
    prepare("interaction", raw, root / "staged", workers=1)
    return root / "staged"


def test_known_windows_targets_and_joint_sets(tmp_path: Path) -> None:
    n = 100  # frames 1..100: windows (55 steps) start at steps 1, 16, 31, 46; 61 + 54 > 100
    t = np.arange(n)
    tracks = {
        1: (10.0 + 1.0 * t, np.full(n, 1.75)),  # A
        2: (25.0 + 1.0 * t, np.full(n, 1.75)),  # B: 15 m ahead of A, always
        3: (200.0 - 0.0 * t, np.full(n, 5.25)),  # C: parked far away, never within 20 m
        # D: 80 m behind A at first, closing in (accelerating) to 10 m by the end of the first window
        4: (10.0 + 1.0 * t - 80.0 + 70.0 * (np.minimum(t, 54) / 54) ** 2, np.full(n, 5.25)),
    }
    data = _scene(tmp_path, tracks)
    sample(data, joint=True, workers=1)
    con = connect(data)
    windows = con.execute("SELECT DISTINCT t0_step FROM samples ORDER BY 1").fetchall()
    assert windows == [(25,), (40,), (55,), (70,)]  # t0 = start + 24
    assert con.execute("SELECT count(*) FROM samples").fetchone()[0] == 16  # 4 cars x 4 windows
    sets = {(t0, ego): cands for t0, ego, cands in con.execute(
        "SELECT t0_step, virtual_ego, candidates FROM joint_samples").fetchall()}
    assert sets[(25, 1)] == [1, 4, 2]  # by minimum distance: D comes to 10.6 m, B stays at 15 m
    assert sets[(25, 2)] == [2, 1]  # D gets no closer to B than 25 m
    assert sets[(25, 3)] == [3]
    # D is 66 m from A at t0 = 25, beyond the 50 m radius: not in A's context (what a single-agent
    # model reads), but a joint-only row after it, so the joint index stays valid.
    rows = {tid: (ids, ctx, extra) for tid, ids, ctx, extra in con.execute(
        "SELECT track_id, neighbour_ids, num_neighbours, num_joint_only FROM samples WHERE t0_step = 25").fetchall()}
    assert abs(tracks[4][0][24] - tracks[1][0][24]) > CFG.agent_radius_m
    assert rows[1][0][:4] == [1, 2, 4, -1] and rows[1][1:] == (1, 1)  # C (166 m, no joint set): absent
    # A's set {A, D, B} makes D joint-only for B (81 m) and both A (66 m) and B for D, nearest first.
    assert rows[2][0][:4] == [2, 1, 4, -1] and rows[2][1:] == (1, 1)
    assert rows[4][0][:4] == [4, 1, 2, -1] and rows[4][1:] == (0, 2)
    assert con.execute("SELECT sum(num_neighbours) FROM samples").fetchone()[0] == sum(
        len([b for b in (1, 2, 4) if b != a and abs(tracks[a][0][t] - tracks[b][0][t]) <= CFG.agent_radius_m])
        for a in (1, 2, 4) for t in (24, 39, 54, 69))  # every context is the radius at t0, C never near
    _single_agent_models_do_not_read_joint_only_rows(data, con)


def _single_agent_models_do_not_read_joint_only_rows(data: Path, con) -> None:
    """Moving A's joint-only row (D) leaves a single-agent model's prediction for A unchanged;
    moving its context row (B) does not, and the joint dataset still serves D's row."""
    import torch

    from model.data import JointStoreDataset
    from model.starnet import StarNet
    from tests.fakes import SMALL

    ids = pl.read_parquet(data / "store" / "train" / "index.parquet")["sample_id"].to_list()
    row = ids.index(con.execute("SELECT sample_id FROM samples WHERE t0_step = 25 AND track_id = 1").fetchone()[0])
    torch.manual_seed(0)
    model = StarNet(SMALL).eval()
    ds = StoreDataset(data / "store" / "train")
    joint = JointStoreDataset(data / "store" / "train")

    def moved(source: StoreDataset, agent_row: int) -> dict:
        xy = np.array(source.arrays["tracks_xy"])
        xy[row, agent_row] += 300
        source.arrays = source.arrays | {"tracks_xy": xy}
        return source.__getitems__([row])

    base = ds.__getitems__([row])
    assert base.agent_mask[0].tolist()[:3] == [True, True, False]
    with torch.no_grad():
        out = model(base)[0]
        torch.testing.assert_close(model(moved(StoreDataset(data / "store" / "train"), 2))[0], out)
        assert (model(moved(StoreDataset(data / "store" / "train"), 1))[0] - out).abs().max() > 1e-4
    as_stored = joint.rows_ds.__getitems__([row])
    served = moved(joint.rows_ds, 2)
    assert served.agent_mask[0].tolist()[:3] == [True, True, True]
    torch.testing.assert_close(served.tracks[0, 2, :2] - as_stored.tracks[0, 2, :2],
                               torch.full((2, 25), 3.0), atol=1e-4, rtol=0)


def shard_path_of(data: Path) -> Path:
    return next((data / "samples").rglob("*.parquet"))


def test_store_size_precision_and_staleness(tmp_path: Path) -> None:
    n = 120
    t = np.arange(n)
    tracks = {i: (5.0 * i + 0.8 * t, np.full(n, 1.75 + 3.5 * (i % 2))) for i in range(1, 7)}
    data = _scene(tmp_path, tracks)
    sample(data, workers=1)
    store = data / "store" / "train"
    meta, _arrays = open_store(store)
    size = sum(p.stat().st_size for p in store.glob("*.npy")) / meta["count"]
    assert size <= 16 * 1024
    ds = StoreDataset(store)
    batch = ds.__getitems__(list(range(len(ds)))[::-1])
    order = np.arange(len(ds))[::-1]
    index = pl.read_parquet(store / "index.parquet")
    # The shards hold the store's values: the store copies them, it does not encode again.
    shard = pq.read_table(shard_path_of(data))
    at = {sid: i for i, sid in enumerate(shard["sample_id"].to_pylist())}
    in_shard = table_arrays(shard, CFG)
    for name in ARRAYS:
        np.testing.assert_array_equal(_arrays[name], in_shard[name][[at[s] for s in index["sample_id"]]], name)
    # Rounded once from the recorded positions: the future back in the map frame is within 5 mm
    # of each axis's rounding (7.1 mm as a distance).
    tracks_table = pl.read_parquet(next((data / "tracks").rglob("*.parquet")))
    recorded = {(tid, step): (x, y)
                for tid, step, x, y in tracks_table.select("track_id", "step", "x", "y").iter_rows()}
    truth = np.array([[recorded[(tid, t0 + k)] for k in range(1, CFG.future + 1)]
                      for tid, t0 in zip(index["track_id"], index["t0_step"], strict=True)])
    origin = decoded(_arrays, "origin")
    back = to_global(decoded(_arrays, "future"), origin[:, :2], origin[:, 2])
    assert np.linalg.norm(back - truth, axis=-1).max() <= 0.0071
    single = ds[3]
    assert np.array_equal(single.future[0].numpy(), batch.future[len(ds) - 1 - 3].numpy())
    # The layout is declared once: the files are LAYOUT's (shapes, dtypes), decoded() gives what the
    # Dataset gives, the shards are sample_schema's, and data/README.md tables the same arrays.
    for name, spec in LAYOUT.items():
        arr = _arrays[name]
        assert arr.shape == spec.shape(meta["count"], dim_sizes(CFG)), name
        assert arr.dtype == (np.int16 if spec.dtype == XY else np.dtype(spec.dtype)), name
    assert np.allclose(decoded(_arrays, "future")[order], batch.future.numpy(), atol=1e-6)
    assert np.array_equal(scalar(_arrays, "v0")[order], batch.scalars[:, SCALAR_INDEX["v0"]].numpy())
    assert pq.read_schema(shard_path_of(data)).remove_metadata() == sample_schema(CFG)
    store_doc = (REPO / "data" / "README.md").read_text().split("### The tensor store", 1)[1].split("\n## ", 1)[0]
    documented = {c.strip() for row in store_doc.splitlines() if row.startswith("| ")
                  for c in row.split("|")[1].split(",")} - {"file"}
    assert set(ARRAYS) <= documented and documented - set(ARRAYS) <= {
        "index.parquet", "joint_rows", "joint_context", "joint_index.parquet", "meta.json"}
    # Touching a shard makes the store stale; the next sample run rebuilds it.
    shard_path = next((data / "samples").rglob("*.parquet"))
    st = shard_path.stat()
    os.utime(shard_path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert not is_current(data, "train", CFG)
    with pytest.raises(InputError, match="changed since; run 'starnet sample'"):  # fit, evaluate, plot read it so
        StoreDataset(store)
    sample(data, workers=1)
    assert is_current(data, "train", CFG) and len(StoreDataset(store)) == len(ds)


def test_bad_staged_folders(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="missing staged table 'tracks'"):
        sample(tmp_path, workers=1)
    n = 80
    data = _scene(tmp_path / "a", {1: (np.arange(n) * 1.0, np.full(n, 1.75))})
    manifest = json.loads((data / "_manifest.json").read_text())
    for entry in manifest["entries"].values():
        entry["config_hash"] = "0123456789abcdef"
    (data / "_manifest.json").write_text(json.dumps(manifest))
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "sample", "--data", str(data)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 1 and "staged with another configuration" in proc.stderr


def test_interrupted_sampling_resumes(tmp_path: Path) -> None:
    raw = write_interaction_release(tmp_path / "raw", recordings=4)
    data = tmp_path / "staged"
    prepare("interaction", raw, data, workers=1)
    # Killed on the second shard's rename: the first shard and its manifest update are complete.
    script = killed_at_rename(3, f"from pipeline.sampling.sampler import sample; sample(r'{data}', workers=1)")
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, timeout=120)
    assert proc.returncode == -9
    assert not list((data / "samples").rglob("*.parquet")), "a killed run lands nothing"
    report = sample(data, workers=1)
    assert report.current == 0 and report.resumed == 1 and report.staged == 4  # the killed run's shard adopted
    assert not [p for p in data.rglob("*") if p.name.startswith(".tmp-") or p.name == ".staging"]
    assert report.samples == connect(data).execute("SELECT count(*) FROM samples").fetchone()[0] > 0


def test_sample_show_pictures(tmp_path: Path) -> None:
    n = 100
    t = np.arange(n)
    data = _scene(tmp_path, {1: (10.0 + t, np.full(n, 1.75)), 2: (25.0 + t, np.full(n, 1.75))})
    sample(data, joint=True, workers=1)
    for sid in ("interaction:DR_TEST_Road:000:25:1", "interaction:DR_TEST_Road:000:25:j1"):
        png = tmp_path / "p.png"
        proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "sample", "show", sid, "--data", str(data),
                               "--png", str(png)], capture_output=True, text=True, cwd=REPO, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
        png.unlink()
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "sample", "show", "interaction:DR_TEST_Road:000:25:9",
                           "--data", str(data)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 1 and "not found in samples" in proc.stderr
