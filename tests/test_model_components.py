"""StarNet's components against references: torch_geometric's GATConv, the NumPy bicycle model."""

from __future__ import annotations

import numpy as np
import torch
from torch_geometric.nn import GATConv

from model.kinematics import bound_actions, rollout
from model.stargraph import DenseGAT, star_adjacency
from pipeline import kinematics


def test_dense_gat_equals_torch_geometric_gatconv() -> None:
    torch.manual_seed(0)
    g, l_, d, heads = 5, 6, 32, 8
    valid = torch.rand(g, l_) > 0.3
    valid[0] = False  # a graph with no vectors: only the centre's self-loop
    x = torch.randn(g, l_ + 1, d)
    ours = DenseGAT(d, heads)
    ref = GATConv(d, d // heads, heads=heads, concat=True, add_self_loops=False, negative_slope=0.2)
    with torch.no_grad():
        ours.bias.copy_(torch.randn(d))
        ref.lin.weight.copy_(ours.lin.weight)
        ref.att_src.copy_(ours.att_src)
        ref.att_dst.copy_(ours.att_dst)
        ref.bias.copy_(ours.bias)
    adj = star_adjacency(valid)
    out = ours(x, adj)
    # The same graphs as one block-diagonal torch_geometric graph: edge j -> i where adj[g, i, j].
    gi, i, j = torch.nonzero(adj, as_tuple=True)
    offset = gi * (l_ + 1)
    edge_index = torch.stack([offset + j, offset + i])
    expected = ref(x.reshape(-1, d), edge_index).reshape(g, l_ + 1, d)
    present = torch.cat([torch.ones(g, 1, dtype=torch.bool), valid], dim=1)
    torch.testing.assert_close(out[present], expected[present], atol=1e-5, rtol=1e-5)


def test_torch_rollout_matches_numpy_reference() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1.5, (4, 3, 30))
    steer = rng.normal(0, 0.2, (4, 3, 30))
    v0 = rng.uniform(0, 15, (4, 1))
    lr = rng.uniform(1.5, 3.0, (4, 1))
    ref = kinematics.rollout(0.0, 0.0, 0.0, v0, a, steer, lr)[..., :2]
    ours = rollout(torch.tensor(v0), torch.tensor(np.stack([a, steer], -1)), torch.tensor(lr))
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-9)


def test_bounded_actions_never_leave_their_bounds() -> None:
    raw = torch.randn(1000, 30, 2) * 100
    act = bound_actions(raw, 8.0, np.pi / 4)
    assert act[..., 0].abs().max() <= 8.0 and act[..., 1].abs().max() <= np.pi / 4
