"""Per-operator calibration (`teleop adapt`): fine-tune a checkpoint on a few labelled clips of one
operator, refit its unfamiliar-motion gate on them, write a checkpoint the recognizer loads.

A model trained on one population of operators (bodies, cameras, styles) loses accuracy on a new
operator whose camera angle or way of moving it never saw; a few clips of that operator close most
of the gap. The recipe, each part chosen by measurement (docs/calibration.md):

- **what is tuned**: first the BatchNorm statistics, re-estimated on the operator's windows (AdaBN;
  kept only where the clips' windows score no worse), then (`--tune head`, the default) the head
  and the position pool's frame weights on the GCN's frame features, computed once, so a thousand
  steps cost seconds; `all` tunes every layer (BatchNorm statistics held), `none` only step one;
- **against forgetting**: L2-SP (Li et al., ICML 2018: a pull of every weight toward the base's,
  `--l2sp`) and few steps (`--steps`, and `--minutes`, at most 3 by default, on `--threads` 2);
  optionally windows of the base's own training data mixed into every batch (`--base-data`);
- **the gate**: refitted (class means, shared covariance, threshold at `--tpr`) on the adapted
  model's correctly recognised action windows of the clips, plus those of `--base-data` when
  given, with a covariance shrunk by `--gate-ridge`, so the operator's actions pass it; the base's
  gate, fitted on other operators' features, turned all of them away. Too few windows to fit it refuses the adapt.

Clips are `.npz` keypoint sessions (`teleop extract --label ACTION` writes them from a video, or
`teleop synth`): each one action, or rest (a clip with no action frame must say it is rest: a
file name starting with `idle`, or meta kind "idle"). Refused, naming the file: a clip that is not
a readable session (another node layout fails there), one with no labelled frame, one recorded at
another frame rate than the checkpoint's (its window would span another time), one shorter than
the window; and the set as a whole when an action has fewer than `MIN_ACTION_WINDOWS` windows.
The output is written once, atomically, at the end: an interrupted adapt leaves nothing.

    teleop adapt --data runs/data/me --out runs/adapt/me
    teleop recognizer --checkpoint runs/adapt/me/checkpoint.pt
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.recognizer.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from services.recognizer.model import SSTGCN, forward_windows
from services.recognizer.training import json_out
from services.recognizer.training.calibrate import recalibrate_batchnorm
from services.recognizer.training.dataset import Session, WindowSet, load_sessions, session_kind
from services.recognizer.training.evaluate import predict_windows
from services.recognizer.training.train import _features
from shared.files import atomic_write_text
from shared.schemas import ACTION_CLASSES, IDLE
from shared.sessions import SessionFileError, load_session

log = logging.getLogger(__name__)

TUNES = ("all", "head", "none")
#: Windows each action needs among the clips: the gate's class means and the head's
#: decision rest on them (one 7.5 s clip at N_w = 40 gives 111).
MIN_ACTION_WINDOWS = 20
#: Windows the BatchNorm statistics are re-estimated on (plenty for 128 means and variances).
BN_WINDOWS = 512
#: At most this many of --base-data's sessions join the clips in the gate's fit (time).
GATE_BASE_SESSIONS = 40


class AdaptInputError(ValueError):
    """The clips cannot calibrate this checkpoint; the message names the file and what is wrong."""


@dataclass(frozen=True)
class AdaptConfig:
    """One calibration run; the defaults are the measured recipe (docs/calibration.md)."""

    data: Path
    out: Path
    checkpoint: Path | None = None  # None: the shipped one
    tune: str = "head"
    steps: int = 100
    batch_size: int = 32
    lr: float = 3e-3
    l2sp: float = 1e-2
    augment: tuple[str, ...] = ("rotate", "scale")
    recalibrate: bool = True
    base_data: Path | None = None
    base_share: float = 0.25
    tpr: float = 0.95
    gate_ridge: float = 0.1
    minutes: float = 3.0
    threads: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.tune not in TUNES:
            raise ValueError(f"tune must be one of {', '.join(TUNES)}, got {self.tune!r}")
        if not 0.0 <= self.base_share < 1.0:
            raise ValueError(f"base_share must be in [0, 1), got {self.base_share}")


@dataclass
class ClipSet:
    """The operator's clips after the checks, with what the log and the report say about them."""

    sessions: list[Session]
    paths: list[Path]
    per_class: dict[str, int] = field(default_factory=dict)  # clips per class (idle = rest clips)


def _is_rest_clip(path: Path, meta: dict[str, Any]) -> bool:
    return path.stem.lower().startswith(IDLE) or meta.get("kind") == IDLE or meta.get("label") == IDLE


