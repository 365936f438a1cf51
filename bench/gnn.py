"""Per-step latency of the streaming recognizer vs a plain PyG forward that rebuilds the graph.

    .venv/bin/python bench/gnn.py [--window 40] [--steps 600] [--checkpoint C]

One thread. Each step feeds one frame of a synthetic session (with dropouts). Three variants,
measured in the same run over the same frames:
  plain      - preprocess the window, build edge_index from the layout, PyG forward (GCNConv
               normalises every call): what a straightforward implementation does each frame
  cached     - StreamingRecognizer(continual=False): structure and normalisation built once,
               BatchNorm folded, the whole window recomputed each frame
  continual  - StreamingRecognizer(continual=True): only frames that can have changed recomputed
Warm-up steps are skipped; p50/p99 are reported with the ratio against `plain`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.operator_side.synthetic import DEMO_SCRIPT, OperatorProfile, synthesize  # noqa: E402
from services.recognizer.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint  # noqa: E402
from services.recognizer.gate import FamiliarityGate  # noqa: E402
from services.recognizer.model import SSTGCN, ModelConfig  # noqa: E402
from services.recognizer.preprocess import PreprocessConfig, preprocess_windows  # noqa: E402
from services.recognizer.streaming import StreamingRecognizer  # noqa: E402
from shared.layout import FRAME_LAYOUT  # noqa: E402


def plain_step(model: SSTGCN, window: np.ndarray, cfg: PreprocessConfig) -> np.ndarray:
    w = preprocess_windows(window, cfg)
    n_w = window.shape[0]
    spatial = FRAME_LAYOUT.spatial_edge_index(n_w)  # rebuilt every step, as a naive loop would
    temporal = FRAME_LAYOUT.temporal_edges(n_w)
    ei = torch.from_numpy(np.concatenate([spatial, temporal, temporal[::-1]], axis=1))
    x = torch.from_numpy(w.x[0].reshape(-1, w.x.shape[-1]))
    with torch.no_grad():
        return torch.softmax(model(x, ei), -1).numpy()[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--checkpoint", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    path = args.checkpoint or (SHIPPED_CHECKPOINT if SHIPPED_CHECKPOINT.is_file() else None)
    if path is not None and args.window == load_checkpoint(path).window_size:
        ck = load_checkpoint(path)
        model, classes, cfg = ck.model, ck.classes, ck.preprocess
        source = str(path)
    else:
        cfg = PreprocessConfig()
        model = SSTGCN(ModelConfig(in_channels=cfg.n_features)).eval()
        classes = ["cut", "stab", "flip", "push", "idle"]
        source = "random weights"
    nodes = synthesize(DEMO_SCRIPT, seed=2, operator=OperatorProfile(dropout=0.02, burst_rate=0.1)).nodes
    total = args.window + args.warmup + args.steps
    nodes = np.concatenate([nodes] * (total // len(nodes) + 1))[:total]
    n_w = args.window

    def run_stream(
        continual: bool, gate: FamiliarityGate | None = None
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        rec = StreamingRecognizer(model, n_w, classes, cfg, continual=continual, gate=gate)
        times, probs = [], []
        for t in range(total):
            t0 = time.perf_counter()
            out = rec.push(nodes[t])
            dt = time.perf_counter() - t0
            if t >= n_w - 1 + args.warmup:
                times.append(dt)
                probs.append(out.probabilities)
        return np.array(times) * 1e3, probs

    plain_t, plain_p = [], []
    for t in range(n_w - 1, total):
        t0 = time.perf_counter()
        p = plain_step(model, nodes[t - n_w + 1 : t + 1], cfg)
        dt = time.perf_counter() - t0
        if t >= n_w - 1 + args.warmup:
            plain_t.append(dt * 1e3)
            plain_p.append(p)
    plain_t = np.array(plain_t)
    cached_t, cached_p = run_stream(False)
    cont_t, cont_p = run_stream(True)
    # the unfamiliar-motion gate's cost: the same stream with a Mahalanobis gate (the default score;
    # its means and precision are what a fitted gate holds, here from this stream's own features)
    hidden = model.cfg.hidden
    rng = np.random.default_rng(0)
    gate = FamiliarityGate(
        threshold=-100.0,
        means=rng.normal(size=(4, hidden)).tolist(),
        precision=np.eye(hidden).tolist(),
    )
    # paired: both recognizers take each frame in turn, so the machine's load hits both alike (two
    # streams one after the other differed by +-100 us on the shared machine for the same code)
    recs = [StreamingRecognizer(model, n_w, classes, cfg, continual=True, gate=g) for g in (None, gate)]
    pair_t: list[list[float]] = [[], []]
    for t in range(total):
        for i, rec in enumerate(recs):
            t0 = time.perf_counter()
            rec.push(nodes[t])
            if t >= n_w - 1 + args.warmup:
                pair_t[i].append(time.perf_counter() - t0)
    ungated_t, gated_t = (np.array(v) * 1e3 for v in pair_t)
    err = max(float(np.abs(a - b).max()) for a, b in zip(plain_p, cont_p, strict=True) if b is not None)
    base = np.median(plain_t)
    print(f"S-ST-GCN streaming step, N_w={n_w}, {len(cont_t)} steps, 1 thread, model: {source}")
    print(f"{'variant':<12}{'p50 ms':>9}{'p99 ms':>9}{'speed-up (p50)':>16}")
    for name, ts in (("plain PyG", plain_t), ("cached", cached_t), ("continual", cont_t)):
        print(f"{name:<12}{np.median(ts):>9.3f}{np.percentile(ts, 99):>9.3f}{base / np.median(ts):>15.1f}x")
    print(f"max |p_continual - p_plain| = {err:.2e}")
    extra = float(np.median(gated_t - ungated_t))
    print(
        f"continual + Mahalanobis gate: p50 {np.median(gated_t):.3f} ms, p99 {np.percentile(gated_t, 99):.3f} ms "
        f"(gate adds {extra * 1e3:.0f} us a frame, median of paired steps; target <= 100 us)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
