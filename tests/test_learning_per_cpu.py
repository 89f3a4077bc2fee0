"""The fit recipes, the map-less mlp baseline, the nearest-context caps and the
context warm-up (the levers that trade context for CPU)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from model.batch import Batch
from model.config import RECIPES, SIZES, ModelConfig, TrainConfig, apply_recipe
from model.data import StoreDataset, TargetOnlyDataset
from model.registry import build_model
from model.run import load_run
from model.starnet import StarNet
from model.training.loop import fit
from model.training.warmup import ContextWarmup
from pipeline.errors import InputError
from tests.fakes import CHEAP, SMALL, fit_batch

REPO = Path(__file__).resolve().parents[1]


def _batch(data: Path, n: int = 16) -> Batch:
    ds = StoreDataset(data / "store" / "train")
    return ds.__getitems__(list(range(0, min(len(ds), n * 3), 3))[:n])


def test_paper_recipe_is_the_paper_and_options_replace_single_settings() -> None:
    paper = apply_recipe(RECIPES["paper"])
    assert paper.model == ModelConfig() == SIZES["paper"]
    t = paper.train
    assert (t.batch_size, t.lr, t.schedule, t.lr_factor, t.patience, t.epochs, t.context_warmup) == \
        (8, 1e-4, "plateau", 0.2, 2, 10, 0.0)
    assert not paper.model.decoder_state and paper.model.map_chunks == 0 and paper.model.neighbours == 0
    cpu = apply_recipe(RECIPES["cpu"])
    assert cpu.threads == 1 and cpu.train.schedule == "cosine" and cpu.model.d_track == SIZES["fast"].d_track
    assert (cpu.model.star_edges, paper.model.star_edges) == ("directed", "directed")  # the paper's graph
    assert (cpu.train.context_warmup, cpu.train.context_warmup_epochs) == (0.5, 20)  # capped for long budgets
    assert cpu.train.context_restart and not RECIPES["paper"].train.context_restart
    # --size replaces the sizes only: the recipe's switches stay; None options leave the recipe's value.
    big = apply_recipe(RECIPES["cpu"], size="paper", model={"decoder_state": None, "map_chunks": 5},
                       train={"lr": 3e-3, "epochs": None})
    assert big.model.gru_layers == 2 and big.model.d_track == 128
    assert big.model.decoder_state == RECIPES["cpu"].model.decoder_state and big.model.map_chunks == 5
    assert big.train.lr == 3e-3 and big.train.epochs == RECIPES["cpu"].train.epochs
    with pytest.raises(InputError, match="size"):
        apply_recipe(RECIPES["cpu"], size="huge")
    # A budget without --epochs: the budget alone ends a cosine run; --epochs still caps it; the
    # paper's plateau recipe keeps its 10 epochs.
    assert apply_recipe(RECIPES["cpu"], train={"cpu_budget_min": 120.0, "epochs": None}).train.epochs > 1000
    assert apply_recipe(RECIPES["cpu"], train={"time_budget_min": 5.0}).train.epochs > 1000
    assert apply_recipe(RECIPES["cpu"], train={"cpu_budget_min": 120.0, "epochs": 7}).train.epochs == 7
    assert apply_recipe(RECIPES["cpu"], train={"cpu_budget_min": 0.0}).train.epochs == 20
    assert apply_recipe(RECIPES["paper"], train={"cpu_budget_min": 120.0}).train.epochs == 10
    # The StarNet levers apply per model: other models keep ActorNet, only starnet warms up.
    from model.registry import recipe_for

    assert recipe_for(RECIPES["cpu"], "starnet") == RECIPES["cpu"]
    joint, vectornet = recipe_for(RECIPES["cpu"], "joint-starnet"), recipe_for(RECIPES["cpu"], "vectornet")
    assert joint.model.track_encoder == "mlp" and joint.train.context_warmup == 0.0
    # Joint models learn half their loss per scene in the cpu recipe (benchmarks/README.md), the
    # paper's per-agent loss in the paper's; single-agent models have no scene loss.
    assert joint.train.scene_wta == 0.5 and vectornet.train.scene_wta == 0.0
    assert recipe_for(RECIPES["paper"], "joint-starnet").train.scene_wta == 0.0
    assert vectornet.model.track_encoder == "actornet" and vectornet.train.context_warmup == 0.0


def test_cli_fit_recipe_errors_and_threads(sim_data: Path, tmp_path: Path) -> None:
    cli = [sys.executable, str(REPO / "cli.py"), "fit", "--data", str(sim_data)]
    proc = subprocess.run([*cli, "--out", str(tmp_path / "x"), "--recipe", "fastest"], capture_output=True,
                          text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert len((proc.stdout + proc.stderr).strip().splitlines()) == 1 and "fastest" in proc.stdout + proc.stderr
    assert not (tmp_path / "x").exists()
    # The default recipe with one epoch and the mlp: config.json says what was trained, on how many
    # threads (the recipe's one, whatever the environment asks for).
    run = tmp_path / "mlp"
    two = os.environ | {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"}
    proc = subprocess.run([*cli, "--out", str(run), "--model", "mlp", "--epochs", "1", "--batch-size", "16",
                           "--set", "gru_hidden=48", "--set", "context_warmup_epochs=3"],
                          capture_output=True, text=True, cwd=REPO, timeout=600, env=two)
    assert proc.returncode == 0, proc.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["model"] == "mlp" and config["train_config"]["batch_size"] == 16
    assert config["train_config"]["schedule"] == "cosine" and config["model_config"]["decoder_state"] is True
    assert config["threads"] == 1
    assert config["model_config"]["gru_hidden"] == 48 and config["train_config"]["context_warmup_epochs"] == 3
    assert config["model_config"]["track_encoder"] == "actornet"  # the StarNet levers stay StarNet's
    model, _ = load_run(run)
    assert sum(p.numel() for p in model.parameters()) > 0
    # joint-StarNet under the default recipe: the StarNet encoder and caps, no context warm-up.
    run = tmp_path / "joint"
    proc = subprocess.run([*cli, "--out", str(run), "--model", "joint-starnet", "--epochs", "1", "--batch-size", "8",
                           "--set", "max_val_samples=40"], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["train_config"]["context_warmup"] == 0.0 and config["model_config"]["track_encoder"] == "mlp"
    assert config["model_config"]["joint_residual"] is True  # the cpu recipe's joint form (paper: False)
    assert config["model_config"]["map_chunks"] == RECIPES["cpu"].model.map_chunks


@pytest.mark.parametrize("name", ["mlp", "mlp-xy"])
def test_mlp_reads_the_targets_own_past_only(sim_data: Path, name: str) -> None:
    torch.manual_seed(0)
    model = build_model(name, SMALL).eval()
    batch = _batch(sim_data)
    other = replace(batch)
    other = replace(other, map=batch.map + 7.0)
    other = replace(other, map_mask=torch.ones_like(batch.map_mask))
    other = replace(other, tracks=batch.tracks.clone())
    other.tracks[:, 1:, :2] += 5.0
    past = replace(batch)
    past = replace(past, tracks=batch.tracks.clone())
    past.tracks[:, 0, :2, :10] += 1.0
    with torch.no_grad():
        pos, logits, actions = model(batch)
        torch.testing.assert_close(model(other)[0], pos)
        assert (model(past)[0] - pos).abs().max() > 1e-3
    assert pos.shape == (16, SMALL.modes, SMALL.future, 2) and logits.shape == (16, SMALL.modes)
    assert actions.shape[2] == (0 if name == "mlp-xy" else SMALL.future)


@pytest.mark.parametrize("name", ["mlp", "mlp-xy"])
def test_mlp_learns_real_samples(sampled_interaction: Path, name: str) -> None:
    torch.manual_seed(0)
    ds = StoreDataset(sampled_interaction / "store" / "train")
    batch = ds.__getitems__(list(range(0, 64 * 997, 997)))
    ade = fit_batch(build_model(name, SMALL), batch, 300)
    assert ade < 0.5, ade  # constant velocity on these samples: over 1 m


def test_nearest_context_caps_drop_the_farthest_only(sim_data: Path) -> None:
    torch.manual_seed(0)
    full = StarNet(SMALL).eval()
    capped = StarNet(replace(SMALL, map_chunks=4, neighbours=2)).eval()
    capped.load_state_dict(full.state_dict())
    batch = _batch(sim_data)
    assert batch.map_mask[:, 4:].any() and batch.agent_mask[:, 3:].any()  # there is something to drop
    far = replace(batch)
    far = replace(far, map=batch.map.clone())
    far.map[:, 4:, :, :2] += 3.0
    far = replace(far, tracks=batch.tracks.clone())
    far.tracks[:, 3:, :2] += 3.0
    near = replace(batch)
    near = replace(near, map=batch.map.clone())
    near.map[:, :4, :, :2] += 3.0
    with torch.no_grad():
        out = capped(batch)[0]
        torch.testing.assert_close(capped(far)[0], out)  # beyond the caps: ignored
        assert (capped(near)[0] - out).abs().max() > 1e-4  # within them: read
        assert (full(far)[0] - full(batch)[0]).abs().max() > 1e-4  # the uncapped model reads everything
        # Joint queries beyond the neighbour cap are kept (a candidate is never dropped).
        has5 = batch.agent_mask[:, 5]
        assert has5.any()
        z, _ = capped.encode(batch, torch.tensor([[0, 5]] * 16))
        moved = replace(batch)
        moved = replace(moved, tracks=batch.tracks.clone())
        moved.tracks[:, 5, :2] += 3.0
        z_moved, _ = capped.encode(moved, torch.tensor([[0, 5]] * 16))
        between = replace(batch)  # rows 3 and 4: beyond the cap and not asked for
        between = replace(between, tracks=batch.tracks.clone())
        between.tracks[:, 3:5, :2] += 3.0
        torch.testing.assert_close(capped.encode(between, torch.tensor([[0, 5]] * 16))[0], z)
    assert z.shape == (16, 2, SMALL.d_track)
    assert (z_moved[has5, 1] - z[has5, 1]).abs().max() > 1e-4


@pytest.mark.parametrize("name", ["starnet", "vectornet", "ffw-asp"])
def test_target_only_batch_is_the_masked_model(sim_data: Path, name: str) -> None:
    torch.manual_seed(0)
    model = build_model(name, SMALL).eval()
    masked = build_model(name, replace(SMALL, use_map=False, use_neighbours=False)).eval()
    masked.load_state_dict(model.state_dict())
    batch = _batch(sim_data)
    with torch.no_grad():
        torch.testing.assert_close(model(batch.target_only())[0], masked(batch)[0])
        assert (model(batch)[0] - masked(batch)[0]).abs().max() > 1e-4


def test_context_warmup_trains_and_refuses_joint_models(sim_data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(epochs=2, batch_size=16, lr=1e-3, schedule="cosine", context_warmup=0.5)
    report = fit(sim_data, tmp_path / "warm", "starnet", CHEAP, cfg)
    assert report.epochs_run == 2
    with pytest.raises(InputError, match="--set context_warmup: joint models"):
        fit(sim_data, tmp_path / "joint", "joint-starnet", SMALL, cfg)


def test_context_warmup_ends_at_its_share_or_its_epoch_cap(sim_data: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = TrainConfig(context_warmup=0.5, context_warmup_epochs=2.5)
    warmup = ContextWarmup(cfg)
    assert warmup.warming_up(0.49, 2.4) and not warmup.warming_up(0.5, 0.0) and not warmup.warming_up(0.1, 2.5)
    assert ContextWarmup(TrainConfig(context_warmup=0.5)).warming_up(0.49, 400.0)  # no cap: the share alone
    with pytest.raises(InputError, match="--set context_warmup_epochs"):
        TrainConfig(context_warmup_epochs=-1)
    # In a run: a warm-up share of the whole run, capped at one epoch, masks exactly one epoch's steps.

    masked_steps = []
    real = Batch.target_only
    monkeypatch.setattr(Batch, "target_only", lambda batch: masked_steps.append(1) or real(batch))
    cfg = TrainConfig(epochs=3, batch_size=16, lr=1e-3, schedule="cosine", context_warmup=1.0,
                      context_warmup_epochs=1)
    fit(sim_data, tmp_path / "capped", "starnet", CHEAP, cfg)
    with (tmp_path / "capped" / "metrics.csv").open() as fh:
        steps = [int(row["steps"]) for row in csv.DictReader(fh)]
    assert len(steps) == 3 and len(masked_steps) == steps[0]


def test_warmup_epochs_refresh_and_validate_on_the_targets_own_past(sim_data: Path, tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import copy

    import model.training.loop as train

    seen: list[tuple[str, str]] = []
    warm_models: list[torch.nn.Module] = []
    refresh, validate = train.refresh_batchnorm, train.validate

    def spy_refresh(model, ds, *args, **kwargs):
        seen.append(("bn", type(ds).__name__))
        if isinstance(ds, TargetOnlyDataset):
            warm_models.append(copy.deepcopy(model))
        refresh(model, ds, *args, **kwargs)

    monkeypatch.setattr(train, "refresh_batchnorm", spy_refresh)
    monkeypatch.setattr(train, "validate",
                        lambda model, ds, *a: seen.append(("val", type(ds).__name__)) or validate(model, ds, *a))
    cfg = TrainConfig(epochs=2, batch_size=16, lr=1e-3, schedule="cosine", context_warmup=1.0,
                      context_warmup_epochs=1)
    residual = replace(CHEAP, context_residual=True)
    fit(sim_data, tmp_path / "residual", "starnet", residual, cfg)
    assert seen == [("bn", "TargetOnlyDataset"), ("val", "TargetOnlyDataset"),
                    ("bn", "StoreDataset"), ("val", "StoreDataset")]
    # The shortcut changes the cost only: after the warm-up epoch, the whole batches give the same
    # BatchNorm statistics and the same validation as the target-only ones.
    train_ds, val_ds = StoreDataset(sim_data / "store" / "train"), StoreDataset(sim_data / "store" / "val")
    idx = np.arange(len(val_ds))
    answers = []
    for ds_train, ds_val in ((train_ds, val_ds), (TargetOnlyDataset(train_ds), TargetOnlyDataset(val_ds))):
        model = copy.deepcopy(warm_models[0])
        refresh(model, ds_train, 32, seed=5)
        answers.append((validate(model, ds_val, idx, "cpu"), model.state_dict()))
    assert answers[0][0] == pytest.approx(answers[1][0], abs=1e-6)
    for k, v in answers[0][1].items():
        torch.testing.assert_close(v, answers[1][1][k], rtol=0, atol=1e-6)
    # Without the residual the context is read from the first step: the whole batches throughout.
    seen.clear()
    fit(sim_data, tmp_path / "plain", "starnet", CHEAP, cfg)
    assert {ds for _, ds in seen} == {"StoreDataset"}


def test_context_restart_gives_the_context_modules_a_fresh_cosine(sim_data: Path, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from model.training.schedule import Schedule

    lrs: list[tuple[float, ...]] = []
    groups: list[set[int]] = []
    real = Schedule.before_step

    def spy(schedule, progress):
        real(schedule, progress)
        lrs.append(tuple(g["lr"] for g in schedule.opt.param_groups))
        groups.append({id(p) for p in schedule.opt.param_groups[-1]["params"]})

    def model_spy(warmup, model):
        spy.model = model
        return real_groups(warmup, model)

    real_groups = ContextWarmup.parameter_groups
    monkeypatch.setattr(Schedule, "before_step", spy)
    monkeypatch.setattr(ContextWarmup, "parameter_groups", model_spy)
    cfg = TrainConfig(epochs=3, batch_size=16, lr=1e-3, schedule="cosine", context_warmup=1.0,
                      context_warmup_epochs=1, context_restart=True)
    fit(sim_data, tmp_path / "restart", "starnet", CHEAP, cfg)
    per_epoch = len(lrs) // 3
    context = {id(p) for m in (spy.model.star, spy.model.mha) for p in m.parameters()}
    assert groups[0] == context and len(spy.model.state_dict()) > len(context)
    # The warm-up: one schedule for all; from the first step with context, the context group starts at lr.
    assert all(a == b for a, b in lrs[:per_epoch])
    assert lrs[per_epoch][1] == pytest.approx(1e-3) and lrs[per_epoch][0] < 1e-3
    assert all(ctx > rest for rest, ctx in lrs[per_epoch + 1:])
    assert [ctx for _, ctx in lrs[per_epoch:]] == sorted((ctx for _, ctx in lrs[per_epoch:]), reverse=True)
    state = torch.load(tmp_path / "restart" / "last.pt", weights_only=True)
    assert state["context_start"] == pytest.approx(per_epoch / (3 * per_epoch))
    # Off (the default), one group and one schedule.
    lrs.clear()
    fit(sim_data, tmp_path / "plain", "starnet", CHEAP, replace(cfg, context_restart=False))
    assert all(len(step) == 1 for step in lrs)
    # Resumed with the other setting, the optimiser's state cannot fit: one line naming last.pt.
    with pytest.raises(InputError, match=r"last\.pt.*options it was started with"):
        fit(sim_data, tmp_path / "restart", "starnet", CHEAP, replace(cfg, epochs=4, context_restart=False),
            resume=True)


def test_flat_track_encoder_reads_present_agents_only(sim_data: Path) -> None:
    cfg = replace(SMALL, track_encoder="mlp")
    torch.manual_seed(0)
    model = StarNet(cfg).eval()
    assert not any(isinstance(m, torch.nn.Conv1d) for m in model.modules())
    batch = _batch(sim_data)
    padded = replace(batch)
    tracks = batch.tracks.clone()
    tracks[~batch.agent_mask] = torch.randn_like(tracks[~batch.agent_mask]) * 50
    padded = replace(padded, tracks=tracks)
    moved = replace(batch)
    moved = replace(moved, tracks=batch.tracks.clone())
    moved.tracks[:, 1, :2] += 2.0
    with torch.no_grad():
        out = model(batch)[0]
        torch.testing.assert_close(model(padded)[0], out)
        has1 = batch.agent_mask[:, 1]
        assert (model(moved)[0][has1] - out[has1]).abs().max() > 1e-4  # a neighbour's track is read
    with pytest.raises(InputError, match="--set track_encoder: unknown value 'lstm'"):
        StarNet(replace(SMALL, track_encoder="lstm"))


def test_learning_curve_tables_every_finished_run(tmp_path: Path) -> None:
    """benchmarks/learning_curve.py reads each run's whole-val JSON and metrics.csv; runs without
    an evaluation are left blank, not invented."""
    from benchmarks import learning_curve as lc

    def finished(label: str, budget: float, fde: float, steps: list[int]) -> None:
        run = lc.run_dir(tmp_path, label, budget)
        run.mkdir()
        (run / "best.pt").write_bytes(b"")
        (run / "config.json").write_text(json.dumps({"model": label, "data": str(tmp_path / "staged"),
                                                     "model_config": {}, "train_config": {"batch_size": 10}}))
        rows = "\n".join(f"{i + 1},{s},{60.0 * budget * (i + 1) / len(steps)}" for i, s in enumerate(steps))
        (run / "metrics.csv").write_text("epoch,steps,cpu_s\n" + rows + "\n")
        lc.val_json(run).write_text(json.dumps({"split": "val", "results": {
            f"starnet ({run.name})": {"overall": {"minADE": fde / 3, "minFDE": fde, "MR": 0.1}},
            "cv": {"overall": {"minADE": 1.3, "minFDE": 3.7, "MR": 0.7}}}}))

    (tmp_path / "staged" / "store" / "train").mkdir(parents=True)
    (tmp_path / "staged" / "store" / "train" / "meta.json").write_text(json.dumps({"count": 1000, "joint_count": 0}))
    finished("starnet", 5, 0.9, [100, 100, 50])
    finished("mlp", 5, 0.8, [100])
    lc.run_dir(tmp_path, "starnet", 10).mkdir()  # trained, not evaluated
    text = lc.write_outputs(tmp_path, ["starnet", "mlp"], [5.0, 10.0], 58.0, tmp_path / "c.png")
    assert "| starnet | 0.900 / 0.300 (2.5 ep) |  |" in text and "| mlp | 0.800 / 0.267 (1.0 ep) |  |" in text
    assert "58 GFLOP/s" in text
    with (tmp_path / "curve.csv").open() as fh:
        rows = {(r["model"], r["cpu_minutes"]): r for r in csv.DictReader(fh)}
    assert set(rows) == {("starnet", "5.0"), ("mlp", "5.0")} and float(rows["mlp", "5.0"]["minFDE3"]) == 0.8
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    assert lc.needs_eval(lc.run_dir(tmp_path, "mlp", 5)) is False


def _trained_like(model: torch.nn.Module) -> torch.nn.Module:
    """Randomise every parameter (a zero-initialised projection included), as training would."""
    torch.manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn_like(p) * 0.3)
    return model


def test_context_residual_adds_context_and_nothing_without_it(sim_data: Path) -> None:
    """--context-residual: the context's reading starts at exactly 0; a sample with no context gets
    exactly the warm-up (no-context) prediction inside a full batch; context changes the rest."""
    cfg = replace(SMALL, context_residual=True)
    torch.manual_seed(0)
    fresh = StarNet(cfg).eval()
    batch = _batch(sim_data)
    with torch.no_grad():
        torch.testing.assert_close(fresh(batch)[0], fresh(batch.target_only())[0])  # zero at init
    model = _trained_like(StarNet(cfg)).eval()
    lonely = replace(batch, agent_mask=batch.agent_mask.clone(), map_mask=batch.map_mask.clone())
    lonely.agent_mask[0, 1:] = False
    lonely.map_mask[0] = False
    with torch.no_grad():
        full, alone = model(lonely)[0], model(lonely.target_only())[0]
        torch.testing.assert_close(full[0], alone[0])
        assert (full[1:] - alone[1:]).abs().amax(dim=(1, 2, 3)).min() > 1e-4  # every other sample reads context
    with pytest.raises(InputError, match="--set star_edges: unknown value 'both'"):
        StarNet(replace(SMALL, star_edges="both"))


def test_weight_decay_shrinks_weights_decoupled_from_their_gradient() -> None:
    from model.training.schedule import make_optimizer

    for decay, expected in ((0.0, 1.0), (0.1, 1.0 - 1e-2 * 0.1)):
        weight = torch.nn.Parameter(torch.ones(4))
        opt = make_optimizer([weight], 1e-2, decay)
        weight.grad = torch.zeros(4)  # no gradient: Adam's step is 0, only the decay moves it
        opt.step()
        torch.testing.assert_close(weight.detach(), torch.full((4,), expected))
        assert type(opt) is (torch.optim.AdamW if decay else torch.optim.Adam)