def load_clips(data: Path, ck: Checkpoint) -> ClipSet:
    """Read and check every clip of `data` (a directory, searched recursively, or one file)."""
    data = Path(data)
    if data.is_dir():
        paths = sorted(data.rglob("*.npz"))
        if not paths:
            raise AdaptInputError(f"{data}: no .npz clips in this directory")
    elif data.is_file():
        paths = [data]
    else:
        raise AdaptInputError(f"{data}: no such file or directory")
    sessions, per_class = [], Counter()
    n_w = ck.window_size
    for p in paths:
        try:
            d = load_session(p)  # a clip of another node layout fails here, naming key 'nodes'
        except SessionFileError as exc:
            raise AdaptInputError(f"{exc} (teleop adapt reads 8-node keypoint sessions)") from None
        if list(d.classes) != list(ACTION_CLASSES):
            raise AdaptInputError(f"{p}: key 'classes' is {d.classes}, expected {list(ACTION_CLASSES)}")
        if abs(d.fps - ck.fps) > 0.01 * ck.fps:
            raise AdaptInputError(
                f"{p}: recorded at {d.fps:g} fps, the checkpoint's windows are {n_w} frames at "
                f"{ck.fps:g} fps ({n_w / ck.fps:.1f} s): record or extract at {ck.fps:g} fps"
            )
        if d.n_frames < n_w:
            raise AdaptInputError(
                f"{p}: {d.n_frames} frames, shorter than the checkpoint's window of {n_w} frames "
                f"({n_w / ck.fps:.1f} s); clips of about 7 s are wanted"
            )
        acts = d.labels[d.labels >= 0]
        if acts.size == 0:
            if not _is_rest_clip(p, d.meta):
                raise AdaptInputError(
                    f"{p}: no labelled frame (every label is -1): label it (teleop extract --label "
                    f"{'|'.join(ACTION_CLASSES)}) or, for a clip of rest, name it idle*.npz"
                )
            if IDLE not in ck.classes:
                raise AdaptInputError(f"{p}: a rest clip, but the checkpoint has no idle class")
            per_class[IDLE] += 1
        else:
            for a in np.unique(acts):
                per_class[ACTION_CLASSES[int(a)]] += 1
        name = p.relative_to(data).with_suffix("").as_posix() if data.is_dir() else p.stem
        sessions.append(Session(name, d, session_kind(d)))
    ws = WindowSet(sessions, n_w, ck.classes, ck.preprocess, ck.onset_frames)
    counts = np.bincount(ws.labels, minlength=len(ck.classes))
    short = [
        f"{c} {int(counts[i])}"
        for i, c in enumerate(ck.classes)
        if c != IDLE and counts[i] < MIN_ACTION_WINDOWS
    ]
    if short:
        raise AdaptInputError(
            f"{data}: too few windows to fit the recognizer and its gate: {', '.join(short)} "
            f"(each action needs >= {MIN_ACTION_WINDOWS} windows of {n_w} frames, about one 3 s clip; "
            f"clips per class found: {dict(sorted(per_class.items())) or 'none'})"
        )
    return ClipSet(sessions, paths, dict(sorted(per_class.items())))


def _trainable(model: SSTGCN, tune: str) -> list[torch.nn.Parameter]:
    """The parameters `tune` names; every other one is frozen (requires_grad off)."""
    keep: list[torch.nn.Parameter] = []
    for name, p in model.named_parameters():
        on = tune == "all" or name.startswith("head.") or name == "time_logits"
        p.requires_grad_(on)
        if on:
            keep.append(p)
    return keep


@torch.no_grad()
def frame_features(model: SSTGCN, x: torch.Tensor) -> torch.Tensor:
    """Each frame's node-mean last-layer activations [B, N_w, C] (what the pool weighs), eval mode:
    with the GCN frozen, `--tune head` trains on these once-computed rows, hundreds of steps a second."""
    from services.recognizer.window_graph import window_norm

    model.eval()
    norm = window_norm(x.shape[-3])
    h = x
    for conv, bn in zip(model.convs, model.norms, strict=True):
        # aggregate first where it is cheaper (the same result; model.pooled_windows does the same)
        h = (
            conv.lin(norm.aggregate(h))
            if conv.in_channels < conv.out_channels
            else norm.aggregate(conv.lin(h))
        )
        h = h + conv.bias
        b, t, v, c = h.shape
        h = model.act(bn(h.reshape(-1, c))).reshape(b, t, v, c)
    return h.mean(dim=2)


def _accuracy(model: SSTGCN, ws: WindowSet, stride: int = 8) -> float:
    rows = np.arange(0, len(ws), stride)
    if not len(rows):
        return float("nan")
    return float((predict_windows(model, ws, rows).argmax(1) == ws.labels[rows]).mean())


