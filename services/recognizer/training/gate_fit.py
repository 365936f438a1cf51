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
from services.recognizer.gate import SCORES, FamiliarityGate, auroc, familiarity, fpr_at_tpr, threshold_at_tpr
from services.recognizer.model import forward_windows
from services.recognizer.preprocess import preprocess_windows
from services.recognizer.training.dataset import Session, WindowSet, load_sessions

log = logging.getLogger(__name__)
N_ACTIONS = 4


@torch.no_grad()
def window_logits(
    ck: Checkpoint, sessions: list[Session], stride: int = 1, batch_size: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """(logits [n, C], labels [n]) of every `stride`-th window of `sessions` (labels as trained)."""
    ws = WindowSet(sessions, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
    rows = np.arange(0, len(ws), max(1, stride))
    ck.model.eval()
    out = np.zeros((len(rows), len(ck.classes)), dtype=np.float32)
    for i in range(0, len(rows), batch_size):
        r = rows[i : i + batch_size]
        w = preprocess_windows(ws.raw(r), ws.cfg)
        out[i : i + len(r)] = forward_windows(ck.model, torch.from_numpy(w.x)).numpy()
    return out, ws.labels[rows]


def fit_gate(
    ck: Checkpoint, sessions: list[Session], tpr: float = 0.95, score: str = "energy", stride: int = 4
) -> FamiliarityGate:
    """The gate whose threshold passes `tpr` of the correctly recognised action windows."""
    logits, y = window_logits(ck, sessions, stride)
    ok = (y < N_ACTIONS) & (logits.argmax(1) == y)
    if ok.sum() < 20:
        raise ValueError(
            f"only {int(ok.sum())} correctly recognised action windows to fit the gate on (need >= 20): "
            "more labelled action clips are needed"
        )
    s = familiarity(logits[ok], score)
    return FamiliarityGate(
        threshold=threshold_at_tpr(s, tpr), score_name=score, tpr=tpr, fitted_windows=int(ok.sum())
    )


def gate_report(ck: Checkpoint, sessions: list[Session], stride: int = 1) -> dict[str, Any]:
    """AUROC / FPR@95 of each score (action windows vs non-action sessions' windows) and
    `counted_as_action` with the checkpoint's own gate (or without one)."""
    inl = [s for s in sessions if s.kind != "non_action"]
    outl = [s for s in sessions if s.kind == "non_action"]
    res: dict[str, Any] = {}
    li, yi = window_logits(ck, inl, stride) if inl else (np.zeros((0, len(ck.classes))), np.zeros(0, int))
    lo, _ = window_logits(ck, outl, stride) if outl else (np.zeros((0, len(ck.classes))), np.zeros(0, int))
    act = yi < N_ACTIONS
    for name in SCORES:
        a, b = familiarity(li[act], name), familiarity(lo, name)
        res[name] = {"auroc": auroc(a, b), "fpr_at_95_tpr": fpr_at_tpr(a, b, 0.95)}
    gate = FamiliarityGate.from_dict(ck.gate)
    logits = np.concatenate([li[~act], lo])  # every window labelled -1
    if len(logits):
        as_action = logits.argmax(1) < N_ACTIONS
        passes = (
            familiarity(logits, gate.score_name) >= gate.threshold
            if gate is not None
            else np.ones(len(logits), bool)
        )
        res["counted_as_action"] = float((as_action & passes).mean())
        res["classified_as_action"] = float(as_action.mean())
        if len(lo):
            n_o = len(lo)
            res["non_action_counted_as_action"] = float((as_action[-n_o:] & passes[-n_o:]).mean())
    if gate is not None and act.any():
        ok = act & (li.argmax(1) == yi)
        res["action_windows_passing"] = (
            float((familiarity(li[ok], gate.score_name) >= gate.threshold).mean())
            if ok.any()
            else float("nan")
        )
    res["gate"] = gate.to_dict() if gate is not None else None
    res["windows"] = {
        "action": int(act.sum()),
        "labelled_minus_1": int(len(logits)),
        "non_action": int(len(lo)),
    }
    return res


def fit_and_save(
    checkpoint: Path | None, data: Path, out: Path | None, tpr: float, score: str
) -> tuple[Path, FamiliarityGate]:
    """`teleop gate`: fit on `data`, write the checkpoint with its gate (atomically) to `out`."""
    ck = load_checkpoint(checkpoint)
    sessions = load_sessions(data)
    gate = fit_gate(ck, sessions, tpr=tpr, score=score)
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
