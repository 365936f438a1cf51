"""Accuracy under perturbations, in the layout of the paper's Table II (rows = condition).

Each perturbation is applied to the raw nodes of held-out single-action and idle sessions (what
the camera would have seen), then the ordinary preprocessing and model run on every `stride`-th
window:

- camera shift: the whole image content moves by (+0.05, +0.03) (the camera was bumped)
- camera back: everything shrinks by 7 % about the image centre (the paper moved its camera ~5 cm)
- operator scale 0.8 / 1.2: a smaller / bigger operator (body and sponge scaled about the shoulders)
- 10 % landmark dropout: each landmark of each frame lost with probability 0.1
- object dropouts: the sponge box lost in bursts (3-20 frames) covering about 20 % of the frames
- slower / faster operator: time resampled to 0.7x / 1.4x speed

    teleop robustness --data runs/data/test     # shipped checkpoint
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from services.recognizer.checkpoint import load_checkpoint
from services.recognizer.training import json_out
from services.recognizer.training.augment import resample_tempo
from services.recognizer.training.dataset import Session, WindowSet, load_sessions
from services.recognizer.training.evaluate import predict_windows, window_metrics
from shared.sessions import SessionData

log = logging.getLogger(__name__)

Perturb = Callable[[SessionData, np.random.Generator], SessionData]


def _with_nodes(d: SessionData, nodes: np.ndarray, labels: np.ndarray | None = None) -> SessionData:
    nodes = nodes.astype(np.float32)
    nodes[(nodes < -0.05) | (nodes > 1.05)] = np.nan
    nodes[np.isnan(nodes).any(-1)] = np.nan
    return SessionData(
        nodes=nodes, labels=d.labels if labels is None else labels, classes=d.classes, fps=d.fps, meta=d.meta
    )


def shift(dx: float, dy: float) -> Perturb:
    return lambda d, rng: _with_nodes(d, d.nodes + np.array([dx, dy], np.float32))


def zoom(k: float) -> Perturb:
    return lambda d, rng: _with_nodes(d, 0.5 + k * (d.nodes - 0.5))


def operator_scale(k: float) -> Perturb:
    def f(d: SessionData, rng: np.random.Generator) -> SessionData:
        mid = np.nanmean(d.nodes[:, :2], axis=(0, 1))
        return _with_nodes(d, mid + k * (d.nodes - mid))

    return f


def landmark_dropout(p: float) -> Perturb:
    def f(d: SessionData, rng: np.random.Generator) -> SessionData:
        n = d.nodes.copy()
        n[:, :7][rng.uniform(size=n.shape[:1] + (7,)) < p] = np.nan
        return _with_nodes(d, n)

    return f


def object_bursts(cover: float) -> Perturb:
    def f(d: SessionData, rng: np.random.Generator) -> SessionData:
        n = d.nodes.copy()
        t = len(n)
        lost = np.zeros(t, bool)
        while lost.mean() < cover:
            s = int(rng.integers(0, t))
            lost[s : s + int(rng.integers(3, 21))] = True
        n[lost, 7] = np.nan
        return _with_nodes(d, n)

    return f


def tempo(speed: float) -> Perturb:
    """Resample time: speed < 1 = a slower operator (more frames for the same motion)."""

    def f(d: SessionData, rng: np.random.Generator) -> SessionData:
        r = resample_tempo(d, speed)
        return _with_nodes(d, r.nodes, r.labels)

    return f


PERTURBATIONS: dict[str, Perturb] = {
    "none": lambda d, rng: d,
    "camera shift (+0.05, +0.03)": shift(0.05, 0.03),
    "camera back (zoom 0.93)": zoom(0.93),
    "operator scale 0.8": operator_scale(0.8),
    "operator scale 1.2": operator_scale(1.2),
    "10 % landmark dropout": landmark_dropout(0.10),
    "object dropouts (bursts, 20 %)": object_bursts(0.20),
    "slower operator (0.7x)": tempo(0.7),
    "faster operator (1.4x)": tempo(1.4),
}


def robustness_table(
    checkpoint: Any, sessions: list[Session], seed: int = 0, stride: int = 2
) -> dict[str, Any]:
    from tqdm import tqdm

    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    ck = load_checkpoint(checkpoint)
    sessions = [s for s in sessions if not s.is_scripted]
    if not sessions:  # an all-NaN table, exit 0, before
        raise ValueError("no single-action or idle sessions to perturb (scripted sessions are not used)")
    rows: dict[str, Any] = {}
    for name, fn in tqdm(PERTURBATIONS.items(), desc="robustness", unit="condition"):
        rng = np.random.default_rng(seed)
        pert = [Session(s.name, fn(s.data, rng), s.kind) for s in sessions]
        ws = WindowSet(pert, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
        idx = np.arange(0, len(ws), stride)
        pred = predict_windows(ck.model, ws, idx).argmax(1)
        rows[name] = window_metrics(ws.labels[idx], pred, ck.classes)
        log.info("%s: accuracy %.3f over %d windows", name, rows[name]["accuracy"], len(idx))
    return {"checkpoint": str(ck.path), "classes": ck.classes, "window_size": ck.window_size, "rows": rows}


def to_markdown(result: dict[str, Any]) -> str:
    classes = result["classes"]
    head = "| condition | all | " + " | ".join(classes) + " |\n|---|" + "---|" * (len(classes) + 1) + "\n"
    lines = []
    for name, m in result["rows"].items():
        cells = [f"{100 * m['accuracy']:.1f}"] + [f"{100 * m['per_class'][c]:.1f}" for c in classes]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def run_robustness(checkpoint: Any, data: Path, out: Path, seed: int = 0, stride: int = 4) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    result = robustness_table(checkpoint, load_sessions(data), seed=seed, stride=stride)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json_out.dumps(result, indent=2))
    md = to_markdown(result)
    (out / "robustness.md").write_text(md)
    print(md)
    print(f"wrote {out}/robustness.md and robustness.json")
    return result
