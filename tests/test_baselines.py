"""The Table I baselines: VectorNet and FFW-ASP (raster), their inputs, invariances and training."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from model.baselines.ffw_asp import CELL, X_RANGE, Y_RANGE, rasterize
from model.baselines.vectornet import track_vectors
from model.batch import Batch
from model.config import TrainConfig
from model.data import StoreDataset
from model.registry import build_model
from model.training.loop import fit
from tests.fakes import SMALL


def _batch(data: Path, n: int = 16) -> Batch:
    ds = StoreDataset(data / "store" / "train")
    return ds.__getitems__(list(range(0, min(len(ds), n * 5), 5))[:n])


def _cell(x: float, y: float) -> tuple[int, int]:
    return int((y - Y_RANGE[0]) // CELL), int((x - X_RANGE[0]) // CELL)


def test_raster_puts_vectors_and_tracks_in_their_cells() -> None:
    h = 25
    tracks = torch.zeros(1, 2, 3, h)
    tracks[0, 0, 0] = torch.linspace(-12.0, 0.0, h)  # the target drove 12 m along x to the origin
    tracks[0, 0, 2] = 1.0
    tracks[0, 1, :2, -1] = torch.tensor([5.5, -3.5])  # a neighbour seen only at t0
    tracks[0, 1, 2, -1] = 1.0
    maps = torch.zeros(1, 1, 2, 6)
    maps[0, 0, 0] = torch.tensor([0.2, 10.2, 2.2, 10.2, 0.0, 1.0])  # one centreline vector, 2 m along x
    valid = torch.tensor([[[True, False]]])
    raster = rasterize(tracks, maps, valid, kinds=2)
    assert raster.shape == (1, 4, int(64 / CELL), int(64 / CELL))
    centre = raster[0, 1]
    assert {tuple(map(int, c)) for c in torch.nonzero(centre)} == {_cell(0.2, 10.2), _cell(1.2, 10.2),
                                                                  _cell(2.2, 10.2)}
    assert raster[0, 0].sum() == 0  # no road boundary
    assert raster[0, 2][_cell(0.0, 0.0)] == 1.0  # the target at t0: full recency
    assert 0 < raster[0, 2][_cell(-12.0, 0.0)] < 0.1  # its oldest position: faint
    assert raster[0, 3][_cell(5.5, -3.5)] == 1.0 and raster[0, 3].count_nonzero() == 1


def test_track_vectors_join_consecutive_present_steps() -> None:
    tracks = torch.zeros(1, 3, 4)
    tracks[0, 0] = torch.tensor([0.0, 1.0, 2.0, 3.0])
    tracks[0, 2] = torch.tensor([0.0, 1.0, 1.0, 1.0])
    vec, valid = track_vectors(tracks)
    assert valid.tolist() == [[False, True, True]]
    torch.testing.assert_close(vec[0, 2, [0, 2]], torch.tensor([0.2, 0.3]))  # scaled by POS_SCALE
    assert vec[0, 2, 4] == 0.0 and vec[0, 0, 4] == pytest.approx(-0.2)  # time to t0 of the vector's end


@pytest.mark.parametrize("name", ["vectornet", "ffw-asp"])
def test_padding_and_ablation_flags(sim_data: Path, name: str) -> None:
    torch.manual_seed(0)
    batch = _batch(sim_data)
    model = build_model(name, SMALL).eval()
    padded = replace(batch)
    agents = batch.agent_mask
    tracks = batch.tracks.clone()
    tracks[~agents] = torch.randn_like(tracks[~agents]) * 50
    tracks[..., 2, :][~agents] = 0.0  # garbage positions, still marked absent
    padded = replace(padded, tracks=tracks)
    mp = batch.map.clone()
    mp[~batch.map_mask] = torch.randn_like(mp[~batch.map_mask]) * 50
    padded = replace(padded, map=mp)
    with torch.no_grad():
        torch.testing.assert_close(model(batch)[0], model(padded)[0])
    blind = build_model(name, replace(SMALL, use_map=False, use_neighbours=False)).eval()
    other = replace(batch)
    other = replace(other, map=batch.map + 7.0)
    other = replace(other, tracks=batch.tracks.clone())
    other.tracks[:, 1:, :2] += 5.0
    with torch.no_grad():
        torch.testing.assert_close(blind(batch)[0], blind(other)[0])
        assert not torch.allclose(model(batch)[0], model(other)[0])


@pytest.mark.parametrize("name", ["vectornet", "ffw-asp"])
def test_baselines_train(sim_data: Path, tmp_path: Path, name: str) -> None:
    torch.manual_seed(0)
    report = fit(sim_data, tmp_path / name, name, SMALL, TrainConfig(epochs=2, batch_size=16, lr=1e-3))
    assert report.epochs_run == 2 and np.isfinite(report.best_val["val_minADE"])
    import csv

    rows = list(csv.DictReader((tmp_path / name / "metrics.csv").open()))
    assert float(rows[1]["train_loss"]) < float(rows[0]["train_loss"])
