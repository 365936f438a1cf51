"""S-ST-GCN (paper, Section II.B): three GCNConv layers, BatchNorm, LeakyReLU, Dropout, mean pool, linear head.

Input is a batch of window graphs (node features from `preprocess`, edges from `layout`); output
is one logit per class. With `idle` in the class list the model has a fifth output for "no action"
(actions.md); the paper's four-class configuration is the same model with four outputs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch_geometric.nn import GCNConv, global_mean_pool


@dataclass(frozen=True)
class ModelConfig:
    in_channels: int = 3
    hidden: int = 128
    n_layers: int = 3
    n_classes: int = 5
    dropout: float = 0.3
    negative_slope: float = 0.01

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class SSTGCN(nn.Module):
    """The paper's simplified spatio-temporal GCN."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        dims = [cfg.in_channels] + [cfg.hidden] * cfg.n_layers
        self.convs = nn.ModuleList(GCNConv(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.norms = nn.ModuleList(nn.BatchNorm1d(cfg.hidden) for _ in range(cfg.n_layers))
        self.dropout = nn.Dropout(cfg.dropout)
        self.act = nn.LeakyReLU(cfg.negative_slope)
        self.head = nn.Linear(cfg.hidden, cfg.n_classes)

    def forward(
        self,
        x: torch.Tensor,
        edge_index: torch.Tensor,
        batch: torch.Tensor | None = None,
        n_graphs: int | None = None,
    ) -> torch.Tensor:
        if batch is None:
            batch = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = self.dropout(self.act(norm(conv(x, edge_index))))
        return self.head(global_mean_pool(x, batch, size=n_graphs))


def forward_windows(model: SSTGCN, x: torch.Tensor) -> torch.Tensor:
    """Logits for windows x [B, N_w, V, F] through the same weights, using the window's fixed structure.

    Mathematically identical to `model(x_flat, edge_index, batch)` (GCNConv with its default
    normalisation and self-loops) but without per-edge scatter; see `window_graph`.
    """
    from services.recognizer.window_graph import window_norm

    norm = window_norm(x.shape[-3])
    h = x
    for conv, bn in zip(model.convs, model.norms, strict=True):
        if conv.in_channels < conv.out_channels:  # aggregate first where it is cheaper (same result)
            h = conv.lin(norm.aggregate(h))
        else:
            h = norm.aggregate(conv.lin(h))
        h = h + conv.bias
        b, t, v, c = h.shape
        h = model.dropout(model.act(bn(h.reshape(-1, c)))).reshape(b, t, v, c)
    return model.head(h.mean(dim=(1, 2)))
