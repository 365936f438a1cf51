"""Training of the S-ST-GCN with the paper's recipe (Section III.C), seeded and with early stopping.

AdamW (lr 1e-3, weight decay 1e-2), ReduceLROnPlateau on validation accuracy (factor 0.5,
patience 10), cross-entropy; or (`schedule="cosine"`, beyond the paper) a cosine decay of the
learning rate to zero over the epochs, which converges without relying on the validation figure
(noisy here: BatchNorm's running statistics lag the weights until the final recalibration).
Sessions are split 70/15/15 by session (stratified by kind). Because neighbouring windows differ by one frame out of N_w, an epoch visits one window in
`train_stride` of each session, from a fresh random offset each epoch, which keeps an epoch
cheap on a CPU while every window is still seen over the run. Validation uses every
`eval_stride`-th window (training accuracy every 4x that); the final test uses all of them. The
best-validation weights are kept, and written to the checkpoint whenever they improve.

    teleop train --data runs/data/train --out runs/train/w40 --window 40 --idle
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.recognizer.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from services.recognizer.model import SSTGCN, ModelConfig, forward_windows
from services.recognizer.pooling import DEFAULT_POOL
from services.recognizer.preprocess import PreprocessConfig
from services.recognizer.training import json_out
from services.recognizer.training.augment import augment_windows, tempo_copies
from services.recognizer.training.calibrate import recalibrate_batchnorm
from services.recognizer.training.dataset import (
    Session,
    WindowSet,
    class_names,
    load_sessions,
    split_sessions,
)
from services.recognizer.training.evaluate import (
    plot_confusion,
    predict_windows,
    scripted_metrics,
    window_metrics,
)
from services.recognizer.training.train_config import TrainConfig
from shared.files import atomic_write_text, save_figure
from shared.layout import FRAME_LAYOUT

#: What a new model is trained on (a fine-tune keeps its checkpoint's): velocity over 5 and over
#: 15 frames at 10x, and every node relative to the object. Measured against the older features
#: (`PreprocessConfig()`) and without the 15-frame velocity in docs/model.md, *Feature scale*.
TRAIN_PREPROCESS = PreprocessConfig(
    velocity_lag=5, slow_velocity_lag=15, velocity_gain=10.0, object_relative=True
)

log = logging.getLogger(__name__)

#: What a finished run writes beside its checkpoint, and a new run into the same --out replaces.
RUN_OUTPUTS = ("metrics.json", "confusion.png", "curves.png")


@dataclass
class _RunState:
    """How far a run got, for the line an interrupt logs (the CLI itself exits 130 silently)."""

    checkpoint: Path
    data: Path
    epochs_done: int = 0
    saved_epoch: int = 0  # the epoch whose weights the checkpoint file holds (0: none of this run's)
    stage: str = "epochs"  # epochs | finishing (recalibrate, test) | writing (final outputs)

    def interrupted(self) -> str:
        ck = self.checkpoint
        if self.stage == "writing":
            return (
                f"interrupted while writing the outputs: {ck} is the finished model; "
                "metrics.json or the plots may be missing"
            )
        where = f"after epoch {self.epochs_done}" if self.epochs_done else "during epoch 1"
        if not self.saved_epoch:
            earlier = f" ({ck} is an earlier run's)" if ck.is_file() else ""
            return f"interrupted {where}: no checkpoint written by this run{earlier}"
        if self.stage == "finishing":
            return (
                f"interrupted while finishing the run ({where}): {ck} holds the best epoch "
                f"({self.saved_epoch}), not yet recalibrated or tested; "
                f"`teleop calibrate --checkpoint {ck} --data {self.data}` finishes it"
            )
        return f"interrupted {where}: {ck} holds the best epoch so far ({self.saved_epoch})"


def _remove_earlier_outputs(out: Path) -> None:
    """Delete a previous run's metrics.json and plots from `out` as this run starts, so the folder
    never pairs this run's checkpoint with another run's figures (an interrupted run into a finished
    run's folder left the new checkpoint beside the old run's metrics). The checkpoint itself is
    left: it may be this run's --init, and the first epoch replaces it."""
    removed = []
    for name in RUN_OUTPUTS:
        path = out / name
        if path.is_file():
            path.unlink()
            removed.append(name)
    if removed:
        log.info("removed the earlier run's %s from %s (this run writes its own)", ", ".join(removed), out)


def _train_info(cfg: TrainConfig) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}


