"""The frozen stage of a warm-started joint model (model/frozen.py, ``--frozen-epochs``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from model.config import TrainConfig
from model.data import JointStoreDataset
from model.frozen import ENCODE_SCENES, FrozenJoint, FrozenScenes
from model.joint import JointStarNet
from model.run import load_checkpoint
from model.train import fit
from pipeline.errors import InputError
from tests.fakes import CHEAP


def _trained_joint(cfg, seed: int = 0) -> JointStarNet:
    """A joint model whose every weight is away from its initialisation (the Joint MHA's zero
    output projection included), so a misplaced feature changes the outputs."""
    torch.manual_seed(seed)
    model = JointStarNet(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model.eval()


@pytest.mark.parametrize("masked", [True, False])
def test_cached_features_give_the_models_own_outputs(sim_data: Path, masked: bool) -> None:
    """Every scene of the split, in batches that mix K (and cross the encoding chunks): the frozen
    stage's Joint MHA and decoder over the cached features equal the model's whole forward."""
    scenes = JointStoreDataset(sim_data / "store" / "train")
    model = _trained_joint(replace(CHEAP, joint_mask=masked))
    frozen = FrozenScenes(scenes, model, show_progress=False)
    assert len(frozen) == len(scenes) and len(frozen.w) == int(scenes.k.sum())
    assert len(frozen.z) == int((scenes.k.astype(np.int64) ** 2).sum())
    rng = np.random.default_rng(0)
    order = rng.permutation(len(scenes))
    assert len(scenes) > ENCODE_SCENES  # the cached features cross encoding chunks
    with torch.no_grad():
        for ids in np.array_split(order, max(len(order) // 24, 1)):
            ids = ids.tolist()
            full, cached = scenes.__getitems__(ids), frozen.__getitems__(ids)
            torch.testing.assert_close(cached["future"], full["future"])
            torch.testing.assert_close(cached["scalars"], full["scalars"])
            for key in ("scene", "cand", "context", "joint_k"):
                assert torch.equal(cached[key], full[key]), key
            want_pos, want_logits, _ = model(full)
            pos, logits, _ = FrozenJoint(model)(cached)
            torch.testing.assert_close(pos, want_pos, atol=1e-5, rtol=1e-4)
            torch.testing.assert_close(logits, want_logits, atol=1e-5, rtol=1e-4)


def _local(state: dict) -> dict:
    """The local steps' tensors (all but the Joint MHA and the decoder)."""
    return {k: v for k, v in state.items() if not k.startswith(("joint.", "decoder."))}


def test_frozen_epochs_train_only_the_joint_mha_and_decoder_then_everything(sim_data: Path, tmp_path: Path) -> None:
    """Epoch 1 in the frozen stage leaves every local weight of the init run exactly as it was and
    moves the Joint MHA and the decoder; resumed for a second epoch, the run trains end to end."""
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, max_val_samples=16)
    fit(sim_data, tmp_path / "single", "starnet", CHEAP, cfg)
    init = load_checkpoint(tmp_path / "single" / "best.pt", "cpu")["model"]
    frozen_cfg = replace(cfg, frozen_epochs=1)
    report = fit(sim_data, tmp_path / "joint", "joint-starnet", CHEAP, frozen_cfg, init=tmp_path / "single")
    assert report.epochs_run == 1 and np.isfinite(report.best_val["val_minFDE"])
    after = load_checkpoint(tmp_path / "joint" / "last.pt", "cpu")["model"]
    for name, tensor in _local(after).items():
        assert torch.equal(tensor, init[name]), name
    assert not torch.equal(after["joint.out_proj.weight"], torch.zeros_like(after["joint.out_proj.weight"]))
    moved = [k for k in after if k.startswith("decoder.") and k in init and after[k].is_floating_point()
             and not torch.equal(after[k], init[k])]
    assert moved
    fit(sim_data, tmp_path / "joint", "joint-starnet", CHEAP, replace(frozen_cfg, epochs=2), resume=True)
    end = load_checkpoint(tmp_path / "joint" / "last.pt", "cpu")["model"]
    changed = [k for k, v in _local(end).items() if v.is_floating_point() and not torch.equal(v, init[k])]
    assert changed and any(k.startswith("tracks.") for k in changed)


def test_frozen_epochs_refuse_runs_without_init_and_single_agent_models(sim_data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, max_val_samples=16, frozen_epochs=1)
    with pytest.raises(InputError, match="needs --init"):
        fit(sim_data, tmp_path / "cold", "joint-starnet", CHEAP, cfg)
    assert not (tmp_path / "cold").exists()
    with pytest.raises(InputError, match="only joint models"):
        fit(sim_data, tmp_path / "single", "starnet", CHEAP, cfg)
    assert not (tmp_path / "single").exists()
    with pytest.raises(InputError, match="frozen-epochs"):
        TrainConfig(frozen_epochs=-1)
