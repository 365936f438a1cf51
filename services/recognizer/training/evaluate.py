"""Evaluation: window-level accuracy and confusion; on scripted sessions, frame-level metrics.

Window level: every window of every session (stride 1 unless asked otherwise), labelled as in
`dataset`; accuracy overall and per class and the confusion matrix (rows = truth).

Scripted sessions (several actions with idle between) are run the way the live recognizer runs:
the prediction at frame t is the window *ending* at t (no look-ahead), and frames before the
window is full have none. On those frames we report per-frame accuracy (truth -1 = idle),
segmental F1@{10,25,50} (MS-TCN's definition: a predicted segment is a hit when its best IoU
with a truth segment of the same class reaches the threshold and that segment is not hit yet;
tp, fp and fn pooled over all sessions), the delay from each action's onset to the first frame
of the first run of `stable` consecutive frames predicting it (the FSM, asking for that run, can
act `stable - 1` frames later), and the share of idle frames predicted idle: over all idle frames, and over "steady" idle
frames whose whole window is idle.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from services.recognizer.model import SSTGCN, forward_windows
from services.recognizer.preprocess import PreprocessConfig, preprocess_windows
from services.recognizer.training.dataset import Session, WindowSet
from shared.files import save_figure
from shared.schemas import ACTION_CLASSES, IDLE


@torch.no_grad()
def predict_windows(
    model: SSTGCN, ws: WindowSet, rows: np.ndarray | None = None, batch_size: int = 256
) -> np.ndarray:
    """Class probabilities [n, C] for the given window rows (all by default)."""
    model.eval()
    rows = np.arange(len(ws)) if rows is None else rows
    out = np.zeros((len(rows), len(ws.classes)), dtype=np.float32)
    for i in range(0, len(rows), batch_size):
        r = rows[i : i + batch_size]
        w = preprocess_windows(ws.raw(r), ws.cfg)
        out[i : i + len(r)] = torch.softmax(forward_windows(model, torch.from_numpy(w.x)), -1).numpy()
    return out


def window_metrics(y: np.ndarray, pred: np.ndarray, classes: Sequence[str]) -> dict[str, Any]:
    k = len(classes)
    conf = np.zeros((k, k), dtype=np.int64)
    np.add.at(conf, (y, pred), 1)
    per = {
        c: (float(conf[i, i] / conf[i].sum()) if conf[i].sum() else float("nan"))
        for i, c in enumerate(classes)
    }
    return {
        "accuracy": float((y == pred).mean()) if len(y) else float("nan"),
        "per_class": per,
        "n_windows": int(len(y)),
        "confusion": conf.tolist(),
        "classes": list(classes),
    }


def _segments(seq: np.ndarray) -> list[tuple[int, int, int]]:
    """(label, start, end-exclusive) runs of a label sequence."""
    out = []
    start = 0
    for i in range(1, len(seq) + 1):
        if i == len(seq) or seq[i] != seq[start]:
            out.append((int(seq[start]), start, i))
            start = i
    return out


def segment_counts(
    truth: np.ndarray, pred: np.ndarray, threshold: float, ignore: int | None = None
) -> tuple[int, int, int]:
    """(tp, fp, fn) of segmental F1@threshold, as MS-TCN's eval.py counts them: each predicted
    segment is compared with every truth segment of its class; it is a hit when the best IoU
    reaches the threshold and that truth segment is not hit yet, else a false positive. Segments
    of class `ignore` (idle) are not scored."""
    ts = [s for s in _segments(truth) if s[0] != ignore]
    ps = [s for s in _segments(pred) if s[0] != ignore]
    hit = [False] * len(ts)
    tp = 0
    for lab, a, b in ps:
        best, best_j = 0.0, -1
        for j, (tl, ta, tb) in enumerate(ts):
            if tl != lab:
                continue
            iou = max(0, min(b, tb) - max(a, ta)) / (max(b, tb) - min(a, ta))
            if iou > best:
                best, best_j = iou, j
        if best_j >= 0 and best >= threshold and not hit[best_j]:
            hit[best_j] = True
            tp += 1
    return tp, len(ps) - tp, len(ts) - tp


def f1_from_counts(tp: int, fp: int, fn: int) -> float:
    """F1 of pooled counts; 0 when nothing was predicted or nothing was there (MS-TCN)."""
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    return 2 * precision * recall / (precision + recall) if precision + recall else 0.0


def segmental_f1(truth: np.ndarray, pred: np.ndarray, threshold: float, ignore: int | None = None) -> float:
    """Segmental F1@threshold of one sequence (MS-TCN); over many, pool `segment_counts` instead."""
    return f1_from_counts(*segment_counts(truth, pred, threshold, ignore))


@torch.no_grad()
def frame_predictions(
    model: SSTGCN, nodes: np.ndarray, n_w: int, cfg: PreprocessConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Causal per-frame (pred, ok) for one session: frame t uses frames t-N_w+1..t; -2 = no prediction."""
    t = nodes.shape[0]
    pred = np.full(t, -2, dtype=np.int64)
    ok = np.zeros(t, dtype=bool)
    if t < n_w:
        return pred, ok
    win = np.lib.stride_tricks.sliding_window_view(nodes, n_w, axis=0).transpose(0, 3, 1, 2)
    for i in range(0, len(win), 256):
        w = preprocess_windows(np.ascontiguousarray(win[i : i + 256]), cfg)
        p = forward_windows(model, torch.from_numpy(w.x)).argmax(-1).numpy()
        idx = np.arange(i, i + len(p)) + n_w - 1
        pred[idx] = np.where(w.ok, p, -2)
        ok[idx] = w.ok
    return pred, ok


