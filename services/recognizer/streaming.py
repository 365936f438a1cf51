"""Streaming recognizer: one Observation's nodes in, class probabilities out, every frame.

The moving window advances one frame per `push`. Before it is full the output reports the fill
level; after that it carries the class probabilities, the arg-max label (a class name or "idle")
and its confidence, or no label and a reason when the window is not classifiable (left shoulder
missing in most frames). Preprocessing is the same `preprocess_windows` chain training used.

Speed. The window graph's GCN normalisation is built once (`window_graph.window_norm`) and each
BatchNorm is folded into its layer's weights. On top of that the recognizer is *continual*
(CoST-GCN style): every per-frame intermediate (aggregated inputs, each layer's transformed and
activated node features) is cached, and when the window slides by one frame only the frames whose
value can have changed are recomputed: those whose input features changed (the new frame, and any
frame whose imputed value changed), those next to a changed frame in the previous layer (one
temporal hop per layer), and the frames whose normalisation changed because they are at, or next
to, the window's two ends. Those always form one range at the window's head and one at its tail,
each one frame wider per layer: with three layers 4 + 5 of 40 frames at the last layer, fewer
below. Caches are ring buffers (no copying per frame) and the arithmetic is numpy float32, whose
per-call overhead is far below torch's at these sizes. The result equals recomputation (tests
compare with a batch forward, atol 1e-5).

    rec = StreamingRecognizer.from_checkpoint()          # the shipped N_w = 40 model
    out = rec.push(obs.nodes)                            # StreamOutput(fill, ready, probabilities, label, ...)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from services.recognizer.checkpoint import load_checkpoint
from services.recognizer.model import SSTGCN
from services.recognizer.preprocess import REASON_CENTER_MISSING, PreprocessConfig, preprocess_windows
from services.recognizer.window_graph import window_norm
from shared.schemas import N_NODES

REASON_FILLING = "window filling"


@dataclass
class StreamOutput:
    fill: float
    ready: bool
    probabilities: np.ndarray | None = None
    label: str | None = None
    confidence: float = 0.0
    reason: str = ""
    recomputed_frames: int = 0  # frames recomputed at the last layer (window size = full recompute)


def _mm(a: np.ndarray, w: torch.Tensor) -> np.ndarray:
    """[k, V, C_in] @ [C_in, C_out] through torch's single-threaded GEMM (numpy views, no copies)."""
    k, v, c = a.shape
    return torch.from_numpy(np.ascontiguousarray(a).reshape(k * v, c)).mm(w).numpy().reshape(k, v, -1)


class _Ring:
    """A window of N frames inside a 2N buffer; sliding moves a start index, copying once per N frames."""

    def __init__(self, n: int, shape: tuple[int, ...]) -> None:
        self.n = n
        self.buf = np.zeros((2 * n, *shape), dtype=np.float32)
        self.s = 0

    @property
    def view(self) -> np.ndarray:
        return self.buf[self.s : self.s + self.n]

    def slide(self) -> np.ndarray:
        self.s += 1
        if self.s + self.n > len(self.buf):
            self.buf[: self.n - 1] = self.buf[self.s : self.s + self.n - 1]
            self.s = 0
        return self.view


