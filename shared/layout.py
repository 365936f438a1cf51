"""The graph layout as data: one table of nodes and spatial edges; window graphs derived from it.

The paper's S-ST-GCN graph (Section II.B, docs/actions.md) has, per frame, the 7 upper-body BlazePose
landmarks and the object, joined by the BlazePose connections plus index finger-object. A window
of N_w frames stacks N_w copies (node index = frame * 8 + node) and joins each node to itself in
the next frame. Everything that needs a graph (training batches, streaming, tests) asks this
module, so the layout is written down once.

    FRAME_LAYOUT.edge_index(40)     # int64 [2, 16*40 + 2*8*39], spatial and temporal, both directions
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from shared.schemas import NODE_NAMES


@dataclass(frozen=True)
class FrameLayout:
    """Nodes of one frame, its undirected spatial edges and the reference (centre) node."""

    name: str
    nodes: tuple[str, ...]
    edges: tuple[tuple[int, int], ...]
    center: int

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def spatial_edge_index(self, n_w: int) -> np.ndarray:
        """Spatial edges of every frame, each stored in both directions: int64 [2, 2*E*n_w]."""
        e = np.asarray(self.edges, dtype=np.int64).T  # [2, E]
        both = np.concatenate([e, e[::-1]], axis=1)  # [2, 2E]
        offsets = np.arange(n_w, dtype=np.int64) * self.n_nodes
        return (both[:, None, :] + offsets[None, :, None]).reshape(2, -1)

    def temporal_edges(self, n_w: int) -> np.ndarray:
        """Undirected temporal edges, node in frame t -> same node in frame t+1: int64 [2, V*(n_w-1)]."""
        src = np.arange(self.n_nodes * (n_w - 1), dtype=np.int64)
        return np.stack([src, src + self.n_nodes])

    def edge_index(self, n_w: int) -> np.ndarray:
        """All directed edge entries of an n_w-frame window (what GCNConv consumes)."""
        return _edge_index_cached(self, n_w).copy()


@lru_cache(maxsize=64)
def _edge_index_cached(layout: FrameLayout, n_w: int) -> np.ndarray:
    if n_w < 1:
        raise ValueError(f"window size must be >= 1, got {n_w}")
    t = layout.temporal_edges(n_w)
    return np.concatenate([layout.spatial_edge_index(n_w), t, t[::-1]], axis=1)


FRAME_LAYOUT = FrameLayout(
    name="upper_body_object_8",
    nodes=NODE_NAMES,
    # BlazePose (11,12) (12,14) (14,16) (16,18) (16,22) (16,20) (18,20) and (20, object)
    edges=((0, 1), (1, 2), (2, 3), (3, 4), (3, 6), (3, 5), (4, 5), (5, 7)),
    center=0,
)
LAYOUTS = {FRAME_LAYOUT.name: FRAME_LAYOUT}
