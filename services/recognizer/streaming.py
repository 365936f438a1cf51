"""Streaming recognizer: one Observation's nodes in, class probabilities out, every frame.

The moving window advances one frame per `push`. Before it is full the output reports the fill
level (or, from `min_frames` frames on, classifies the window padded with its first frame); after
that it carries the class probabilities, the arg-max label (a class name or "idle")
and its confidence, or no label and a reason when the window is not classifiable (left shoulder
missing in most frames). Preprocessing is the same `preprocess_windows` chain training used.

Speed. The window graph's GCN normalisation is built once (`window_graph.window_norm`) and each
BatchNorm is folded into its layer's weights. On top of that the recognizer is *continual*
(CoST-GCN style): every per-frame intermediate (features, each layer's activated output H_l and
the next layer's transform H_l W_{l+1}, the head's per-frame term of the pool) is cached, and
when the window slides by one frame only the frames whose value can have changed are recomputed:
those whose input features changed (the new frame, the first frame, whose velocity becomes 0, and
any frame whose imputed value changed), those next to a changed frame in the previous layer (one
temporal hop per layer), and the frames whose normalisation changed because they are at, or next
to, the window's two ends. Those always form one range at the window's head and one at its tail,
each one frame wider per layer: with three layers 4 + 5 of 40 frames at the last layer, fewer
below. Preprocessing is continual too: the forward-fill state slides, and only the frames whose
fill changed are run through `preprocess.features_from_centred` (the same code as
`preprocess_windows`, bit-equal). A short range aggregates through a precomputed dense block of
the normalised adjacency (one matmul instead of a spatial matmul and two shifted adds); caches
are torch ring buffers sharing one start index, so the views and blocks of a slide are built once
per (start, dirty head) and every step is a fixed list of about 20 in-place torch calls (addmm,
leaky_relu_, mm into the caches). Tests: features bit-equal to `preprocess_windows`, probabilities
equal to a full recompute (atol 1e-6) and to a batch forward (atol 1e-5).

    rec = StreamingRecognizer.from_checkpoint()          # the shipped N_w = 40 model
    out = rec.push(obs.nodes)                            # StreamOutput(fill, ready, probabilities, label, ...)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from services.recognizer.checkpoint import load_checkpoint
from services.recognizer.gate import FamiliarityGate
from services.recognizer.model import SSTGCN
from services.recognizer.preprocess import (
    PreprocessConfig,
    classify_reason,
    features_from_centred,
    fill_missing,
    preprocess_windows,
    sanitize_nodes,
)
from services.recognizer.window_graph import window_norm
from shared.schemas import N_NODES

REASON_FILLING = "window filling"
REASON_NONFINITE = "non-finite class scores"


@dataclass
class StreamOutput:
    fill: float
    ready: bool
    probabilities: np.ndarray | None = None
    label: str | None = None
    confidence: float = 0.0
    reason: str = ""
    recomputed_frames: int = 0  # frames recomputed at the last layer (window size = full recompute)
    familiarity: float | None = None  # the gate's score of this window (None: no gate, or not ready)
    familiar: bool = True  # False: the gate says the window is unlike the training windows


_DENSE_MAX = 8  # frame ranges up to this long aggregate through a dense normalised-adjacency block


class _Rings:
    """Windows of N frames inside 2N torch buffers sharing one start index; sliding moves the index
    and copies once per N frames, so a (start, frame range) always names the same buffer views."""

    def __init__(self, n: int, shapes: list[tuple[int, ...]]) -> None:
        self.n = n
        self.bufs = [torch.zeros((2 * n, *shape), dtype=torch.float32) for shape in shapes]
        self.s = 0

    def view(self, i: int) -> torch.Tensor:
        return self.bufs[i][self.s : self.s + self.n]

    def slide(self) -> None:
        self.s += 1
        if self.s + self.n > 2 * self.n:
            for buf in self.bufs:
                buf[: self.n - 1] = buf[self.s : self.s + self.n - 1].clone()
            self.s = 0


class StreamingRecognizer:
    """Moving-window S-ST-GCN over single frames, with cached structure and continual updates."""

    def __init__(
        self,
        model: SSTGCN,
        window_size: int,
        classes: list[str],
        preprocess: PreprocessConfig | None = None,
        continual: bool = True,
        gate: FamiliarityGate | None = None,
        min_frames: int | None = None,
    ) -> None:
        if len(classes) != model.cfg.n_classes:
            raise ValueError(f"{len(classes)} class names for a model with {model.cfg.n_classes} outputs")
        self.window_size = int(window_size)
        # Classify before the window is full (the first action sooner): from `min_frames` frames on,
        # the missing start of the window is the first frame repeated, as if the operator had stood
        # still before the stream began. The window size (the default) waits for a full window.
        self.min_frames = self.window_size if min_frames is None else int(min_frames)
        if not 1 <= self.min_frames <= self.window_size:
            raise ValueError(f"min_frames must be in [1, {self.window_size}], got {min_frames!r}")
        self.classes = list(classes)
        self.gate = gate
        self.preprocess = preprocess or PreprocessConfig()
        self.continual = continual and self.window_size >= 6
        n, v = self.window_size, N_NODES
        norm = window_norm(self.window_size)
        self._spatial = norm.spatial.clone()  # [N, V, V]
        self._temporal = norm.temporal.clone()[..., None]  # [N-1, V, 1]
        dense = np.zeros((n * v, n * v), dtype=np.float32)  # the same coefficients as one [NV, NV] matrix
        sp, tp = norm.spatial.numpy(), norm.temporal.numpy()
        idx = np.arange(v)
        for t in range(n):
            dense[t * v : (t + 1) * v, t * v : (t + 1) * v] = sp[t]
            if t + 1 < n:
                dense[t * v + idx, (t + 1) * v + idx] = tp[t]
                dense[(t + 1) * v + idx, t * v + idx] = tp[t]
        self._dense = dense
        self._blocks: dict[tuple[int, int], torch.Tensor] = {}
        self._rows_idx: dict[int, np.ndarray] = {}
        self._plans: dict[tuple[int, int], list[tuple]] = {}
        # the gate's Mahalanobis score reads the pooled features: the frame weights applied to the
        # ring of each frame's node-summed last-layer activations, from which the head term is made
        self._n_pooled = gate.n_features if gate is not None else 0
        self._fold(model)
        self.reset()

    @property
    def ready_fill(self) -> float:
        """The window fill from which windows are classified (1.0: only full windows)."""
        return self.min_frames / self.window_size

    @classmethod
    def from_checkpoint(
        cls, path: str | Path | None = None, continual: bool = True, min_frames: int | None = None
    ) -> StreamingRecognizer:
        ck = load_checkpoint(path)
        gate = FamiliarityGate.from_dict(ck.gate)
        if min_frames is not None:
            min_frames = min(min_frames, ck.window_size)  # a setting above the window: full windows only
        rec = cls(
            ck.model,
            ck.window_size,
            ck.classes,
            ck.preprocess,
            continual=continual,
            gate=gate,
            min_frames=min_frames,
        )
        rec.fps = ck.fps  # the rate the model was trained at (the service warns on another)
        return rec

    # ------------------------------------------------------------------ set-up

    @torch.no_grad()
    def _fold(self, model: SSTGCN) -> None:
        """Per layer W [in, out], b [out] with eval-mode BatchNorm folded in; the head tiled over nodes."""
        model.eval()
        self.layers: list[tuple[torch.Tensor, torch.Tensor]] = []
        for conv, bn in zip(model.convs, model.norms, strict=True):
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            w = conv.lin.weight.t() * scale[None, :]
            b = (conv.bias - bn.running_mean) * scale + bn.bias
            self.layers.append((w.contiguous().clone(), b.contiguous().clone()))
        self.slope = float(model.act.negative_slope)
        # pool then linear head = sum over frames of weight * (frame's node-summed activations [C]) @
        # head / V: the per-frame part is cached, so pooling is a weighted sum of N small rows; the
        # node sums are cached too (one ring row a frame), since the gate pools those same rows
        hw = model.head.weight.t().contiguous()  # [C, K]
        if self._n_pooled and self._n_pooled != hw.shape[0]:
            raise ValueError(f"the gate reads {self._n_pooled} features, the model pools {hw.shape[0]}")
        self._head_w = hw.clone()
        self.head_b = model.head.bias.numpy().copy()
        # the position pool weighs the frames' cached head terms; the mean pool sums them / N_w
        w = model.frame_weights()
        n = self.window_size
        if w is not None and w.shape[0] != n:
            raise ValueError(f"the model pools {w.shape[0]} frame positions, the window has {n}")
        self._frame_w = (
            np.full(n, 1.0 / n, dtype=np.float32) if w is None else w.numpy().astype(np.float32)
        ) / np.float32(N_NODES)
        self._frame_wt = torch.from_numpy(self._frame_w)  # the same weights, for torch's one-thread mv

    def reset(self) -> None:
        """Forget the window (e.g. after a pause or a camera switch)."""
        n, v = self.window_size, N_NODES
        self._raw = np.full((n, v, 2), np.nan, dtype=np.float32)
        self._present = np.zeros((n, v), dtype=bool)
        self._filled = np.full((n, v, 2), np.nan, dtype=np.float32)  # fill_missing's result, kept up to date
        self._count = 0
        self._primed = False
        f = self.preprocess.n_features
        self._x = np.zeros((n, v, f), dtype=np.float32)  # features of the window
        self._xt = torch.from_numpy(self._x)  # the same memory
        hid = [int(w.shape[1]) for w, _ in self.layers]
        # per frame: activated output H_l of layers 1..L-1, then Z_l = H_{l-1} W_l of layers 2..L (computed
        # once when H_{l-1} changes, not for every frame a range reads), then the last layer's head term
        shapes = [(v, c) for c in hid[:-1]] + [(v, c) for c in hid[1:]] + [(len(self.classes),)]
        self._head_i = len(shapes) - 1
        shapes.append((hid[-1],))  # index _head_i + 1: the frame's node-summed activations
        self._rings = _Rings(n, shapes)
        self._last = torch.zeros((n, v, hid[-1]))  # scratch for the last layer's recomputed frames
        # The slide plans hold views of the buffers just replaced: built again on the new ones.
        self._plans.clear()

    def _block(self, a: int, c: int) -> torch.Tensor:
        """Rows of frames [a, c) of the normalised adjacency, columns of frames [a-1, c+1) (clipped)."""
        blk = self._blocks.get((a, c))
        if blk is None:
            v, lo, hi = N_NODES, max(a - 1, 0), min(c + 1, self.window_size)
            blk = torch.from_numpy(np.ascontiguousarray(self._dense[a * v : c * v, lo * v : hi * v]))
            self._blocks[(a, c)] = blk
        return blk

    # ------------------------------------------------------------------ inference

    def push(self, nodes: np.ndarray) -> StreamOutput:
        """Add one frame's nodes [8, 2] (normalised x, y; NaN = not detected) and classify the window."""
        nodes = np.asarray(nodes, dtype=np.float32)
        if nodes.shape != (N_NODES, 2):
            raise ValueError(f"nodes must be [{N_NODES}, 2], got {nodes.shape}")
        nodes = sanitize_nodes(nodes, self.preprocess)  # implausible nodes = not detected, as in training
        n = self.window_size
        leaving = self._present[0].copy()
        self._raw[:-1] = self._raw[1:]
        self._raw[-1] = nodes
        self._count = min(self._count + 1, n)
        if self._count < n:
            if self._count < self.min_frames:
                return StreamOutput(fill=self._count / n, ready=False, reason=REASON_FILLING)
            return self._classify_partial()
        head = self._features_update(leaving) if self._primed and self.continual else None
        if head is None:
            why = self._full_features()
            recomputed = self._layers_on([(0, n)], slide=False)
            self._primed = True
        else:
            why = self._why()
            recomputed = self._layers_on([(0, head), (n - 1, n)], slide=True)
        return self._output(1.0, why, recomputed)

    def _classify_partial(self) -> StreamOutput:
        """A partly filled window, its start padded with the first frame, recomputed in full (the
        padding shrinks every frame, so nothing carries over; at most N_w - min_frames frames of
        a stream's start pay for it). The kept window is left as it was: the first full window
        primes the caches from the real frames."""
        n, m = self.window_size, self._count
        real = self._raw
        padded = real.copy()
        padded[: n - m] = real[n - m]
        self._raw = padded
        try:
            why = self._full_features()
            recomputed = self._layers_on([(0, n)], slide=False)
        finally:
            self._raw = real
        return self._output(m / n, why, recomputed)

    def _output(self, fill: float, why: str, recomputed: int) -> StreamOutput:
        """The classified window's StreamOutput (probabilities, label, the gate's verdict)."""
        logits = self._frame_w @ self._rings.view(self._head_i).numpy() + self.head_b
        e = np.exp(logits - logits.max())
        probs = (e / e.sum()).astype(np.float32)
        if not why and not np.all(np.isfinite(probs)):
            why = REASON_NONFINITE
        if why:
            return StreamOutput(fill=fill, ready=True, reason=why, recomputed_frames=recomputed)
        k = int(probs.argmax())
        out = StreamOutput(fill, True, probs, self.classes[k], float(probs[k]), "", recomputed)
        if self.gate is not None:
            pooled = (
                torch.mv(self._rings.view(self._head_i + 1).t(), self._frame_wt) if self._n_pooled else None
            )
            out.familiarity = float(self.gate.score(logits, pooled))
            out.familiar = self.gate.passes(out.familiarity)
        return out

    # ------------------------------------------------------------------ preprocessing

    def _full_features(self) -> str:
        """The whole window through `preprocess_windows`; also (re)builds the fill state. Returns
        why the window cannot be classified ("" when it can)."""
        win = preprocess_windows(self._raw, self.preprocess)
        self._x[:] = win.x[0]
        if self.continual:
            filled, present, _ = fill_missing(self._raw[None])
            self._filled[:] = filled[0]
            self._present[:] = present[0]
        return win.reasons()[0]

    def _why(self) -> str:
        """`preprocess_windows`' classifiable test on the kept present flags."""
        if self._all_present:
            return ""
        cfg = self.preprocess
        return classify_reason(
            int(np.count_nonzero(self._present[:, cfg.center_node])),
            int(np.count_nonzero(self._present[:, cfg.scale_node])),
            self.window_size,
            cfg,
        )

    def _features_update(self, leaving: np.ndarray) -> int | None:
        """Slide the fill state and features by one frame; the prefix length whose features changed.

        Forward fill changes a kept frame only for a node that was present in the frame that
        left and is missing at the new window start: its frames before its first detection now
        take that detection's value. A node first seen in the new frame fills every kept frame.
        None (recompute everything through `preprocess_windows`) when the centre node is
        nowhere in the window: that window's features depend on NaN handling, not on fill.
        """
        n, c = self.window_size, self.preprocess.center_node
        raw, pres, filled = self._raw, self._present, self._filled
        pres[:-1] = pres[1:]
        pres[-1] = ~np.isnan(raw[-1]).any(-1)
        ever = pres.any(axis=0)
        if not ever[c]:
            return None
        filled[:-1] = filled[1:]
        first = pres.argmax(axis=0)
        changed = 0
        for v in np.flatnonzero(~pres[0] & (leaving | (first == n - 1))):
            if ever[v]:
                f = int(first[v])
                filled[:f, v] = raw[f, v]
                changed = max(changed, f)
            else:  # gone from the window: its features become 0 (`where(ever, ...)`), values unused
                changed = n - 1
        filled[-1] = np.where(pres[-1][:, None], raw[-1], filled[-2])
        self._all_present = bool(pres.all())
        self._ever = ever
        self._x[:-1] = self._x[1:]
        # velocity looks k frames back (clamped to the first frame): k frames past the changed
        # ones, and frames [0, k), which look back to the new first frame
        k = self.preprocess.lookback
        head = min(changed + k, n - 1)
        if head >= n - 3 - k:
            self._x[:] = self._features(slice(None))
        else:  # frames [0, head) and the new one (with the k frames before it, for its velocity) at once
            rows = self._rows_idx.get(head)
            if rows is None:
                rows = np.r_[0:head, n - 1 - k : n].astype(np.intp)
                self._rows_idx[head] = rows
            x = self._features(rows)
            self._x[:head] = x[:head]
            self._x[-1] = x[-1]
        return head

    def _features(self, rows: np.ndarray | slice) -> np.ndarray:
        """Features of the fill state's frames `rows` as `preprocess_windows` computes them.

        Exact for each frame preceded in `rows` by the `lookback` frames before it in the
        window (its velocity), and for the window's first frames (which look back to frame 0)
        when `rows` starts with them.
        """
        c = self.preprocess.center_node
        f = self._filled[rows]
        x = f - f[:, c : c + 1, :]
        if not self._all_present:  # preprocess_windows' general branch; both steps elementwise
            if not self._ever.all():
                x = np.where(self._ever[None, :, None], x, 0.0)
            if not np.isfinite(x).all():
                x = np.nan_to_num(x, nan=0.0)
        return features_from_centred(x[None], self._present[rows][None], self.preprocess)[0]

    # ------------------------------------------------------------------ network

    def _layers_on(self, ranges: list[tuple[int, int]], slide: bool) -> int:
        """Recompute every layer on dirty frame ranges (input ranges grow by one frame per layer)."""
        n = self.window_size
        if slide:
            self._rings.slide()
            key = (self._rings.s, ranges[0][1])
            plan = self._plans.get(key)
            if plan is None:
                plan = self._plan(self._grow(ranges))
                if len(self._plans) > 4096:
                    self._plans.clear()
                self._plans[key] = plan
            grown = plan[0]
        else:
            grown, plan = [[(0, n)]] * len(self.layers), None
        if plan is not None and plan[1] is not None:  # the usual slide: small ranges, every view prepared
            slope = self.slope
            for blk, inp, w, b, out, post_in, post_w, post_out, pooled in plan[1]:
                if w is not None:
                    torch.addmm(b, blk.mm(inp), w, out=out)
                else:
                    torch.addmm(b, blk, inp, out=out)
                torch.nn.functional.leaky_relu_(out, slope)
                if pooled is not None:  # the last layer: node sums first, the head term reads them
                    torch.sum(out.view(pooled.shape[0], N_NODES, -1), dim=1, out=pooled)
                torch.mm(post_in, post_w, out=post_out)
        else:
            for li, rs in enumerate(grown):
                for a, c in rs:
                    self._range(li, a, c)
        return sum(c - a for a, c in grown[-1])

    def _grow(self, ranges: list[tuple[int, int]]) -> list[list[tuple[int, int]]]:
        """Each layer's output ranges after a slide, from the ranges whose input features changed:
        one temporal hop per layer, plus the frames whose normalisation changed (window ends)."""
        n, out = self.window_size, []
        for _ in self.layers:
            (_, h1), (t0, _) = ranges[0], ranges[-1]
            head_end = max(2, h1 + 1 if h1 > 0 else 0)
            tail_start = min(n - 3, t0 - 1)
            ranges = [(0, n)] if head_end >= tail_start else [(0, head_end), (tail_start, n)]
            out.append(ranges)
        return out

    def _views(
        self, li: int, a: int, c: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Layer li at frames [a, c): its input window (X, or Z_l), its output rows [(c-a)V, C],
        the step after it (rows @ W_{l+1} into Z_{l+1}, or node sums @ head into the head ring) and,
        for the last layer, where its node sums go (the head term's input)."""
        last, r = len(self.layers) - 1, self._rings
        src = self._xt if li == 0 else r.view(last + li - 1)
        if li < last:
            out = r.view(li)[a:c].view(-1, self.layers[li][0].shape[1])
            post_in, post_w, post_out = (
                out,
                self.layers[li + 1][0],
                r.view(last + li)[a:c].view(out.shape[0], -1),
            )
        else:
            out = self._last[: c - a].view(-1, self.layers[li][0].shape[1])
            pooled = r.view(self._head_i + 1)[a:c]
            return src, out, pooled, self._head_w, r.view(self._head_i)[a:c], pooled
        return src, out, post_in, post_w, post_out, None

    def _plan(self, grown: list[list[tuple[int, int]]]) -> tuple[list, list[tuple] | None]:
        """The blocks and views of one slide at the current ring start (None past the dense size)."""
        if any(c - a > _DENSE_MAX for rs in grown for a, c in rs):
            return grown, None
        n, plan = self.window_size, []
        for li, rs in enumerate(grown):
            w, b = self.layers[li]
            for a, c in rs:
                src, out, post_in, post_w, post_out, pooled = self._views(li, a, c)
                inp = src[max(a - 1, 0) : min(c + 1, n)].reshape(-1, src.shape[-1])
                plan.append(
                    (
                        self._block(a, c),
                        inp,
                        w if li == 0 else None,
                        b,
                        out,
                        post_in,
                        post_w,
                        post_out,
                        pooled,
                    )
                )
        return grown, plan

    def _range(self, li: int, a: int, c: int) -> None:
        """Layer li's activated output at frames [a, c) and the step after it (any range length)."""
        w, b = self.layers[li]
        lo, hi = max(a - 1, 0), min(c + 1, self.window_size)
        src, out, post_in, post_w, post_out, pooled = self._views(li, a, c)
        if c - a <= _DENSE_MAX:
            blk, inp = self._block(a, c), src[lo:hi].reshape(-1, src.shape[-1])
            if li == 0:  # aggregate before the (wider) matmul, as forward_windows does
                torch.addmm(b, blk.mm(inp), w, out=out)
            else:
                torch.addmm(b, blk, inp, out=out)
        elif li == 0:
            torch.addmm(b, self._aggregate(src[lo:hi], lo, a, c).view(-1, src.shape[-1]), w, out=out)
        else:
            torch.add(self._aggregate(src[lo:hi], lo, a, c).view(out.shape), b, out=out)
        torch.nn.functional.leaky_relu_(out, self.slope)
        if pooled is not None:
            torch.sum(out.view(c - a, N_NODES, -1), dim=1, out=pooled)
        torch.mm(post_in, post_w, out=post_out)

    def _aggregate(self, z: torch.Tensor, lo: int, a: int, c: int) -> torch.Tensor:
        """Rows [a, c) of Â Z, for Z given on frames [lo, lo + len(z)) covering [a-1, c+1) (clipped)."""
        n = self.window_size
        out = torch.matmul(self._spatial[a:c], z[a - lo : c - lo])
        p = max(a, 1)
        if p < c:
            out[p - a :].addcmul_(self._temporal[p - 1 : c - 1], z[p - 1 - lo : c - 1 - lo])
        q = min(c, n - 1)
        if a < q:
            out[: q - a].addcmul_(self._temporal[a:q], z[a + 1 - lo : q + 1 - lo])
        return out
