"""StarNet's components against references: torch_geometric's GATConv, the NumPy bicycle model."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch_geometric.nn import GATConv

from model.config import SIZES
from model.inference.cpu_kernels import inference_kernels
from model.layers.decoder import LENGTH, V0, ActionDecoder
from model.layers.kinematic_layer import bound_actions, rollout, states
from model.layers.stargraph import StarGAT
from model.starnet import POS_SCALE, StarNet, track_features
from pipeline import kinematics
from pipeline.sampling.layout import SCALARS
from tests.fakes import SMALL


def star_edges(valid: torch.Tensor, directed: bool = False) -> torch.Tensor:
    """Block-diagonal torch_geometric edge_index (source, target) of the padded star graphs:
    centre <-> each valid vector (directed: vector -> centre only), plus self-loops of the centre
    and the valid vectors."""
    g, l_ = valid.shape
    edges = []
    for k in range(g):
        off = k * (l_ + 1)
        edges.append((off, off))
        for i in torch.nonzero(valid[k]).flatten().tolist():
            edges += [(off + 1 + i, off), (off + 1 + i, off + 1 + i)] + ([] if directed else [(off, off + 1 + i)])
    return torch.tensor(edges).T


@pytest.mark.parametrize("directed", [False, True])
def test_star_gat_equals_torch_geometric_gatconv(directed: bool) -> None:
    torch.manual_seed(0)
    g, l_, d, heads = 5, 6, 32, 8
    valid = torch.rand(g, l_) > 0.3
    valid[0] = False  # a graph with no vectors: only the centre's self-loop
    x = torch.randn(g, l_ + 1, d)
    ours = StarGAT(d, heads, directed)
    ref = GATConv(d, d // heads, heads=heads, concat=True, add_self_loops=False, negative_slope=0.2)
    with torch.no_grad():
        ours.bias.copy_(torch.randn(d))
        ref.lin.weight.copy_(ours.lin.weight)
        ref.att_src.copy_(ours.att_src)
        ref.att_dst.copy_(ours.att_dst)
        ref.bias.copy_(ours.bias)
    out = ours(x, valid)
    expected = ref(x.reshape(-1, d), star_edges(valid, directed)).reshape(g, l_ + 1, d)
    present = torch.cat([torch.ones(g, 1, dtype=torch.bool), valid], dim=1)
    torch.testing.assert_close(out[present], expected[present], atol=1e-5, rtol=1e-5)


def test_torch_rollout_matches_numpy_reference() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1.5, (4, 3, 30))
    steer = rng.normal(0, 0.2, (4, 3, 30))
    v0 = rng.uniform(0, 15, (4, 1))
    lr = rng.uniform(1.5, 3.0, (4, 1))
    full = kinematics.rollout(0.0, 0.0, 0.0, v0, a, steer, lr)
    ours = rollout(torch.tensor(v0), torch.tensor(np.stack([a, steer], -1)), torch.tensor(lr))
    np.testing.assert_allclose(ours.numpy(), full[..., :2], atol=1e-9)
    # The speed and heading after each step (what `starnet predict` writes beside positions).
    speed, heading = states(torch.tensor(v0), torch.tensor(np.stack([a, steer], -1)), torch.tensor(lr))
    np.testing.assert_allclose(speed.numpy(), full[..., 3], atol=1e-9)
    np.testing.assert_allclose(heading.numpy(), full[..., 2], atol=1e-9)


def test_bounded_actions_never_leave_their_bounds() -> None:
    raw = torch.randn(1000, 30, 2) * 100
    act = bound_actions(raw, 8.0, np.pi / 4)
    assert act[..., 0].abs().max() <= 8.0 and act[..., 1].abs().max() <= np.pi / 4


def test_track_features_difference_only_present_steps() -> None:
    tracks = torch.zeros(1, 3, 5)
    tracks[0, 0] = torch.tensor([0.0, -4.0, -3.0, -1.0, 0.0])  # x; step 0 absent
    tracks[0, 2] = torch.tensor([0.0, 1.0, 1.0, 1.0, 1.0])
    feats = track_features(tracks)
    assert feats.shape == (1, 5, 5)
    torch.testing.assert_close(feats[0, 2], torch.tensor([0.0, 0.0, 1.0, 2.0, 1.0]))  # no step into a gap
    torch.testing.assert_close(feats[0, 0], tracks[0, 0] * POS_SCALE)
    torch.testing.assert_close(feats[0, 4], tracks[0, 2])


def test_inference_kernels_predict_what_the_default_kernels_do(sim_data: Path) -> None:
    from model.data import StoreDataset

    ds = StoreDataset(sim_data / "store" / "val")
    torch.manual_seed(0)
    model = StarNet(SIZES["fast"]).eval()
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    before = torch.backends.mkldnn.enabled, torch._C._get_nnpack_enabled()
    try:
        for n in (1, 64):
            batch = ds.__getitems__(list(range(n)))
            with torch.inference_mode():
                reference = model(batch)[0]
                with inference_kernels(n):
                    assert torch.backends.mkldnn.enabled == (n >= 8) and not torch._C._get_nnpack_enabled()
                    assert torch.get_num_threads() == (1 if n < 8 else 2)
                    chosen = model(batch)[0]
            torch.testing.assert_close(chosen, reference, atol=1e-4, rtol=1e-4)  # metres
            assert (torch.backends.mkldnn.enabled, torch._C._get_nnpack_enabled(), torch.get_num_threads()) == (
                *before, 2)
    finally:
        torch.set_num_threads(threads)


def test_decoder_state_feeds_v0_and_length_to_the_decoder_only_when_asked() -> None:
    """The paper's decoder sees concat(z, w) only; ``decoder_state`` adds v0 and length as two
    more inputs of its first layer."""
    torch.manual_seed(0)
    z, w = torch.randn(6, SMALL.d_track), torch.randn(6, SMALL.d_action)
    scalars = torch.rand(6, len(SCALARS)) * 10
    faster = scalars.clone()
    faster[:, V0] += 5.0
    longer = scalars.clone()
    longer[:, LENGTH] += 3.0
    paper = ActionDecoder(SMALL).eval()
    with torch.no_grad():
        torch.testing.assert_close(paper(z, w, scalars), paper(z, w, faster))
    state = ActionDecoder(replace(SMALL, decoder_state=True)).eval()
    assert state.mlp[0].in_features == paper.mlp[0].in_features + 2
    with torch.no_grad():
        base = state(z, w, scalars)[0]
        assert not torch.allclose(base, state(z, w, faster)[0])
        assert not torch.allclose(base, state(z, w, longer)[0])


def test_directed_star_vectors_ignore_the_centre_and_bad_names_are_refused() -> None:
    from pipeline.errors import InputError

    torch.manual_seed(0)
    x = torch.randn(3, 5, 32)
    valid = torch.ones(3, 4, dtype=torch.bool)
    moved = x.clone()
    moved[:, 0] += 1.0  # the centre (the target's embedding)
    for directed in (False, True):
        gat = StarGAT(32, 8, directed)
        with torch.no_grad():
            change = (gat(moved, valid)[:, 1:] - gat(x, valid)[:, 1:]).abs().max()
        assert (change == 0) == directed
    with pytest.raises(InputError, match="--set star_edges"):
        StarNet(replace(SMALL, star_edges="both"))


def test_decoder_gives_each_mode_its_own_feasible_actions() -> None:
    """Every mode's actions stay inside the action bounds, differ between modes, and go through
    the kinematic layer (positions == rollout of the actions), with the target's state read."""
    torch.manual_seed(0)
    cfg = replace(SMALL, decoder_state=True)
    dec = ActionDecoder(cfg).eval()
    z, w = torch.randn(5, cfg.d_track) * 20, torch.randn(5, cfg.d_action) * 20
    scalars = torch.rand(5, len(SCALARS)) * 10
    with torch.no_grad():
        pos, logits, actions = dec.decode(z, w, scalars)
    assert pos.shape == (5, cfg.modes, cfg.future, 2) and logits.shape == (5, cfg.modes)
    assert actions[..., 0].abs().max() <= cfg.max_accel and actions[..., 1].abs().max() <= cfg.max_steer
    assert (actions[:, 0] - actions[:, 1]).abs().min(-1).values.max() > 0  # modes differ
    lr = (scalars[:, LENGTH] / 2).clamp(min=0.5)[:, None]
    torch.testing.assert_close(pos, rollout(scalars[:, V0][:, None], actions, lr))
