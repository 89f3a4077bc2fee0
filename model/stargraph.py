"""Star-graph map encoder: per polyline chunk, a graph whose centre is the target's track
embedding and whose outer nodes are the chunk's vectors; 2 GAT layers, max-pool -> q_j.

The GAT is written in plain torch over padded [graphs, nodes] tensors (no Python loop per
graph); it computes exactly torch_geometric's GATConv on the star edges plus self-loops
(tested with copied weights): x'_i = sum_j alpha_ij W x_j + b over j in N(i) and i, with
alpha_ij = softmax_j LeakyReLU(a_src . W x_j + a_dst . W x_i).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class DenseGAT(nn.Module):
    """Multi-head GAT on graphs given as node features (G, V, D) and adjacency (G, V, V)."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        assert d % heads == 0
        self.heads, self.d_head = heads, d // heads
        self.lin = nn.Linear(d, d, bias=False)
        self.att_src = nn.Parameter(torch.empty(1, heads, self.d_head))
        self.att_dst = nn.Parameter(torch.empty(1, heads, self.d_head))
        self.bias = nn.Parameter(torch.zeros(d))
        nn.init.xavier_uniform_(self.lin.weight)
        nn.init.xavier_uniform_(self.att_src)
        nn.init.xavier_uniform_(self.att_dst)

    def forward(self, x: torch.Tensor, adj: torch.Tensor) -> torch.Tensor:
        g, v, _ = x.shape
        h = self.lin(x).view(g, v, self.heads, self.d_head)
        src = (h * self.att_src[:, None]).sum(-1)  # (G, V, heads)
        dst = (h * self.att_dst[:, None]).sum(-1)
        logits = F.leaky_relu(dst[:, :, None, :] + src[:, None, :, :], 0.2)  # (G, i, j, heads)
        logits = logits.masked_fill(~adj[..., None], float("-inf"))
        alpha = torch.softmax(logits, dim=2).nan_to_num(0.0)  # rows without edges: no message
        out = torch.einsum("gijh,gjhd->gihd", alpha, h).reshape(g, v, self.heads * self.d_head)
        return out + self.bias


def star_adjacency(valid: torch.Tensor) -> torch.Tensor:
    """(G, 1 + L, 1 + L) edges centre <-> each valid vector, plus self-loops of present nodes."""
    nodes = torch.cat([torch.ones_like(valid[:, :1]), valid], dim=1)  # centre always present
    adj = torch.zeros(valid.shape[0], nodes.shape[1], nodes.shape[1], dtype=torch.bool, device=valid.device)
    adj[:, 0, 1:] = valid
    adj[:, 1:, 0] = valid
    idx = torch.arange(nodes.shape[1], device=valid.device)
    adj[:, idx, idx] = nodes
    return adj


class StarGraph(nn.Module):
    """Polyline embeddings (B, Q, D) from map vectors (B, Q, L, F) and the centre feature (B, D)."""

    def __init__(self, vector_dim: int, d: int, heads: int = 8, layers: int = 2) -> None:
        super().__init__()
        self.embed = nn.Linear(vector_dim, d)
        self.gats = nn.ModuleList(DenseGAT(d, heads) for _ in range(layers))

    def forward(self, vectors: torch.Tensor, valid: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
        """Zeros for chunks without vectors (padding): only real chunks become graphs."""
        b, q = vectors.shape[:2]
        d = centre.shape[-1]
        chunk = valid.any(dim=-1)  # (B, Q)
        owner = torch.arange(b, device=vectors.device)[:, None].expand(b, q)[chunk]
        flat_valid = valid[chunk]  # (G, L)
        nodes = torch.cat([centre[owner][:, None, :], self.embed(vectors[chunk])], dim=1)  # (G, 1 + L, D)
        adj = star_adjacency(flat_valid)
        for k, gat in enumerate(self.gats):
            nodes = gat(nodes, adj)
            if k < len(self.gats) - 1:
                nodes = F.relu(nodes)
        present = torch.cat([torch.ones_like(flat_valid[:, :1]), flat_valid], dim=1)
        pooled = nodes.masked_fill(~present[..., None], float("-inf")).max(dim=1).values
        out = vectors.new_zeros(b, q, d)
        out[chunk] = pooled
        return out
