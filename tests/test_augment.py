"""Augmentation in the local frame: each training sample turned about its target."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from model.batch import Batch
from model.config import TrainConfig
from model.data import JointStoreDataset, StoreDataset
from model.layers.decoder import to_positions
from model.training.augment import Augment, rotate
from model.training.loop import fit
from model.training.losses import wta_loss
from pipeline.errors import InputError
from pipeline.sampling.layout import SCALAR_INDEX
from tests.fakes import CHEAP, SMALL


def _batch(data: Path, n: int = 24) -> Batch:
    ds = StoreDataset(data / "store" / "train")
    return ds.__getitems__(list(range(0, min(len(ds), n * 5), 5))[:n])


def _points(batch: Batch) -> list[torch.Tensor]:
    """Every (x, y) a sample holds in its frame, each (B, ..., 2): tracks, map starts and ends, future."""
    return [batch.tracks[:, :, :2].transpose(-1, -2), batch.map[..., 0:2], batch.map[..., 2:4], batch.future]


def _turned(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    shape = [len(angle)] + [1] * (xy.dim() - 2)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([c.view(shape) * x - s.view(shape) * y, s.view(shape) * x + c.view(shape) * y], dim=-1)


def test_rotation_turns_map_neighbours_and_future_together(sim_data: Path) -> None:
    batch = _batch(sim_data)
    angle = torch.linspace(-0.5, 0.5, len(batch))
    turned = rotate(batch, angle)
    for before, after in zip(_points(batch), _points(turned), strict=True):
        torch.testing.assert_close(after, _turned(before, angle), atol=1e-5, rtol=0)
    # Distances between any two things of a sample (target to a neighbour, to a lane, to its
    # future) are what they were; padding stays zero; presence and kinds are untouched.
    a, b = batch.map[..., :2].flatten(1, 2), batch.future
    ta, tb = turned.map[..., :2].flatten(1, 2), turned.future
    def gaps(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return torch.linalg.vector_norm(p[:, :, None] - q[:, None], dim=-1)

    torch.testing.assert_close(gaps(ta, tb), gaps(a, b), atol=1e-4, rtol=0)
    assert torch.equal(turned.tracks[:, :, 2], batch.tracks[:, :, 2]) and torch.equal(turned.map[..., 4:],
                                                                                        batch.map[..., 4:])
    assert torch.equal(turned.map[~batch.map_mask], torch.zeros_like(turned.map[~batch.map_mask]))
    assert torch.equal(turned.actions, batch.actions)  # acceleration and steering have no frame
    velocity = batch.scalars[:, [SCALAR_INDEX["vx0_local"], SCALAR_INDEX["vy0_local"]]]
    turned_velocity = turned.scalars[:, [SCALAR_INDEX["vx0_local"], SCALAR_INDEX["vy0_local"]]]
    torch.testing.assert_close(turned_velocity, _turned(velocity, angle), atol=1e-5, rtol=0)
    torch.testing.assert_close(turned.heading, angle)
    back = rotate(turned, -angle)
    torch.testing.assert_close(back.tracks, batch.tracks, atol=1e-5, rtol=0)
    torch.testing.assert_close(back.heading, torch.zeros(len(batch)))


def test_a_rotated_sample_starts_its_rollout_turned_so_its_loss_is_unchanged(sim_data: Path) -> None:
    batch = _batch(sim_data)
    angle = torch.full((len(batch),), 0.4)
    turned = rotate(batch, angle)
    actions = 0.3 * torch.randn(len(batch), 3, batch.future.shape[1], 2, generator=torch.Generator().manual_seed(0))
    straight, rolled = to_positions(actions, batch.scalars), to_positions(actions, turned.scalars, turned.heading)
    torch.testing.assert_close(rolled, _turned(straight, angle), atol=1e-4, rtol=0)
    logits = torch.zeros(len(batch), 3)
    assert wta_loss(rolled, logits, turned.future)[1]["reg"] == pytest.approx(
        wta_loss(straight, logits, batch.future)[1]["reg"], abs=1e-5)


def test_augment_is_off_by_default_and_draws_within_its_bounds_per_epoch(sim_data: Path) -> None:
    batch = _batch(sim_data, 64)
    assert Augment(TrainConfig())(batch) is batch
    augment = Augment(TrainConfig(rotate_deg=12.0, seed=3))
    augment.start_epoch(4)
    first = augment(batch)
    assert 0 < first.heading.abs().max() <= math.radians(12.0) + 1e-6
    assert (first.heading > 0).sum() > 16 and (first.heading < 0).sum() > 16  # both ways, about evenly
    torch.testing.assert_close(first.tracks, rotate(batch, first.heading).tracks)
    augment.start_epoch(4)
    assert torch.equal(augment(batch).tracks, first.tracks)  # a resumed epoch draws the same
    augment.start_epoch(5)
    assert not torch.equal(augment(batch).tracks, first.tracks)
    with pytest.raises(InputError, match="rotate_deg: must be at most 180"):
        TrainConfig(rotate_deg=200)


def test_joint_scene_rows_augment_each_in_its_own_frame(sim_data: Path) -> None:
    ds = JointStoreDataset(sim_data / "store" / "train")
    scenes = ds.__getitems__([0, 1, 2])
    angle = torch.linspace(-0.3, 0.3, len(scenes))
    turned = rotate(scenes, angle)
    assert type(turned) is type(scenes) and torch.equal(turned.scene, scenes.scene)
    torch.testing.assert_close(turned.future, _turned(scenes.future, angle), atol=1e-5, rtol=0)


def test_fit_trains_on_turned_samples(sim_data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(epochs=1, batch_size=16, lr=1e-3, rotate_deg=15.0)
    for name, model_cfg in (("starnet", CHEAP), ("joint-starnet", SMALL)):
        report = fit(sim_data, tmp_path / name, name, model_cfg, cfg)
        assert report.epochs_run == 1 and math.isfinite(report.best_val["val_minFDE"])