class StreamingRecognizer:
    """Moving-window S-ST-GCN over single frames, with cached structure and continual updates."""

    def __init__(
        self,
        model: SSTGCN,
        window_size: int,
        classes: list[str],
        preprocess: PreprocessConfig | None = None,
        continual: bool = True,
    ) -> None:
        if len(classes) != model.cfg.n_classes:
            raise ValueError(f"{len(classes)} class names for a model with {model.cfg.n_classes} outputs")
        self.window_size = int(window_size)
        self.classes = list(classes)
        self.preprocess = preprocess or PreprocessConfig()
        self.continual = continual and self.window_size >= 6
        norm = window_norm(self.window_size)
        self._spatial = norm.spatial.numpy().copy()  # [N, V, V]
        self._temporal = norm.temporal.numpy().copy()[..., None]  # [N-1, V, 1]
        self._fold(model)
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None, continual: bool = True) -> StreamingRecognizer:
        ck = load_checkpoint(path)
        return cls(ck.model, ck.window_size, ck.classes, ck.preprocess, continual=continual)

    # ------------------------------------------------------------------ set-up

    @torch.no_grad()
    def _fold(self, model: SSTGCN) -> None:
        """Per layer (W [in, out], b [out]) as numpy, with eval-mode BatchNorm folded in."""
        model.eval()
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        for conv, bn in zip(model.convs, model.norms, strict=True):
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            w = conv.lin.weight.t() * scale[None, :]
            b = (conv.bias - bn.running_mean) * scale + bn.bias
            self.layers.append((w.contiguous().clone(), b.numpy().copy()))
        self.slope = np.float32(model.act.negative_slope)
        self.head_w = model.head.weight.t().contiguous().numpy().copy()
        self.head_b = model.head.bias.numpy().copy()

    def reset(self) -> None:
        """Forget the window (e.g. after a pause or a camera switch)."""
        n, v = self.window_size, N_NODES
        self._raw = np.full((n, v, 2), np.nan, dtype=np.float32)
        self._count = 0
        self._primed = False
        f = self.preprocess.n_features
        self._x = _Ring(n, (v, f))
        self._agg0 = _Ring(n, (v, f))  # Â X: the first layer aggregates before its (wider) matmul
        hid = [int(w.shape[1]) for w, _ in self.layers]
        self._h = [_Ring(n, (v, c)) for c in hid]  # activated output of each layer
        self._z = [_Ring(n, (v, c)) for c in hid[1:]]  # H_{l-1} W_l for layers 2..L

    # ------------------------------------------------------------------ inference

    def push(self, nodes: np.ndarray) -> StreamOutput:
        """Add one frame's nodes [8, 2] (normalised x, y; NaN = not detected) and classify the window."""
        nodes = np.asarray(nodes, dtype=np.float32)
        if nodes.shape != (N_NODES, 2):
            raise ValueError(f"nodes must be [{N_NODES}, 2], got {nodes.shape}")
        self._raw[:-1] = self._raw[1:]
        self._raw[-1] = nodes
        n = self.window_size
        self._count = min(self._count + 1, n)
        if self._count < n:
            return StreamOutput(fill=self._count / n, ready=False, reason=REASON_FILLING)
        win = preprocess_windows(self._raw, self.preprocess)
        x = win.x[0]
        if self._primed and self.continual:
            recomputed = self._update(x)
        else:
            recomputed = self._full(x)
            self._primed = True
        logits = self._h[-1].view.mean(axis=(0, 1)) @ self.head_w + self.head_b
        e = np.exp(logits - logits.max())
        probs = (e / e.sum()).astype(np.float32)
        if not bool(win.ok[0]):
            return StreamOutput(
                fill=1.0, ready=True, reason=REASON_CENTER_MISSING, recomputed_frames=recomputed
            )
        k = int(probs.argmax())
        return StreamOutput(1.0, True, probs, self.classes[k], float(probs[k]), "", recomputed)

    def _act(self, t: np.ndarray) -> np.ndarray:
        return np.maximum(t, t * self.slope)

    def _aggregate(self, z: np.ndarray, a: int, b: int) -> np.ndarray:
        """Rows [a, b) of Â Z for one window Z [N, V, C]."""
        n = self.window_size
        out = np.matmul(self._spatial[a:b], z[a:b])
        lo = max(a, 1)
        if lo < b:
            out[lo - a :] += self._temporal[lo - 1 : b - 1] * z[lo - 1 : b - 1]
        hi = min(b, n - 1)
        if a < hi:
            out[: hi - a] += self._temporal[a:hi] * z[a + 1 : hi + 1]
        return out

    def _full(self, x: np.ndarray) -> int:
        n = self.window_size
        self._x.view[:] = x
        return self._layers_on([(0, n)], x, slide=False)

    def _update(self, x: np.ndarray) -> int:
        """Slide every cache by one frame and recompute the head and tail ranges that can have changed."""
        n = self.window_size
        old = self._x.slide()
        # Features of kept frames change only where imputation drew on the frame that left (a prefix).
        diff = np.nonzero((x[:-1] != old[:-1]).any(axis=(1, 2)))[0]
        old[:] = x
        head = int(diff[-1]) + 1 if len(diff) else 0
        return self._layers_on([(0, head), (n - 1, n)], x, slide=True)

    def _layers_on(self, ranges: list[tuple[int, int]], x: np.ndarray, slide: bool) -> int:
        """Recompute every layer on dirty frame ranges (input ranges grow by one frame per layer)."""
        n = self.window_size
        rings = [self._agg0, *self._h, *self._z]
        views = {id(r): (r.slide() if slide else r.view) for r in rings}
        agg0 = views[id(self._agg0)]
        z_in = x
        prev_ranges = ranges
        for li, (w, b) in enumerate(self.layers):
            if slide:  # grow each range by one hop and by the frames whose normalisation changed
                (_, h1), (t0, _) = ranges[0], ranges[-1]
                head_end = max(2, h1 + 1 if h1 > 0 else 0)
                tail_start = min(n - 3, t0 - 1)
                ranges = [(0, n)] if head_end >= tail_start else [(0, head_end), (tail_start, n)]
            h = views[id(self._h[li])]
            if li == 0:
                for a, c in ranges:
                    agg0[a:c] = self._aggregate(z_in, a, c)
                    h[a:c] = self._act(_mm(agg0[a:c], w) + b)
            else:
                z = views[id(self._z[li - 1])]
                prev_h = views[id(self._h[li - 1])]
                for a, c in prev_ranges:
                    z[a:c] = _mm(prev_h[a:c], w)
                for a, c in ranges:
                    h[a:c] = self._act(self._aggregate(z, a, c) + b)
            prev_ranges = ranges
        return sum(c - a for a, c in ranges)
