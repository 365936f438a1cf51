"""GCN normalisation of a window graph, built once, and its aggregation as dense per-frame algebra.

A window graph is regular: every frame has the same 8x8 spatial adjacency and every node is
joined to itself in the neighbouring frames. GCNConv's symmetric normalisation
D^-1/2 (A + I) D^-1/2 therefore splits into, per frame t, an 8x8 spatial block S_t (self-loops
included) and per-node temporal coefficients c_t between frames t and t+1; only the first and
last frame differ (one temporal neighbour fewer). Aggregating node features Z [B, N_w, 8, C]:

    out[:, t] = S_t Z[:, t] + c_{t-1} * Z[:, t-1] + c_t * Z[:, t+1]

which is exactly what PyG's GCNConv computes on `layout.edge_index(N_w)` (tests check it), but
without a scatter over edges: a batched matmul and two shifted multiply-adds. Training,
evaluation and the streaming recognizer all use it; the plain PyG path stays as the reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from shared.layout import FRAME_LAYOUT, FrameLayout


@dataclass(frozen=True)
class WindowNorm:
    """Normalised adjacency of an N_w-frame window: spatial blocks [N_w, V, V], temporal coefficients [N_w-1, V]."""

    n_w: int
    spatial: torch.Tensor
    temporal: torch.Tensor

    def aggregate(self, z: torch.Tensor) -> torch.Tensor:
        """Â Z for Z [B, N_w, V, C] (or [N_w, V, C])."""
        out = torch.matmul(self.spatial, z)
        if self.n_w > 1:
            c = self.temporal.unsqueeze(-1)  # [N_w-1, V, 1]
            out[..., 1:, :, :] += c * z[..., :-1, :, :]
            out[..., :-1, :, :] += c * z[..., 1:, :, :]
        return out

    def aggregate_rows(self, z: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """(Â Z) restricted to frames `rows` of one window, Z [N_w, V, C]: what streaming recomputes."""
        out = torch.matmul(self.spatial[rows], z[rows])
        if self.n_w > 1:
            prev = rows - 1
            has_prev = prev >= 0
            nxt = rows + 1
            has_next = nxt < self.n_w
            if bool(has_prev.any()):
                p = prev[has_prev]
                out[has_prev] += self.temporal[p].unsqueeze(-1) * z[p]
            if bool(has_next.any()):
                r = rows[has_next]
                out[has_next] += self.temporal[r].unsqueeze(-1) * z[r + 1]
        return out


@lru_cache(maxsize=32)
def window_norm(n_w: int, layout: FrameLayout = FRAME_LAYOUT) -> WindowNorm:
    v = layout.n_nodes
    a = np.zeros((v, v))
    for i, j in layout.edges:
        a[i, j] = a[j, i] = 1.0
    temporal_deg = np.full(n_w, 2.0)
    if n_w == 1:
        temporal_deg[:] = 0.0
    else:
        temporal_deg[[0, -1]] = 1.0
    deg = 1.0 + a.sum(1)[None, :] + temporal_deg[:, None]  # [N_w, V], self-loop included
    dinv = deg**-0.5
    spatial = dinv[:, :, None] * (a + np.eye(v))[None] * dinv[:, None, :]
    temporal = dinv[:-1] * dinv[1:]
    return WindowNorm(
        n_w,
        torch.tensor(spatial, dtype=torch.float32),
        torch.tensor(temporal.reshape(-1, v), dtype=torch.float32),
    )
