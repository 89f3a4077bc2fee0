"""`starnet sample` on the real shared INTERACTION data: the independent reference figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl

from pipeline import kinematics
from pipeline.config import SampleConfig
from pipeline.frames import to_global
from pipeline.sampling.layout import decoded, table_arrays
from pipeline.sampling.tensor_store import open_joint, open_store
from pipeline.views.query import connect

REPO = Path(__file__).resolve().parents[1]
CFG = SampleConfig()
JOINT_K = {  # ../shared/data/README.md
    "train": [3654, 11479, 19205, 20718, 16971, 11597, 6717, 6555],
    "val": [1231, 3952, 7545, 8013, 6818, 4360, 2352, 2172],
}


def test_sample_counts(sampled_interaction: Path) -> None:
    con = connect(sampled_interaction)
    counts = dict(con.execute("SELECT split, count(*) FROM samples GROUP BY split").fetchall())
    assert counts == {"train": 96_896, "val": 36_443}
    assert con.execute("SELECT count(DISTINCT sample_id) FROM samples").fetchone()[0] == 133_339
    for split, per_k in JOINT_K.items():
        got = dict(con.execute(f"SELECT k, count(*) FROM joint_samples WHERE split = '{split}' GROUP BY k").fetchall())
        assert [got.get(k, 0) for k in range(1, 9)] == per_k
    for split, n in (("train", 96_896), ("val", 36_443)):
        meta, _ = open_store(sampled_interaction / "store" / split)
        assert meta["count"] == n


def test_constant_velocity_reference(sampled_interaction: Path, tmp_path: Path) -> None:
    out = tmp_path / "cv.json"
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "evaluate", "--model", "cv", "--data",
                           str(sampled_interaction), "--split", "val", "--json", str(out)],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    overall = json.loads(out.read_text())["results"]["cv"]["overall"]
    assert overall["samples"] == 36_443
    assert round(overall["minADE"], 3) == 1.342
    assert round(overall["minFDE"], 3) == 3.680
    assert "interaction/DR_USA_Roundabout_FT" in proc.stdout


def _some_samples(data: Path, n: int = 300) -> pl.DataFrame:
    """``n`` samples drawn (seeded) from one shard of every (location, split) folder: every
    scenario and both splits, without reading all 133k samples' arrays (the view's reservoir
    sample of ``SELECT *`` decodes every row: ~20 s of the suite per call)."""
    folders = sorted({p.parent for p in (data / "samples").rglob("*.parquet")})
    rng = np.random.default_rng(7)
    shards = [rng.choice(sorted(folder.glob("*.parquet"))) for folder in folders]
    return pl.read_parquet(shards, hive_partitioning=True).sample(n, seed=7)


def test_local_frame_round_trip_to_raw_positions(sampled_interaction: Path) -> None:
    samples = _some_samples(sampled_interaction).with_row_index("i")
    con = connect(sampled_interaction)
    wanted = samples.select("i", "location", "recording", "track_id",
                            (pl.col("t0_step") - CFG.history + 1).alias("first"),
                            (pl.col("t0_step") + CFG.future).alias("last"))
    con.register("wanted", wanted.to_arrow())
    raw = con.sql("SELECT i, x, y FROM tracks JOIN wanted USING (location, recording, track_id) "
                  "WHERE step BETWEEN first AND last ORDER BY i, step").pl()
    assert raw.height == samples.height * (CFG.history + CFG.future)  # every step of every window
    raw_xy = raw.select("x", "y").to_numpy().reshape(samples.height, CFG.history + CFG.future, 2)
    arrays = table_arrays(samples.to_arrow(), CFG)
    local = np.concatenate([decoded(arrays, "tracks_xy")[:, 0], decoded(arrays, "future")], axis=1)
    back = to_global(local, samples.select("x0", "y0").to_numpy(), samples["psi0"].to_numpy())
    assert np.linalg.norm(back - raw_xy, axis=-1).max() <= 0.0071  # each local axis rounded to 5 mm


def test_past_actions_reproduce_the_past(sampled_interaction: Path) -> None:
    samples = _some_samples(sampled_interaction)
    arrays = table_arrays(samples.to_arrow(), CFG)
    past = decoded(arrays, "tracks_xy")[:, 0]  # (S, H, 2)
    actions = decoded(arrays, "actions")
    states = kinematics.rollout(past[:, 0, 0], past[:, 0, 1], samples["past_psi_start"].to_numpy(),
                                samples["past_v_start"].to_numpy(), actions[..., 0], actions[..., 1],
                                samples["length"].to_numpy() / 2)
    err = np.linalg.norm(states[:, :, :2] - past[:, 1:], axis=-1)
    assert err.max() < 0.03  # a few centimetres (as stored: centimetres, float16 actions)
    # The last acceleration brings the model to the dataset's speed at t0.
    np.testing.assert_allclose(np.abs(states[:, -1, 3]), samples["v0"].to_numpy(), atol=2e-3)


def test_joint_candidates_are_in_every_context(sampled_interaction: Path) -> None:
    con = connect(sampled_interaction)
    joints = con.sql("SELECT * FROM joint_samples USING SAMPLE 400 ROWS (reservoir, 3)").pl()
    ids = sorted({s for row in joints["candidate_sample_ids"].to_list() for s in row})
    nbrs = dict(con.execute("SELECT sample_id, neighbour_ids FROM samples WHERE list_contains(?, sample_id)",
                            [ids]).fetchall())
    for row in joints.iter_rows(named=True):
        k = row["k"]
        assert 1 <= k <= CFG.joint_max_agents and len(row["candidates"]) == k
        assert row["candidates"][0] == row["virtual_ego"]
        index = np.asarray(row["context_index"]).reshape(k, k)
        for a, sid in enumerate(row["candidate_sample_ids"]):
            ctx = nbrs[sid]
            assert index[a, a] == 0  # each context's own target is row 0
            for b, agent in enumerate(row["candidates"]):
                assert ctx[index[a, b]] == agent


def test_joint_store_index_places_every_candidate_in_every_frame(sampled_interaction: Path) -> None:
    """A joint scene in the store is K rows of the single-agent arrays: agent j's t0 position in
    candidate k's frame (row context[k, j] of k's tracks), mapped to the map frame, is j's origin."""
    path = sampled_interaction / "store" / "val"
    meta, arrays = open_store(path)
    rows, context = open_joint(path)
    assert meta["joint_count"] == meta["count"] == 36_443
    # Every target is the virtual ego of exactly one scene; K histogram as in the shards.
    np.testing.assert_array_equal(np.sort(rows[:, 0]), np.arange(meta["count"]))
    assert np.bincount((rows >= 0).sum(1))[1:].tolist() == JOINT_K["val"]
    origin = np.asarray(arrays["origin"])
    for s in np.random.default_rng(0).choice(len(rows), 300, replace=False):
        k = int((rows[s] >= 0).sum())
        for a in range(k):
            slots = context[s, a, :k]
            assert slots[a] == 0 and (slots >= 0).all()
            own = rows[s, a]
            local = np.asarray(arrays["tracks_xy"][own, slots, -1], dtype=np.float64)[None] / 100.0
            assert arrays["tracks_mask"][own, slots, -1].all()
            where = to_global(local, origin[own, None, :2], origin[own, 2:3])[0]
            np.testing.assert_allclose(where, origin[rows[s, :k], :2], atol=0.01)