def scripted_metrics(
    model: SSTGCN,
    sessions: Sequence[Session],
    n_w: int,
    classes: Sequence[str],
    cfg: PreprocessConfig,
    stable: int = 5,
) -> dict[str, Any]:
    """Frame-level metrics over scripted sessions (see module docstring)."""
    idle_idx = classes.index(IDLE) if IDLE in classes else len(ACTION_CLASSES)
    correct = total = 0
    idle_hit = idle_tot = steady_hit = steady_tot = 0
    f1 = {10: [0, 0, 0], 25: [0, 0, 0], 50: [0, 0, 0]}  # pooled (tp, fp, fn) over sessions
    delays: list[float] = []
    missed = 0
    fps = 20.0
    for s in sessions:
        fps = s.data.fps
        truth = np.where(s.data.labels < 0, idle_idx, s.data.labels).astype(np.int64)
        pred, ok = frame_predictions(model, s.data.nodes, n_w, cfg)
        have = pred >= 0
        if IDLE not in classes:  # 4-class model: score action frames only
            have &= truth != idle_idx
        correct += int((pred[have] == truth[have]).sum())
        total += int(have.sum())
        is_idle = have & (truth == idle_idx)
        idle_tot += int(is_idle.sum())
        idle_hit += int((pred[is_idle] == idle_idx).sum())
        cs = np.concatenate([[0], np.cumsum(truth != idle_idx)])
        window_idle = np.zeros(len(truth), dtype=bool)
        window_idle[n_w - 1 :] = (cs[n_w:] - cs[:-n_w]) == 0
        steady = is_idle & window_idle
        steady_tot += int(steady.sum())
        steady_hit += int((pred[steady] == idle_idx).sum())
        # frames without a prediction (window not classifiable) count as idle; nothing else is
        # overwritten (a 4-class model's frames on idle truth were: its segments then ended
        # exactly where the truth's did)
        p_seq = np.where(pred >= 0, pred, idle_idx)
        for th, counts in f1.items():
            c = segment_counts(truth[n_w - 1 :], p_seq[n_w - 1 :], th / 100, ignore=idle_idx)
            f1[th] = [x + y for x, y in zip(counts, c, strict=True)]
        segs = list(_segments(truth))
        for i, (lab, a, b) in enumerate(segs):
            if lab == idle_idx or b < n_w:
                continue
            # the window lags, so the search may run past the segment's end, but never into the
            # next action's segment: a missed cut took the next cut's detection as its own
            nxt = next((sa for sl, sa, _ in segs[i + 1 :] if sl != idle_idx), len(truth))
            run, hit = 0, None
            for t in range(max(a, n_w - 1), min(len(truth), b + 2 * n_w, nxt)):
                run = run + 1 if pred[t] == lab else 0
                if run >= stable:
                    hit = t - stable + 1
                    break
            if hit is None:
                missed += 1
            else:
                delays.append((hit - a) / fps)
    return {
        "n_sessions": len(sessions),
        "frame_accuracy": correct / total if total else float("nan"),
        "n_frames": total,
        "idle_as_idle": idle_hit / idle_tot if idle_tot else float("nan"),
        "idle_as_idle_steady": steady_hit / steady_tot if steady_tot else float("nan"),
        "f1": {f"F1@{k}": f1_from_counts(*v) for k, v in f1.items()},
        "onset_delay_s": {
            "median": float(np.median(delays)) if delays else float("nan"),
            "p90": float(np.percentile(delays, 90)) if delays else float("nan"),
            "n": len(delays),
            "missed": missed,
        },
        "stable_frames": stable,
    }


def plot_confusion(conf: Sequence[Sequence[int]], classes: Sequence[str], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = np.asarray(conf, dtype=float)
    norm = c / np.clip(c.sum(1, keepdims=True), 1, None)
    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(classes)):
        for j in range(len(classes)):
            ax.text(
                j,
                i,
                f"{norm[i, j]:.2f}\n{int(c[i, j])}",
                ha="center",
                va="center",
                fontsize=7,
                color="white" if norm[i, j] > 0.5 else "black",
            )
    ax.set_xticks(range(len(classes)), classes)
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("predicted")
    ax.set_ylabel("truth")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)


def evaluate_checkpoint(checkpoint: Any, data: Any, threads: int = 1, stride: int = 1) -> dict[str, Any]:
    """Everything `teleop eval` reports, as one JSON-ready dict."""
    from services.recognizer.checkpoint import load_checkpoint
    from services.recognizer.training.dataset import load_sessions

    if threads > 0:
        torch.set_num_threads(threads)
    ck = load_checkpoint(checkpoint)
    sessions = load_sessions(data)
    ws = WindowSet(sessions, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
    rows = np.arange(0, len(ws), max(1, stride))
    pred = predict_windows(ck.model, ws, rows).argmax(1)
    out = window_metrics(ws.labels[rows], pred, ck.classes)
    out.update(
        {
            "checkpoint": str(ck.path),
            "data": str(data),
            "n_sessions": len(sessions),
            "window_size": ck.window_size,
        }
    )
    scripted = [s for s in sessions if s.is_scripted]
    if scripted:
        out["scripted"] = scripted_metrics(ck.model, scripted, ck.window_size, ck.classes, ck.preprocess)
    from services.recognizer.training.gate_fit import gate_report

    # the unfamiliar-motion gate: AUROC / FPR@95 with action windows as inliers and non-action
    # sessions' windows as outliers, and the share of -1 windows the live recognizer would count
    out["gate"] = gate_report(ck, sessions, stride=max(1, stride))
    out["counted_as_action"] = out["gate"].get("counted_as_action")
    return out