def _fit_gate(ck: Checkpoint, sessions: list[Session], tpr: float, ridge: float) -> dict[str, Any]:
    """gate_fit.fit_gate's Mahalanobis gate with a stronger covariance shrinkage (`ridge`): fitted
    on a few clips of one operator, the default 1e-3 passed 0.2 % of the same operator's other
    sessions' action windows, 0.1 passed 40 % and no non-action window (docs/calibration.md)."""
    from services.recognizer.training.gate_fit import fit_gate

    try:
        gate = fit_gate(ck, sessions, tpr=tpr, stride=4, ridge=ridge)
    except ValueError as e:
        raise AdaptInputError(f"the gate cannot be refitted on these clips: {e}") from e
    log.info(
        "gate refitted: %s >= %.3f (passes %.0f %% of %d action windows, ridge %g)",
        gate.score_name,
        gate.threshold,
        100 * gate.tpr,
        gate.fitted_windows,
        ridge,
    )
    return gate.to_dict()


def _class_weights(labels: np.ndarray, n_classes: int) -> np.ndarray:
    """Sampling weights that balance the classes (a rest clip gives as many windows as an action
    clip, a short clip fewer)."""
    w = 1.0 / np.maximum(np.bincount(labels, minlength=n_classes), 1)[labels]
    return w / w.sum()


def _l2sp(params: list[torch.nn.Parameter], anchor: list[torch.Tensor]) -> torch.Tensor:
    return sum(((p - a) ** 2).sum() for p, a in zip(params, anchor, strict=True))  # type: ignore[return-value]


def _tune_all(
    model: SSTGCN,
    cfg: AdaptConfig,
    ws: WindowSet,
    base_ws: WindowSet | None,
    rng: np.random.Generator,
    budget_s: float,
) -> int:
    """Every weight, augmented windows, BatchNorm statistics held (few correlated windows)."""
    t0 = time.monotonic()
    params = _trainable(model, "all")
    anchor = [p.detach().clone() for p in params]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    weight = _class_weights(ws.labels, len(ws.classes))
    n_base = int(round(cfg.batch_size * cfg.base_share)) if base_ws is not None else 0
    model.train()
    for bn in model.norms:
        bn.eval()
    steps, loss_sum = 0, 0.0
    while steps < cfg.steps and time.monotonic() - t0 < budget_s:
        rows = rng.choice(len(ws), cfg.batch_size - n_base, p=weight)
        x = _features(ws, rows, cfg.augment, rng)
        y = ws.labels[rows]
        if base_ws is not None and n_base:
            br = rng.integers(0, len(base_ws), n_base)
            x = np.concatenate([x, _features(base_ws, br, (), rng)])
            y = np.concatenate([y, base_ws.labels[br]])
        logits = forward_windows(model, torch.from_numpy(x))
        loss = torch.nn.functional.cross_entropy(logits, torch.from_numpy(y.astype(np.int64)))
        loss = loss + cfg.l2sp * _l2sp(params, anchor)
        opt.zero_grad()
        loss.backward()
        opt.step()
        loss_sum += float(loss.detach())
        steps += 1
        if steps % 20 == 0:
            log.info("step %d: loss %.4f (%.0f s)", steps, loss_sum / 20, time.monotonic() - t0)
            loss_sum = 0.0
    if steps < cfg.steps:
        log.warning("time limit: %d of %d steps done", steps, cfg.steps)
    model.eval()
    return steps


def _frame_features_of(model: SSTGCN, ws: WindowSet, rows: np.ndarray, batch: int = 256) -> torch.Tensor:
    """The model's frame features of `ws`'s windows `rows`, `batch` windows at a time."""
    return torch.cat(
        [
            frame_features(model, torch.from_numpy(_features(ws, rows[i : i + batch])))
            for i in range(0, len(rows), batch)
        ]
    )


def _tune_head(
    model: SSTGCN,
    cfg: AdaptConfig,
    ws: WindowSet,
    base_ws: WindowSet | None,
    rng: np.random.Generator,
    budget_s: float,
) -> int:
    """The head and the frame weights on once-computed frame features (the GCN frozen)."""
    t0 = time.monotonic()
    feats, labels = _frame_features_of(model, ws, np.arange(len(ws))), ws.labels
    n_own = len(feats)
    if base_ws is not None and cfg.base_share > 0:
        n = min(len(base_ws), int(n_own * cfg.base_share / (1 - cfg.base_share)))
        br = rng.choice(len(base_ws), n, replace=False)
        if n:
            feats = torch.cat([feats, _frame_features_of(model, base_ws, br)])
        labels = np.concatenate([labels, base_ws.labels[br]])
    weight = _class_weights(labels, len(ws.classes))
    y_all = torch.from_numpy(labels.astype(np.int64))
    log.info("head: %d windows' frame features in %.0f s", len(feats), time.monotonic() - t0)
    params = _trainable(model, "head")
    anchor = [p.detach().clone() for p in params]
    opt = torch.optim.Adam(params, lr=cfg.lr * 10)
    steps = 0
    head_steps = cfg.steps * 10
    model.eval()
    while steps < head_steps and time.monotonic() - t0 < budget_s:
        r = torch.from_numpy(rng.choice(len(feats), 4 * cfg.batch_size, p=weight))
        pooled = torch.einsum("btc,t->bc", feats[r], torch.softmax(model.time_logits, 0))
        loss = torch.nn.functional.cross_entropy(
            model.dropout(pooled) @ model.head.weight.t() + model.head.bias, y_all[r]
        )
        loss = loss + cfg.l2sp * _l2sp(params, anchor)
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
    return steps


