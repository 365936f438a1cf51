"""S-ST-GCN (paper, Section II.B): three GCNConv layers, BatchNorm, LeakyReLU, Dropout, pool, linear head.

Input is a batch of window graphs (node features from `preprocess`, edges from `layout`); output
is one logit per class. With `idle` in the class list the model has a fifth output for "no action"
(docs/actions.md); the paper's four-class configuration is the same model with four outputs.

Pooling. The paper's global mean pool weighs every frame of the window alike, and the GCN layers
are the same at every frame (their receptive field is three frames), so the head sees the share
of the window that looks like each action: a new action has to fill a large part of the window
before it outweighs the idle frames before it, however clear its first frames are. `pool =
"position"` (beyond the paper) replaces the uniform weights over the window's frames with learned
ones (a softmax over one logit per frame position, initialised to zero, which is the mean pool),
so training can decide how much the newest frames count; nodes within a frame are still averaged.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys
import tempfile
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

with warnings.catch_warnings():
    # torch_geometric 2.x scripts a pooling helper at import time, and torch 2.14 warns that
    # torch.jit.script is deprecated: on every `teleop eval`, train and recognizer start
    warnings.filterwarnings("ignore", message=r"`torch\.jit\.script` is deprecated", category=FutureWarning)
    from torch_geometric.nn import GCNConv, global_mean_pool

from services.recognizer.pooling import POOLS
from shared.schemas import N_NODES


@dataclass(frozen=True)
class ModelConfig:
    in_channels: int = 3
    hidden: int = 128
    n_layers: int = 3
    n_classes: int = 5
    dropout: float = 0.3
    negative_slope: float = 0.01
    pool: str = "mean"  # mean (the paper's) | position (learned weights per frame position)
    window: int = 0  # frames per window; needed (and only used) by the position pool

    def __post_init__(self) -> None:
        if self.pool not in POOLS:
            raise ValueError(f"pool must be one of {POOLS}, got {self.pool!r}")
        if isinstance(self.window, bool) or not isinstance(self.window, int):
            raise ValueError(f"window must be an integer number of frames, got {self.window!r}")
        if self.pool == "position" and self.window < 1:
            raise ValueError(f"the position pool needs the window length, got window={self.window}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_template_cleanup_registered = False


def _remove_pyg_template_files() -> None:
    """Delete the `propagate` modules PyG rendered into the temp folder for this process.

    torch_geometric (2.8) writes each MessagePassing class's jinja-rendered `propagate` to a
    `NamedTemporaryFile(delete=False)` the first time the class is instantiated in a process and
    never removes it: every recognizer start, training run or test process left one file in /tmp
    (hundreds on this machine). The module stays in `sys.modules`, so the file is only needed for
    source lookups (tracebacks, TorchScript) while the process runs; it goes at exit.
    """
    tmp = Path(tempfile.gettempdir()).resolve()
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None)
        if (
            not name.startswith("torch_geometric.")
            or not path
            or not name.endswith(tuple(f"_{k}" for k in ("propagate", "edge_updater")))
        ):
            continue
        p = Path(path)
        if p.parent.resolve() == tmp and p.name.startswith(f"{name}_"):
            with contextlib.suppress(OSError):
                os.unlink(p)


def _clean_templates_at_exit() -> None:
    global _template_cleanup_registered
    if not _template_cleanup_registered:
        _template_cleanup_registered = True
        atexit.register(_remove_pyg_template_files)


class SSTGCN(nn.Module):
    """The paper's simplified spatio-temporal GCN."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        dims = [cfg.in_channels] + [cfg.hidden] * cfg.n_layers
        self.convs = nn.ModuleList(GCNConv(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        _clean_templates_at_exit()
        self.norms = nn.ModuleList(nn.BatchNorm1d(cfg.hidden) for _ in range(cfg.n_layers))
        self.dropout = nn.Dropout(cfg.dropout)
        self.act = nn.LeakyReLU(cfg.negative_slope)
        self.head = nn.Linear(cfg.hidden, cfg.n_classes)
        if cfg.pool == "position":
            self.time_logits = nn.Parameter(torch.zeros(cfg.window))

    def frame_weights(self) -> torch.Tensor | None:
        """Each frame position's share of the pool [N_w], or None for the plain mean."""
        if self.cfg.pool == "mean":
            return None
        return torch.softmax(self.time_logits, dim=0)

    def pool(self, h: torch.Tensor) -> torch.Tensor:
        """[B, N_w, V, C] node activations -> [B, C]."""
        w = self.frame_weights()
        if w is None:
            return h.mean(dim=(1, 2))
        return torch.einsum("btc,t->bc", h.mean(dim=2), w)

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
        if self.cfg.pool == "mean":
            return self.head(global_mean_pool(x, batch, size=n_graphs))
        # window graphs are all N_w frames of V nodes, numbered frame by frame (layout.edge_index)
        n = n_graphs if n_graphs is not None else int(batch.max()) + 1
        if x.shape[0] != n * self.cfg.window * N_NODES:
            raise ValueError(
                f"{x.shape[0]} nodes are not {n} windows of {self.cfg.window} frames x {N_NODES} nodes "
                "(the position pool needs whole windows of its own length)"
            )
        return self.head(self.pool(x.reshape(n, self.cfg.window, N_NODES, x.shape[-1])))


def forward_windows(model: SSTGCN, x: torch.Tensor) -> torch.Tensor:
    """Logits for windows x [B, N_w, V, F] through the same weights, using the window's fixed structure.

    Mathematically identical to `model(x_flat, edge_index, batch)` (GCNConv with its default
    normalisation and self-loops) but without per-edge scatter; see `window_graph`.
    """
    return model.head(pooled_windows(model, x))


def pooled_windows(model: SSTGCN, x: torch.Tensor) -> torch.Tensor:
    """The pooled features [B, C] the head reads (what the unfamiliar-motion gate measures)."""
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
    return model.pool(h)