def _checkpoint(
    model: SSTGCN,
    cfg: TrainConfig,
    classes: list[str],
    pre: PreprocessConfig,
    train_sessions: list[Session],
    metrics: dict[str, Any],
) -> Checkpoint:
    """What this run writes, mid-run (best so far) or at the end: always with its settings."""
    fps = sessions_fps(train_sessions)
    return Checkpoint(
        model, FRAME_LAYOUT, cfg.window, classes, pre, fps=fps, metrics=metrics, train=_train_info(cfg)
    )


def _strided(ws: WindowSet, stride: int, rng: np.random.Generator | None) -> np.ndarray:
    """Rows whose start is congruent to a per-session offset modulo `stride`."""
    if stride <= 1:
        return np.arange(len(ws))
    offsets = (
        rng.integers(0, stride, len(ws.sessions)) if rng is not None else np.zeros(len(ws.sessions), int)
    )
    return np.nonzero(ws.index[:, 1] % stride == offsets[ws.index[:, 0]])[0]


def _accuracy(model: SSTGCN, ws: WindowSet, rows: np.ndarray) -> float:
    if len(rows) == 0:
        return float("nan")
    p = predict_windows(model, ws, rows).argmax(1)
    return float((p == ws.labels[rows]).mean())


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Train, test and write checkpoint, metrics.json and plots under `cfg.out`; returns the metrics."""
    from tqdm import tqdm

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    cfg.out.mkdir(parents=True, exist_ok=True)
    try:
        sessions = load_sessions(cfg.data)
    except KeyboardInterrupt:
        log.warning("interrupted while loading %s: nothing written", cfg.data)
        raise
    return train_on_sessions(cfg, sessions, rng, tqdm)


def split_and_augment(
    cfg: TrainConfig, sessions: list[Session]
) -> tuple[list[Session], list[Session], list[Session]]:
    """The session split, plus the tempo copies of the training sessions (train and calibrate)."""
    tr_s, va_s, te_s = split_sessions(sessions, cfg.split, cfg.seed)
    if cfg.tempo_augment is not None:
        # Training sessions only, after the split: no resampled copy of a held-out session leaks in.
        # Scripted sessions too: copying only the single-action and idle clips was measured worse
        # on both the slower-operator row (89.3 vs 94.2 %) and random scripts (docs/model.md).
        lo, hi = cfg.tempo_augment
        copies = tempo_copies(tr_s, lo, hi, np.random.default_rng([cfg.seed, 7]))
        log.info(
            "tempo augmentation: one copy of each of the %d training sessions at %.2f-%.2fx",
            len(copies),
            lo,
            hi,
        )
        tr_s = tr_s + copies
    return tr_s, va_s, te_s


def train_on_sessions(
    cfg: TrainConfig, sessions: list[Session], rng: np.random.Generator, tqdm: Any = None
) -> dict[str, Any]:
    """Train on `sessions`; on Ctrl-C, log what the output folder holds and re-raise."""
    state = _RunState(cfg.out / cfg.checkpoint_name, cfg.data)
    try:
        return _train_on_sessions(cfg, sessions, rng, tqdm, state)
    except KeyboardInterrupt:
        log.warning("%s", state.interrupted())
        raise


def _train_on_sessions(
    cfg: TrainConfig, sessions: list[Session], rng: np.random.Generator, tqdm: Any, state: _RunState
) -> dict[str, Any]:
    if tqdm is None:
        from tqdm import tqdm
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    # Seeded here, not only in train(): ablate and other callers come straight in (their weight
    # init and dropout were unseeded). Before load_checkpoint, which draws from torch's generator
    # too, so teleop train's stream (seeded just before this call) is the same as it always was.
    torch.manual_seed(cfg.seed)
    start = load_checkpoint(cfg.init) if cfg.init is not None else None
    if cfg.pool is None:  # a fine-tune keeps its checkpoint's pool unless told otherwise
        cfg = replace(cfg, pool=start.model.cfg.pool if start is not None else DEFAULT_POOL)
    classes = class_names(cfg.idle)
    pre = start.preprocess if start is not None else TRAIN_PREPROCESS
    tr_s, va_s, te_s = split_and_augment(cfg, sessions)
    tr, va, te = (WindowSet(s, cfg.window, classes, pre, cfg.onset_frames) for s in (tr_s, va_s, te_s))
    log.info(
        "sessions train/valid/test %d/%d/%d, windows %d/%d/%d (N_w=%d, classes %s)",
        len(tr_s),
        len(va_s),
        len(te_s),
        len(tr),
        len(va),
        len(te),
        cfg.window,
        classes,
    )
    if len(tr) == 0 or len(va) == 0:
        raise ValueError(f"{cfg.data}: no training/validation windows of {cfg.window} frames")
    model = SSTGCN(
        ModelConfig(
            in_channels=pre.n_features,
            n_classes=len(classes),
            pool=cfg.pool,
            window=cfg.window if cfg.pool == "position" else 0,
        )
    )
    if start is not None:
        if start.window_size != cfg.window or start.classes != classes or start.preprocess != pre:
            raise ValueError(f"{cfg.init}: window, classes or preprocessing differ from this run's")
        was = start.model.cfg.pool
        if was == "position" and cfg.pool == "mean":
            raise ValueError(f"{cfg.init}: a position-pool model cannot be fine-tuned into --pool mean")
        missing, unexpected = model.load_state_dict(start.model.state_dict(), strict=False)
        if unexpected or set(missing) - {"time_logits"}:
            raise ValueError(
                f"{cfg.init}: its weights do not fit this model (missing {missing}, extra {unexpected})"
            )
        changed = " (was a mean pool: frame weights start uniform)" if was != cfg.pool else ""
        log.info("starting from the weights of %s%s", cfg.init, changed)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.schedule == "cosine":
        sched: Any = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, cfg.epochs))
    elif cfg.schedule == "plateau":
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, mode="max", factor=cfg.lr_factor, patience=cfg.lr_patience
        )
    else:
        raise ValueError(f"unknown learning-rate schedule {cfg.schedule!r} (plateau | cosine)")
    val_rows = _strided(va, cfg.eval_stride, None)
    history: list[dict[str, float]] = []
    best = (-1.0, 0)
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    t0 = time.monotonic()
    stop_reason = "epochs done"
    _remove_earlier_outputs(cfg.out)  # after every check that could refuse the run
    for epoch in range(1, cfg.epochs + 1):
        model.train()
        rows = _strided(tr, cfg.train_stride, rng)
        loss_sum = correct = seen = 0.0
        perm = rng.permutation(rows)
        with tqdm(  # closed on Ctrl-C too, so the interrupt's log line starts on a line of its own
            total=len(rows),
            desc=f"epoch {epoch}/{cfg.epochs}",
            unit="win",
            leave=False,
            disable=not cfg.progress,
        ) as bar:
            for i in range(0, len(perm), cfg.batch_size):
                r = perm[i : i + cfg.batch_size]
                x = torch.from_numpy(_features(tr, r, cfg.augment, rng))
                y = torch.from_numpy(tr.labels[r].astype(np.int64))
                logits = forward_windows(model, x)
                loss = torch.nn.functional.cross_entropy(logits, y)
                opt.zero_grad()
                loss.backward()
                opt.step()
                loss_sum += float(loss.detach()) * len(r)
                correct += float((logits.argmax(1) == y).sum())
                seen += len(r)
                bar.update(len(r))
                bar.set_postfix(loss=f"{loss_sum / seen:.3f}", acc=f"{correct / seen:.3f}")
        val_acc = _accuracy(model, va, val_rows)
        if cfg.schedule == "plateau":
            sched.step(val_acc)
        else:
            sched.step()
        lr = opt.param_groups[0]["lr"]
        history.append(
            {
                "epoch": epoch,
                "loss": loss_sum / seen,
                "train_acc": correct / seen,
                "val_acc": val_acc,
                "lr": lr,
                "time_s": time.monotonic() - t0,
            }
        )
        state.epochs_done = epoch
        log.info(
            "epoch %d: loss %.4f train %.3f valid %.3f lr %.1e (%.0f s)",
            epoch,
            loss_sum / seen,
            correct / seen,
            val_acc,
            lr,
            time.monotonic() - t0,
        )
        if val_acc > best[0]:
            best = (val_acc, epoch)
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
            # keep the best weights on disk as training goes, so a stopped run still leaves a model
            progress = {"best_epoch": epoch, "valid_accuracy": val_acc, "history": history}
            save_checkpoint(
                cfg.out / cfg.checkpoint_name, _checkpoint(model, cfg, classes, pre, tr_s, progress)
            )
            state.saved_epoch = epoch  # only once written: an interrupted write kept the previous one
        elif epoch - best[1] >= cfg.early_stop:
            stop_reason = f"early stop: no validation gain for {cfg.early_stop} epochs"
            break
        if cfg.max_minutes and time.monotonic() - t0 > cfg.max_minutes * 60:
            stop_reason = f"time limit {cfg.max_minutes} min"
            break
    state.stage = "finishing"
    model.load_state_dict(best_state)
    model.eval()
    log.info("%s; best validation %.3f at epoch %d", stop_reason, best[0], best[1])
    calibration = calibrate_best(model, tr, va, val_rows, cfg.seed)
    metrics = _final_metrics(model, cfg, classes, pre, tr, va, te, te_s)
    metrics.update(
        {
            "history": history,
            "best_epoch": best[1],
            "stop_reason": stop_reason,
            "batchnorm": calibration,
            "train_time_s": time.monotonic() - t0,
            "n_sessions": {"train": len(tr_s), "valid": len(va_s), "test": len(te_s)},
            "n_windows": {"train": len(tr), "valid": len(va), "test": len(te)},
        }
    )
    kept = {k: v for k, v in metrics.items() if k != "history"}
    final = _checkpoint(model, cfg, classes, pre, tr_s, kept)
    final.gate = _fitted_gate(final, tr_s)
    save_checkpoint(cfg.out / cfg.checkpoint_name, final)
    state.stage = "writing"
    atomic_write_text(cfg.out / "metrics.json", json_out.dumps(metrics, indent=2))
    if cfg.plots:
        plot_confusion(
            metrics["test"]["confusion"],
            classes,
            str(cfg.out / "confusion.png"),
            f"S-ST-GCN N_w={cfg.window}: test windows (acc {metrics['test']['accuracy']:.3f})",
        )
        plot_curves(history, cfg.out / "curves.png", cfg.window)
    return metrics


def calibrate_best(
    model: SSTGCN, tr: WindowSet, va: WindowSet, val_rows: np.ndarray, seed: int
) -> dict[str, Any]:
    """Recalibrate BatchNorm (see `calibrate`); keep the statistics that score better on validation."""
    before = _accuracy(model, va, val_rows)
    saved = {k: v.clone() for k, v in model.state_dict().items()}
    n = recalibrate_batchnorm(model, tr, seed=seed)
    after = _accuracy(model, va, val_rows)
    kept = after >= before
    if not kept:
        model.load_state_dict(saved)
    log.info(
        "BatchNorm recalibration on %d training windows: validation %.3f -> %.3f (%s)",
        n,
        before,
        after,
        "kept" if kept else "reverted",
    )
    return {"recalibrated": kept, "valid_before": before, "valid_after": after, "windows": n}


def _fitted_gate(ck: Checkpoint, sessions: list[Session]) -> dict[str, Any]:
    """The unfamiliar-motion gate fitted on the run's training windows ({} when too few)."""
    from services.recognizer.training.gate_fit import fit_gate

    try:
        gate = fit_gate(ck, sessions)
    except ValueError as exc:
        log.warning("no unfamiliar-motion gate fitted: %s", exc)
        return {}
    log.info(
        "unfamiliar-motion gate: %s >= %.3f (passes %.0f %% of %d action windows)",
        gate.score_name,
        gate.threshold,
        100 * gate.tpr,
        gate.fitted_windows,
    )
    return gate.to_dict()


