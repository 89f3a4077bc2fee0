"""joint-StarNet: the Figure 4 mask, equivariance to renumbering, mixed-K batching, training."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from model.batch import Batch
from model.config import TrainConfig
from model.data import JointStoreDataset, StoreDataset
from model.inference.evaluate import evaluate_joint_run, evaluate_run, evaluate_table
from model.inference.metrics import joint_metrics
from model.inference.predict import predict
from model.inference.prediction_plot import plot_prediction
from model.joint import JointStarNet, full_mix, joint_attention_mask
from model.run import RunConfig
from model.training.loop import fit
from pipeline.errors import InputError
from pipeline.sampling.tensor_store import open_store
from tests.fakes import CHEAP, SMALL

REPO = Path(__file__).resolve().parents[1]


def test_mask_for_three_agents_in_cyclic_order_is_figure_4() -> None:
    k = 3
    agent_of = torch.tensor([[(f + p) % k for p in range(k)] for f in range(k)])[None]  # frame f: f, f+1, ...
    allowed = joint_attention_mask(agent_of, torch.ones(1, k, k, dtype=torch.bool))[0].int().numpy()
    # Figure 4: block (0, 0) is the identity; each block is its left neighbour shifted left by one.
    for row in range(k):
        block = [allowed[row * k:(row + 1) * k, c * k:(c + 1) * k] for c in range(k)]
        if row == 0:
            np.testing.assert_array_equal(block[0], np.eye(k, dtype=int))
        for c in range(1, k):
            np.testing.assert_array_equal(block[c], np.roll(block[c - 1], -1, axis=1))
    assert allowed.sum() == k * k * k  # every token sees the same agent in each of the K frames
    no_mask = joint_attention_mask(agent_of, torch.ones(1, k, k, dtype=torch.bool), masked=False)
    assert bool(no_mask.all())


def test_padding_tokens_attend_only_to_themselves() -> None:
    valid = torch.zeros(1, 3, 3, dtype=torch.bool)
    valid[0, :2, :2] = True  # a K = 2 scene padded to 3
    allowed = joint_attention_mask(torch.arange(3).expand(1, 3, 3), valid)[0]
    real = valid.reshape(9)
    assert not allowed[real][:, ~real].any() and not allowed[~real][:, real].any()
    assert torch.equal(allowed[~real][:, ~real], torch.eye(int((~real).sum()), dtype=torch.bool))


@pytest.mark.parametrize(("masked", "residual"), [(True, False), (False, False), (True, True)])
def test_mix_computes_the_full_masked_attentions_rows_z_kk(sim_data: Path, masked: bool, residual: bool) -> None:
    """mix computes only the queries z^k_k: exactly the rows the full K^2 x K^2 form decodes, on
    real scenes of every K in one padded batch."""
    ds = JointStoreDataset(sim_data / "store" / "train")
    batch = ds.__getitems__(_scenes(ds, sorted(set(ds.k.tolist()))))
    torch.manual_seed(0)
    model = JointStarNet(replace(SMALL, joint_mask=masked, joint_residual=residual)).eval()
    torch.nn.init.normal_(model.joint.out_proj.weight, std=0.1)  # the residual form's zeros would hide it
    with torch.no_grad():
        z, _ = model.encode(batch, batch.context.clamp(min=0))
        torch.testing.assert_close(model.mix(z, batch), full_mix(model, z, batch), atol=1e-5, rtol=1e-5)


def _scenes(ds: JointStoreDataset, ks: list[int]) -> list[int]:
    """One scene index per wanted K."""
    return [int(np.flatnonzero(ds.k == k)[0]) for k in ks]


def _model(masked: bool = True, context_residual: bool = False) -> JointStarNet:
    torch.manual_seed(0)
    model = JointStarNet(replace(SMALL, joint_mask=masked, context_residual=context_residual)).eval()
    if context_residual:  # its zero-initialised projection would hide the context's reading
        torch.nn.init.normal_(model.mha.out_proj.weight, std=0.3)
    return model


def test_joint_outputs_are_equivariant_to_renumbering_the_agents(sim_data: Path) -> None:
    ds = JointStoreDataset(sim_data / "store" / "train")
    k = int(ds.k.max())
    assert k >= 3, "the simulated scene should have joint sets of at least 3 agents"
    scene = _scenes(ds, [k])
    batch = ds.__getitems__(scene)
    perm = torch.roll(torch.arange(k), 1).flip(0)  # new candidate c is old candidate perm[c]
    # Every per-row tensor permuted; the scene structure stays, the context index renumbered.
    per_row = {f.name: getattr(batch, f.name)[perm] for f in fields(Batch)}
    renum = replace(batch, **per_row, row=batch.row[perm], context=batch.context[perm][:, perm])
    for masked, residual in ((True, False), (False, False), (True, True)):
        model = _model(masked, residual)
        with torch.no_grad():
            pos, logits, _ = model(batch)
            pos2, logits2, _ = model(renum)
        torch.testing.assert_close(pos2, pos[perm], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(logits2, logits[perm], atol=1e-5, rtol=1e-5)


def test_a_batch_of_mixed_k_equals_the_scenes_one_by_one(sim_data: Path) -> None:
    ds = JointStoreDataset(sim_data / "store" / "train")
    ks = sorted(set(ds.k.tolist()))
    assert len(ks) >= 3
    scenes = _scenes(ds, ks[::-1])
    model = _model()
    with torch.no_grad():
        together, lt, _ = model(ds.__getitems__(scenes))
        alone = [model(ds.__getitems__([s])) for s in scenes]
    torch.testing.assert_close(together, torch.cat([a[0] for a in alone]), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(lt, torch.cat([a[1] for a in alone]), atol=1e-5, rtol=1e-5)


def test_the_mask_changes_what_a_candidate_sees(sim_data: Path) -> None:
    ds = JointStoreDataset(sim_data / "store" / "train")
    batch = ds.__getitems__(_scenes(ds, [int(ds.k.max())]))
    masked, unmasked = _model(True), _model(False)
    unmasked.load_state_dict(masked.state_dict())
    with torch.no_grad():
        assert not torch.allclose(masked(batch)[0], unmasked(batch)[0])


def test_scene_wta_trains_joint_models_and_refuses_single_agent_ones(sim_data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, max_val_samples=40, scene_wta=0.5)
    report = fit(sim_data, tmp_path / "scene", "joint-starnet", CHEAP, cfg)
    assert report.epochs_run == 1 and np.isfinite(report.best_val["val_minADE"])
    assert RunConfig.load(tmp_path / "scene").train_config.scene_wta == 0.5
    with pytest.raises(InputError, match="--set scene_wta: only joint models"):
        fit(sim_data, tmp_path / "single", "starnet", CHEAP, cfg)
    assert not (tmp_path / "single").exists()
    with pytest.raises(InputError, match="--set scene_wta"):
        TrainConfig(scene_wta=1.5)


def test_fit_and_evaluate_joint_starnet(sim_data: Path, tmp_path: Path) -> None:
    report = fit(sim_data, tmp_path / "run", "joint-starnet", CHEAP, TrainConfig(epochs=1, batch_size=8, lr=1e-3))
    assert report.epochs_run == 1 and np.isfinite(report.best_val["val_minADE"])
    results = evaluate_run(tmp_path / "run", sim_data, "val")
    meta, _ = open_store(sim_data / "store" / "val")
    # With --joint every target is the virtual ego of exactly one scene: one prediction each.
    assert results["overall"]["samples"] == meta["count"] == meta["joint_count"]
    md, csv_file = tmp_path / "t.md", tmp_path / "t.csv"
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "evaluate", "--table", str(tmp_path / "run"),
                           "--markdown", str(md), "--csv", str(csv_file)], capture_output=True, text=True, cwd=REPO,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = md.read_text().splitlines()
    assert lines[2].startswith("| model | run | inD ADE | inD FDE | inD MR | minJointADE")
    first = lines[4:lines.index("", 4)]
    assert [line.split("|")[1].strip() for line in first] == ["cv", "joint-starnet"]
    per_k = lines[lines.index("minJointFDE per scene size K (scenes)"):]
    assert per_k[2].startswith("| model | run | K=1 (") and per_k[4].startswith("| joint-starnet |")
    rows = list(csv.DictReader(csv_file.open()))
    assert rows[1]["model"] == "joint-starnet" and float(rows[1]["scenes"]) == meta["joint_count"]
    assert float(rows[1]["inD minADE"]) == pytest.approx(results["overall"]["minADE"])
    _, scenes = evaluate_joint_run(tmp_path / "run", sim_data, "val")
    assert float(rows[1]["minJointADE"]) == pytest.approx(scenes["minJointADE"])  # the table shows the scene figure
    ks = sorted(int(c.split()[0][2:]) for c in scenes if c.endswith(" minJointFDE"))
    assert sum(scenes[f"K={k} scenes"] for k in ks) == scenes["scenes"]
    assert [float(c) for c in per_k[4].strip("|").split("|")[2:]] == pytest.approx(
        [scenes[f"K={k} minJointFDE"] for k in ks], abs=5e-4)
    sid = pq.read_table(sim_data / "store" / "val" / "index.parquet")["sample_id"][3].as_py()
    plot_prediction(tmp_path / "run", sim_data, sid, tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_joint_metrics_on_a_hand_built_scene() -> None:
    f = 30
    t = np.arange(1, f + 1)[:, None] * 0.1
    # Scene 0: two agents 1 m apart side by side (width 1.8: they overlap) in mode 0, 5 m apart in mode 1.
    a = np.concatenate([t * [10, 0], t * [10, 0] + [0, 5]])
    pred = np.zeros((2, 2, f, 2))
    pred[0, 0] = pred[0, 1] = t * [10, 0]
    pred[1, 0] = t * [10, 0] + [0, 1]
    pred[1, 1] = t * [10, 0] + [0, 5]
    gt = np.stack([a[:f], a[f:]])  # mode 1 is exact for both agents
    out = joint_metrics(pred, gt, np.array([0, 0]), pred, np.array([1.8, 1.8]))
    assert out["scenes"] == 1 and out["minJointADE"] == pytest.approx(0.0) and out["minJointFDE"] == pytest.approx(0)
    assert out["cross_collision"] == pytest.approx(0.5)  # one of the two modes collides


def test_warm_start_from_a_starnet_run(sim_data: Path, tmp_path: Path) -> None:
    """`fit --init`: joint-StarNet from a StarNet run gets everything but the Joint MHA; with the
    residual form it then predicts exactly what the StarNet run does; mismatches are refused."""
    from model.run import warm_start
    from model.starnet import StarNet
    from pipeline.errors import InputError

    cfg = replace(CHEAP, map_chunks=0, neighbours=0, joint_residual=True)  # no caps: the same rows in both
    fit(sim_data, tmp_path / "single", "starnet", cfg, TrainConfig(epochs=1, batch_size=16, lr=1e-3))
    state = torch.load(tmp_path / "single" / "best.pt", weights_only=True)["model"]
    torch.manual_seed(1)
    joint = JointStarNet(cfg)
    warm = warm_start(joint, tmp_path / "single")
    assert set(warm.loaded) == set(state) and warm.new and all(n.startswith("joint.") for n in warm.new)
    for name, tensor in joint.state_dict().items():
        if name in state:
            torch.testing.assert_close(tensor, state[name], rtol=0, atol=0)
    single = StarNet(cfg)
    single.load_state_dict(state)
    ds = JointStoreDataset(sim_data / "store" / "val")
    batch = ds.__getitems__(_scenes(ds, [int(ds.k.max())]))
    with torch.no_grad():
        torch.testing.assert_close(joint.eval()(batch)[0], single.eval()(batch)[0], atol=1e-5, rtol=1e-5)
        paper = JointStarNet(replace(cfg, joint_residual=False))
        warm_start(paper, tmp_path / "single")  # the paper's form replaces z^k_k by the fresh MHA's output
        assert (paper.eval()(batch)[0] - single(batch)[0]).abs().max() > 1e-3
    # A single-agent run's scene figures: its candidates' own predictions under one mode index.
    table = evaluate_table([tmp_path / "single"], "val", sim_data)
    scene_rows = ds.rows[ds.rows >= 0]
    pos, _ = predict(single, StoreDataset(sim_data / "store" / "val"), np.arange(len(ds.rows_ds)))
    gt = ds.rows_ds.__getitems__(scene_rows.tolist()).future.numpy()
    expected = joint_metrics(pos[scene_rows], gt, np.repeat(np.arange(len(ds)), ds.k), pos[scene_rows],
                             np.ones(len(scene_rows)))
    assert table[1]["scenes"] == len(ds) and table[1]["minJointADE"] == pytest.approx(expected["minJointADE"], rel=1e-4)
    assert table[1]["minJointFDE"] == pytest.approx(expected["minJointFDE"], rel=1e-4)
    with pytest.raises(InputError, match="sizes differ"):
        warm_start(JointStarNet(replace(cfg, d_track=64)), tmp_path / "single")
    with pytest.raises(InputError, match="missing"):
        warm_start(joint, tmp_path / "nothing")
    # Through fit: config.json records the run and the checkpoint's hash; a resume keeps the record.
    fit(sim_data, tmp_path / "joint", "joint-starnet", cfg, TrainConfig(epochs=1, batch_size=8, lr=1e-3,
                                                                         max_val_samples=16), init=tmp_path / "single")
    record = json.loads((tmp_path / "joint" / "config.json").read_text())["init"]
    assert record["run"] == str((tmp_path / "single").resolve())
    assert record["checkpoint_sha256"] == warm.checkpoint_sha256
    fit(sim_data, tmp_path / "joint", "joint-starnet", cfg, TrainConfig(epochs=2, batch_size=8, lr=1e-3,
                                                                         max_val_samples=16), resume=True)
    assert json.loads((tmp_path / "joint" / "config.json").read_text())["init"] == record


def test_table1_protocol_warm_starts_the_joint_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """benchmarks/table1.py: every row the same CPU-minutes, the joint rows half of them
    after a half-budget StarNet they start from, and no joint run before that StarNet has finished."""
    import argparse

    from benchmarks import table1

    args = argparse.Namespace(data=tmp_path / "staged", runs=tmp_path / "runs", cpu_minutes=30.0, minutes=0.0,
                              recipe="cpu", threads=1, seed=0, device="cpu", batch_size=None, lr=None, size=None,
                              epochs=None, models=list(table1.MODELS), no_warm_start=False)
    jobs = {j.name: j for j in table1.table_jobs(args)}
    assert next(iter(jobs)) == table1.HALF and len(jobs) == 7 and "mlp" in jobs

    def budget(job: table1.Job) -> float:
        return float(job.args[job.args.index("--cpu-budget") + 1])

    for name in table1.MODELS:
        warm = name in table1.JOINT
        assert jobs[name].after == (table1.HALF if warm else None)
        assert budget(jobs[name]) + (budget(jobs[table1.HALF]) if warm else 0.0) == 30.0
        assert ("--init" in jobs[name].args) == warm
    assert str(args.runs / table1.HALF) in jobs["joint-starnet"].args
    # No epoch cap unless asked: the recipe's own (the paper's schedule is 10 epochs).
    assert all("--epochs" not in j.args for j in jobs.values())
    paper = table1.table_jobs(argparse.Namespace(**{**vars(args), "recipe": "paper", "epochs": 10,
                                                    "models": ["joint-starnet"]}))
    assert [j.args[j.args.index("--epochs") + 1] for j in paper] == ["10", "10"]
    cold = table1.table_jobs(argparse.Namespace(**{**vars(args), "no_warm_start": True}))
    assert [j.name for j in cold] == list(table1.MODELS) and all(budget(j) == 30.0 for j in cold)

    # The scheduler: each job records when it starts and ends; the joint job waits for its StarNet
    # even with a free slot and a later job ready.
    log = tmp_path / "log"

    def fake(*job_args: str) -> list[str]:
        name, secs = job_args
        return [sys.executable, "-c", f"import time; open({str(log)!r}, 'a').write('start {name}\\n'); "
                f"time.sleep({secs}); open({str(log)!r}, 'a').write('end {name}\\n')"]

    monkeypatch.setattr(table1, "command", fake)
    table1.run_parallel([table1.Job("half", ["half", "1.5"]), table1.Job("joint", ["joint", "0"], after="half"),
                         table1.Job("other", ["other", "0"])], at_once=2)
    events = log.read_text().split("\n")
    assert events.index("end half") < events.index("start joint")
    assert events.index("start other") < events.index("end half")
