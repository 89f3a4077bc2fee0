"""Star-graph map encoder: per polyline chunk, a graph whose centre is the target's track
embedding and whose outer nodes are the chunk's vectors; 2 GAT layers, max-pool -> q_j.

The GAT is written in plain torch over padded [graphs, nodes] tensors (no Python loop per
graph) and uses the star shape (O(L) attention, not O(L^2)); it computes exactly
torch_geometric's GATConv on the star edges plus self-loops (tested with copied weights):
x'_i = sum_j alpha_ij W x_j + b over j in N(i) and i, with
alpha_ij = softmax_j LeakyReLU(a_src . W x_j + a_dst . W x_i).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class StarGAT(nn.Module):
    """Multi-head GAT on star graphs: node 0 is the centre, nodes 1..L the vectors (G, 1 + L, D).

    Edges run centre <-> each valid vector, plus self-loops. A star has 2L + 1 edges, so the
    attention is computed per edge set instead of over a dense (1 + L)^2 matrix: the centre
    attends over itself and its valid vectors, each vector over itself and the centre (a
    two-way softmax). Padded vectors send nothing and their own outputs are meaningless.
    ``directed``: the paper's star graph, edges from each vector to the centre only, so a
    vector's update is its self-loop alone (W x + b) and only the centre gathers.
    """

    def __init__(self, d: int, heads: int, directed: bool = False) -> None:
        super().__init__()
        assert d % heads == 0
        self.heads, self.d_head, self.directed = heads, d // heads, directed
        self.lin = nn.Linear(d, d, bias=False)
        self.att_src = nn.Parameter(torch.empty(1, heads, self.d_head))
        self.att_dst = nn.Parameter(torch.empty(1, heads, self.d_head))
        self.bias = nn.Parameter(torch.zeros(d))
        nn.init.xavier_uniform_(self.lin.weight)
        nn.init.xavier_uniform_(self.att_src)
        nn.init.xavier_uniform_(self.att_dst)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        g, v, d = x.shape
        w = self.lin.weight.view(self.heads, self.d_head, d)
        # Attention logits straight from x: a . (W x) = (a W) . x, one (D, heads) matmul each.
        src = x @ torch.einsum("hk,hkd->dh", self.att_src[0], w)  # (G, V, heads)
        dst = x @ torch.einsum("hk,hkd->dh", self.att_dst[0], w)
        h = self.lin(x).view(g, v, self.heads, self.d_head)
        # Centre: over itself and the valid vectors; sum_j alpha_j W x_j = W (sum_j alpha_j x_j).
        logits = F.leaky_relu(dst[:, :1] + src, 0.2)  # (G, V, heads)
        keep = torch.cat([torch.ones_like(valid[:, :1]), valid], dim=1)
        alpha = torch.softmax(logits.masked_fill(~keep[..., None], float("-inf")), dim=1)
        pooled_x = alpha.transpose(1, 2) @ x  # (G, heads, D)
        centre = torch.einsum("ghd,hkd->ghk", pooled_x, w)[:, None]  # (G, 1, heads, d_head)
        if self.directed:  # no edge into a vector: its self-loop has all the attention
            return torch.cat([centre, h[:, 1:]], dim=1).reshape(g, v, d) + self.bias
        # Vectors: a two-way softmax between the self-loop and the edge from the centre.
        self_logit = F.leaky_relu(dst[:, 1:] + src[:, 1:], 0.2)
        from_centre = F.leaky_relu(dst[:, 1:] + src[:, :1], 0.2)
        a_self = torch.sigmoid(self_logit - from_centre)[..., None]  # (G, L, heads, 1)
        vectors = h[:, :1] + a_self * (h[:, 1:] - h[:, :1])
        return torch.cat([centre, vectors], dim=1).reshape(g, v, d) + self.bias


class StarGraph(nn.Module):
    """Polyline embeddings (B, Q, D) from map vectors (B, Q, L, F) and the centre feature (B, D)."""

    def __init__(self, vector_dim: int, d: int, heads: int = 8, layers: int = 2, directed: bool = False) -> None:
        super().__init__()
        self.embed = nn.Linear(vector_dim, d)
        self.gats = nn.ModuleList(StarGAT(d, heads, directed) for _ in range(layers))

    def forward(self, vectors: torch.Tensor, valid: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
        """Zeros for chunks without vectors (padding): only real chunks become graphs."""
        b, q = vectors.shape[:2]
        d = centre.shape[-1]
        chunk = valid.any(dim=-1)  # (B, Q)
        owner = torch.arange(b, device=vectors.device)[:, None].expand(b, q)[chunk]
        flat_valid = valid[chunk]  # (G, L)
        nodes = torch.cat([centre[owner][:, None, :], self.embed(vectors[chunk])], dim=1)  # (G, 1 + L, D)
        for k, gat in enumerate(self.gats):
            nodes = gat(nodes, flat_valid)
            if k < len(self.gats) - 1:
                nodes = F.relu(nodes)
        present = torch.cat([torch.ones_like(flat_valid[:, :1]), flat_valid], dim=1)
        pooled = nodes.masked_fill(~present[..., None], float("-inf")).max(dim=1).values
        out = vectors.new_zeros(b, q, d)
        out[chunk] = pooled
        return out