def sessions_fps(sessions: list[Session]) -> float:
    return float(sessions[0].data.fps) if sessions else 20.0


def _features(
    ws: WindowSet, rows: np.ndarray, augments: tuple[str, ...] = (), rng: np.random.Generator | None = None
) -> np.ndarray:
    """Model input of some windows; with `augments`, each window transformed first (training only)."""
    from services.recognizer.preprocess import preprocess_windows

    raw = ws.raw(rows)
    if augments:
        labels = [ws.classes[int(y)] for y in ws.labels[rows]] if "free_offset" in augments else None
        raw = augment_windows(
            raw, tuple(augments), rng if rng is not None else np.random.default_rng(), labels=labels
        )
    return preprocess_windows(raw, ws.cfg).x


def _final_metrics(
    model: SSTGCN,
    cfg: TrainConfig,
    classes: list[str],
    pre: PreprocessConfig,
    tr: WindowSet,
    va: WindowSet,
    te: WindowSet,
    te_s: list[Session],
) -> dict[str, Any]:
    out: dict[str, Any] = {"window": cfg.window, "classes": classes}
    # train and validation accuracy on a subsample of windows (neighbours are near-duplicates); test on all
    out["train_accuracy"] = _accuracy(model, tr, _strided(tr, 4 * cfg.eval_stride, None))
    out["valid_accuracy"] = _accuracy(model, va, _strided(va, cfg.eval_stride, None))
    test_pred = predict_windows(model, te).argmax(1) if len(te) else np.zeros(0, int)
    out["test"] = window_metrics(te.labels, test_pred, classes)
    out["n_s"] = len(tr) + len(va) + len(te)
    scripted = [s for s in te_s if s.is_scripted]
    if scripted:
        out["scripted"] = scripted_metrics(model, scripted, cfg.window, classes, pre)
    return out


