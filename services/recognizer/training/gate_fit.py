"""Fitting and measuring the unfamiliar-motion gate (services/recognizer/gate.py) offline.

Fit: the familiarity scores of a checkpoint's *correctly recognised action windows* on the data
it was trained on; the threshold passes `tpr` of them. Measure: inliers are action windows (of
data the checkpoint did not train on, for a figure that means anything), outliers the windows
of non-action sessions (waving, drinking, ...); AUROC and the outliers' FPR at the inliers' 95 %
TPR; and `counted_as_action`, the share of windows labelled -1 (idle, transitions, non-actions)
that the live recognizer would count toward an action: one of the four classes *and* through
the gate. The live recognizer scores each window's logits the same way (`StreamingRecognizer`).

    teleop gate --checkpoint runs/train/x/checkpoint.pt --data runs/data/mix     # fit, in place
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.recognizer.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from services.recognizer.gate import (
    SCORES,
    FamiliarityGate,
    auroc,
    fit_mahalanobis,
    fpr_at_tpr,
    threshold_at_tpr,
)
from services.recognizer.model import pooled_windows
from services.recognizer.preprocess import preprocess_windows
from services.recognizer.training.dataset import Session, WindowSet, load_sessions

log = logging.getLogger(__name__)
N_ACTIONS = 4


@torch.no_grad()
def window_outputs(
    ck: Checkpoint, sessions: list[Session], stride: int = 1, batch_size: int = 256
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(logits [n, K], pooled features [n, C], labels [n]) of every `stride`-th window."""
    ws = WindowSet(sessions, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
    rows = np.arange(0, len(ws), max(1, stride))
    ck.model.eval()
    logits = np.zeros((len(rows), len(ck.classes)), dtype=np.float32)
    feats = np.zeros((len(rows), ck.model.cfg.hidden), dtype=np.float32)
    for i in range(0, len(rows), batch_size):
        r = rows[i : i + batch_size]
        w = preprocess_windows(ws.raw(r), ws.cfg)
        f = pooled_windows(ck.model, torch.from_numpy(w.x))
        feats[i : i + len(r)] = f.numpy()
        logits[i : i + len(r)] = ck.model.head(f).numpy()
    return logits, feats, ws.labels[rows]


def _scores(
    gate_or_name: FamiliarityGate | str, logits: np.ndarray, feats: np.ndarray, fit: tuple | None = None
) -> np.ndarray:
    if isinstance(gate_or_name, FamiliarityGate):
        return np.asarray(gate_or_name.score(logits, feats))
    if gate_or_name == "mahalanobis":
        assert fit is not None
        probe = FamiliarityGate(threshold=0.0, means=fit[0].tolist(), precision=fit[1].tolist())
        return np.asarray(probe.score(logits, feats))
    return np.asarray(FamiliarityGate(threshold=0.0, score_name=gate_or_name).score(logits))


def fit_gate(
    ck: Checkpoint,
    sessions: list[Session],
    tpr: float = 0.95,
    score: str = "mahalanobis",
    stride: int = 4,
    ridge: float = 1e-3,
) -> FamiliarityGate:
    """The gate whose threshold passes `tpr` of the correctly recognised action windows.

    `ridge` shrinks the Mahalanobis covariance toward its mean variance: 1e-3 suits a gate fitted
    on a whole training set; fitted on a few clips of one operator it passed 0.2 % of that
    operator's other action windows, where 0.1 passed 40 % (docs/calibration.md)."""
    if score not in SCORES:
        raise ValueError(f"unknown gate score {score!r}; valid: {', '.join(SCORES)}")
    logits, feats, y = window_outputs(ck, sessions, stride)
    ok = (y < N_ACTIONS) & (logits.argmax(1) == y)
    if ok.sum() < 20:
        raise ValueError(
            f"only {int(ok.sum())} correctly recognised action windows to fit the gate on (need >= 20): "
            "more labelled action clips are needed"
        )
    extra: dict[str, Any] = {}
    if score == "mahalanobis":
        means, prec = fit_mahalanobis(feats[ok].astype(np.float64), y[ok], N_ACTIONS, ridge=ridge)
        extra = {"means": means.tolist(), "precision": prec.tolist()}
    probe = FamiliarityGate(threshold=0.0, score_name=score, **extra)
    s = np.asarray(probe.score(logits[ok], feats[ok]))
    return FamiliarityGate(
        threshold=threshold_at_tpr(s, tpr), score_name=score, tpr=tpr, fitted_windows=int(ok.sum()), **extra
    )


def gate_report(ck: Checkpoint, sessions: list[Session], stride: int = 1) -> dict[str, Any]:
    """AUROC / FPR@95 of each score (action windows vs non-action sessions' windows) and
    `counted_as_action` with the checkpoint's own gate (or without one)."""
    inl = [s for s in sessions if s.kind != "non_action"]
    outl = [s for s in sessions if s.kind == "non_action"]
    k, c = len(ck.classes), ck.model.cfg.hidden
    empty = (np.zeros((0, k), np.float32), np.zeros((0, c), np.float32), np.zeros(0, np.int64))
    li, fi, yi = window_outputs(ck, inl, stride) if inl else empty
    lo, fo, _ = window_outputs(ck, outl, stride) if outl else empty
    act = yi < N_ACTIONS
    gate = FamiliarityGate.from_dict(ck.gate)
    res: dict[str, Any] = {}
    for name in SCORES:
        if name == "mahalanobis":
            if gate is None or not gate.needs_features:
                continue  # its means and covariance come from the checkpoint's own training windows
            a, b = _scores(gate, li[act], fi[act]), _scores(gate, lo, fo)
        else:
            a, b = _scores(name, li[act], fi[act]), _scores(name, lo, fo)
        res[name] = {"auroc": auroc(a, b), "fpr_at_95_tpr": fpr_at_tpr(a, b, 0.95)}
    logits = np.concatenate([li[~act], lo])  # every window labelled -1
    feats = np.concatenate([fi[~act], fo])
    if len(logits):
        as_action = logits.argmax(1) < N_ACTIONS
        passes = (
            _scores(gate, logits, feats) >= gate.threshold if gate is not None else np.ones(len(logits), bool)
        )
        res["counted_as_action"] = float((as_action & passes).mean())
        res["classified_as_action"] = float(as_action.mean())
        if len(lo):
            n_o = len(lo)
            res["non_action_counted_as_action"] = float((as_action[-n_o:] & passes[-n_o:]).mean())
    if gate is not None and act.any():
        ok = act & (li.argmax(1) == yi)
        res["action_windows_passing"] = (
            float((_scores(gate, li[ok], fi[ok]) >= gate.threshold).mean()) if ok.any() else float("nan")
        )
    res["gate"] = (
        {"score": gate.score_name, "threshold": gate.threshold, "tpr": gate.tpr} if gate is not None else None
    )
    res["windows"] = {
        "action": int(act.sum()),
        "labelled_minus_1": int(len(logits)),
        "non_action": int(len(lo)),
    }
    return res


def fit_and_save(
    checkpoint: Path | None, data: Path, out: Path | None, tpr: float, score: str, ridge: float = 1e-3
) -> tuple[Path, FamiliarityGate]:
    """`teleop gate`: fit on `data`, write the checkpoint with its gate (atomically) to `out`."""
    ck = load_checkpoint(checkpoint)
    sessions = load_sessions(data)
    gate = fit_gate(ck, sessions, tpr=tpr, score=score, ridge=ridge)
    ck.gate = gate.to_dict()
    target = out or ck.path
    assert target is not None
    save_checkpoint(target, ck)
    log.info(
        "gate %s >= %.4f (passes %.0f %% of %d action windows of %s) -> %s",
        score,
        gate.threshold,
        100 * tpr,
        gate.fitted_windows,
        data,
        target,
    )
    return Path(target), gate