def adapt(cfg: AdaptConfig) -> dict[str, Any]:
    """Calibrate `cfg.checkpoint` on the clips of `cfg.data`; writes `cfg.out`/checkpoint.pt and
    adapt.json (atomically, at the end) and returns the report."""
    try:
        return _adapt(cfg)
    except KeyboardInterrupt:
        log.warning("interrupted: nothing written to %s", cfg.out)
        raise


def _adapt(cfg: AdaptConfig) -> dict[str, Any]:
    t0 = time.monotonic()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    base = load_checkpoint(cfg.checkpoint)
    ck = load_checkpoint(base.path)  # the copy that is tuned; `base` keeps the starting weights
    clips = load_clips(cfg.data, ck)
    ws = WindowSet(clips.sessions, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
    base_ws: WindowSet | None = None
    base_sessions: list[Session] = []
    if cfg.base_data is not None:
        base_sessions = load_sessions(cfg.base_data)
        base_ws = WindowSet(base_sessions, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
        if len(base_ws) == 0:
            raise AdaptInputError(f"{cfg.base_data}: no windows of {ck.window_size} frames")
    log.info(
        "%d clips (%s), %d windows; tuning %s of %s for at most %d steps / %.1f min",
        len(clips.sessions),
        ", ".join(f"{c} {n}" for c, n in clips.per_class.items()),
        len(ws),
        cfg.tune,
        base.path,
        cfg.steps,
        cfg.minutes,
    )
    model = ck.model
    before = _accuracy(model, ws)
    bn_kept = False
    if cfg.recalibrate:  # first: the GCN's statistics on this operator (AdaBN), then the weights
        saved = {k: v.clone() for k, v in model.state_dict().items()}
        recalibrate_batchnorm(model, ws, n_windows=BN_WINDOWS, seed=cfg.seed)
        after = _accuracy(model, ws)
        bn_kept = after >= before
        if not bn_kept:
            model.load_state_dict(saved)
        log.info(
            "BatchNorm statistics re-estimated on the clips: clip accuracy %.3f -> %.3f (%s)",
            before,
            after,
            "kept" if bn_kept else "reverted",
        )
    budget = cfg.minutes * 60 * 0.75 - (time.monotonic() - t0) if cfg.minutes > 0 else float("inf")
    steps = 0
    if cfg.tune == "head":
        steps = _tune_head(model, cfg, ws, base_ws, rng, budget)
    elif cfg.tune == "all":
        steps = _tune_all(model, cfg, ws, base_ws, rng, budget)
    for p in model.parameters():
        p.requires_grad_(True)
    model.eval()
    final = _accuracy(model, ws)
    some_base = base_sessions[:: max(1, len(base_sessions) // GATE_BASE_SESSIONS)]
    ck.gate = _fit_gate(ck, clips.sessions + some_base, cfg.tpr, cfg.gate_ridge)
    elapsed = time.monotonic() - t0
    info = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    report: dict[str, Any] = {
        "base": str(base.path),
        "clips": [str(p) for p in clips.paths],
        "clips_per_class": clips.per_class,
        "windows": len(ws),
        "steps": steps,
        "clip_accuracy": {"base": before, "final": final},
        "batchnorm_recalibrated": bn_kept,
        "gate": {k: ck.gate[k] for k in ("score_name", "threshold", "tpr", "fitted_windows")},
        "time_s": elapsed,
    }
    ck.train = {**base.train, "adapt": info}  # the base's settings (split, onset labels) stay readable
    ck.metrics = {**base.metrics, "adapt": report}
    path = save_checkpoint(cfg.out / "checkpoint.pt", ck)
    atomic_write_text(cfg.out / "adapt.json", json_out.dumps(report, indent=2))
    log.info(
        "adapted in %.0f s (%d steps): clip accuracy %.3f -> %.3f; written to %s",
        elapsed,
        steps,
        before,
        final,
        path,
    )
    report["checkpoint"] = str(path)
    return report