def plot_curves(history: list[dict[str, float]], path: Path, window: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.2))
    a1.plot(ep, [h["loss"] for h in history], label="train loss")
    a1.set_xlabel("epoch")
    a1.set_ylabel("cross-entropy")
    a1.legend()
    a2.plot(ep, [h["train_acc"] for h in history], label="train")
    a2.plot(ep, [h["val_acc"] for h in history], label="valid")
    a2.set_xlabel("epoch")
    a2.set_ylabel("window accuracy")
    a2.legend()
    fig.suptitle(f"S-ST-GCN training, N_w={window}", fontsize=9)
    fig.tight_layout()
    try:  # a PNG cut short by Ctrl-C under the real name would pass for this run's curves
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)


def _recorded_history(path: Path) -> list:
    """The epoch history a run wrote next to its checkpoint (the checkpoint itself leaves it out):
    calibrating a finished run in place overwrote its metrics.json with an empty history."""
    try:
        history = json.loads(path.read_text()).get("history", [])
    except (OSError, ValueError, AttributeError):
        return []
    return history if isinstance(history, list) else []


def finish_checkpoint(checkpoint: Path, data: Path, out: Path) -> dict[str, Any]:
    """Recalibrate an already trained checkpoint and write the same outputs as `train` (teleop calibrate).

    Uses the checkpoint's own training settings (split fractions and seed, tempo augmentation,
    window, strides) so the split is the one it was trained on; the recorded history is kept.
    """
    ck = load_checkpoint(checkpoint)
    info = ck.train or {}
    defaults = TrainConfig(data=data, out=out)
    tempo = info.get("tempo_augment")
    cfg = TrainConfig(
        data=data,
        out=out,
        window=ck.window_size,
        idle="idle" in ck.classes,
        seed=int(info.get("seed", 0)),
        eval_stride=int(info.get("eval_stride", 4)),
        onset_frames=ck.onset_frames,
        pool=ck.model.cfg.pool,
        split=tuple(float(f) for f in info.get("split", defaults.split)),  # type: ignore[arg-type]
        tempo_augment=None if tempo is None else (float(tempo[0]), float(tempo[1])),
    )
    torch.set_num_threads(cfg.threads)
    sessions = load_sessions(data)
    tr_s, va_s, te_s = split_and_augment(cfg, sessions)
    tr, va, te = (
        WindowSet(s, cfg.window, ck.classes, ck.preprocess, ck.onset_frames) for s in (tr_s, va_s, te_s)
    )
    val_rows = _strided(va, cfg.eval_stride, None)
    calibration = calibrate_best(ck.model, tr, va, val_rows, cfg.seed)
    metrics = _final_metrics(ck.model, cfg, ck.classes, ck.preprocess, tr, va, te, te_s)
    old = ck.metrics or {}
    history = old.get("history") or _recorded_history(Path(checkpoint).parent / "metrics.json")
    metrics.update(
        {
            "history": history,
            "best_epoch": old.get("best_epoch"),
            "stop_reason": old.get("stop_reason") or "training stopped by hand; its best checkpoint kept",
            "batchnorm": calibration,
            "train_time_s": old.get("train_time_s", float("nan")),
            "n_sessions": {"train": len(tr_s), "valid": len(va_s), "test": len(te_s)},
            "n_windows": {"train": len(tr), "valid": len(va), "test": len(te)},
        }
    )
    out.mkdir(parents=True, exist_ok=True)
    train_info = ck.train or {
        **_train_info(cfg),
        "note": "settings of `teleop calibrate`; the checkpoint came from a run stopped by hand",
    }
    keep = {k: v for k, v in metrics.items() if k != "history"}
    save_checkpoint(
        out / "checkpoint.pt",
        Checkpoint(
            ck.model,
            ck.layout,
            ck.window_size,
            ck.classes,
            ck.preprocess,
            fps=ck.fps,
            metrics=keep,
            train=train_info,
            gate=ck.gate,  # a recalibration keeps the fitted gate (`teleop gate` refits it)
        ),
    )
    atomic_write_text(out / "metrics.json", json_out.dumps(metrics, indent=2))
    plot_confusion(
        metrics["test"]["confusion"],
        ck.classes,
        str(out / "confusion.png"),
        f"S-ST-GCN N_w={ck.window_size}: test windows (acc {metrics['test']['accuracy']:.3f})",
    )
    if history:
        plot_curves(history, out / "curves.png", ck.window_size)
    return metrics
