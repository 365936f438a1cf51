"""Recognizer lab commands of `teleop`: train, calibrate, eval, ablate, robustness (model side), plus perception's.

    teleop train --data runs/data/train --out runs/train/w40
    teleop calibrate --checkpoint runs/train/w40/checkpoint.pt --data runs/data/train
    teleop eval --data runs/data/test --json
    teleop ablate --data runs/data/train --windows 1,2,5,10,20,40,60,80,150
    teleop robustness --data runs/data/test

Heavy imports (torch, PyG) happen inside the handlers so `teleop --help` stays fast.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path

from services.recognizer.pooling import DEFAULT_POOL, POOLS
from services.recognizer.training import json_out
from services.recognizer.training.train_config import TrainConfig
from shared.argtypes import positive_int

log = logging.getLogger(__name__)


def _user_errors() -> tuple[type[Exception], ...]:
    """Errors that mean bad input (a file or key named in the message), reported without a traceback."""
    from services.recognizer.checkpoint import CheckpointError
    from shared.sessions import SessionFileError

    return (CheckpointError, SessionFileError, FileNotFoundError, ValueError)


def _guarded(handler: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except _user_errors() as exc:
            print(f"teleop {args.command}: {exc}", file=sys.stderr)
            return 2

    return run


def _tempo_range(text: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH (two numbers), got {text!r}") from None
    if not 0 < low <= high < math.inf:  # inf passed and crashed in rng.uniform (OverflowError)
        raise argparse.ArgumentTypeError(f"need 0 < LOW <= HIGH, both finite, got {text!r}")
    return low, high


def _train(args: argparse.Namespace) -> int:
    from services.recognizer.training.report import print_train_summary
    from services.recognizer.training.train import train

    cfg = TrainConfig(
        data=args.data,
        out=args.out,
        window=args.window,
        idle=args.idle,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        weight_decay=args.weight_decay,
        early_stop=args.early_stop,
        seed=args.seed,
        train_stride=args.train_stride,
        eval_stride=args.eval_stride,
        max_minutes=args.max_minutes,
        threads=args.threads,
        init=args.init,
        onset_frames=args.onset_frames,
        schedule=args.schedule,
        tempo_augment=args.tempo_augment,
        augment=args.augment,
        pool=args.pool,
    )
    metrics = train(cfg)
    print_train_summary(metrics, cfg.out)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from services.recognizer.training.report import print_train_summary
    from services.recognizer.training.train import finish_checkpoint

    out = args.out or args.checkpoint.parent
    metrics = finish_checkpoint(args.checkpoint, args.data, out)
    print_train_summary(metrics, out)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from services.recognizer.training.evaluate import evaluate_checkpoint
    from services.recognizer.training.report import print_eval

    result = evaluate_checkpoint(args.checkpoint, args.data, threads=args.threads, stride=args.stride)
    if args.json:
        sys.stdout.write(json_out.dumps(result) + "\n")
    else:
        print_eval(result)
    return 0


def _gate(args: argparse.Namespace) -> int:
    from services.recognizer.training.gate_fit import fit_and_save

    path, gate = fit_and_save(args.checkpoint, args.data, args.out, args.tpr, args.score)
    print(
        f"gate: {gate.score_name} >= {gate.threshold:.4f}, passing {100 * gate.tpr:.0f} % of "
        f"{gate.fitted_windows} recognised action windows; written to {path}"
    )
    return 0


def _augments(text: str) -> tuple[str, ...]:
    """argparse type: comma-separated window augmentations (training/augment.py)."""
    from services.recognizer.training.augment import parse_augments

    try:
        return parse_augments(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _window_list(text: str) -> list[int]:
    """argparse type: comma-separated window sizes, each >= 1, at least one."""
    sizes = [positive_int(w.strip()) for w in text.split(",") if w.strip()]
    if not sizes:
        raise argparse.ArgumentTypeError("needs at least one window size, e.g. 1,2,5,10,20,40")
    return sizes


def _ablate(args: argparse.Namespace) -> int:
    from services.recognizer.training.ablate import run_ablation

    run_ablation(
        args.data,
        args.out,
        args.windows,
        epochs=args.epochs,
        idle=args.idle,
        seed=args.seed,
        train_stride=args.train_stride,
        max_minutes=args.max_minutes,
    )
    return 0


def _robustness(args: argparse.Namespace) -> int:
    from services.recognizer.training.robustness import run_robustness

    run_robustness(args.checkpoint, args.data, args.out, seed=args.seed, stride=args.stride)
    return 0


# the flags' defaults are the library's: one place for them
_TRAIN = TrainConfig(data=Path(), out=Path())


def _add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--epochs", type=positive_int, default=_TRAIN.epochs, help="maximum epochs (default %(default)s)"
    )
    p.add_argument(
        "--batch-size",
        type=positive_int,
        default=_TRAIN.batch_size,
        help="windows per batch (default %(default)s)",
    )
    p.add_argument("--lr", type=float, default=_TRAIN.lr, help="AdamW learning rate (paper: 1e-3)")
    p.add_argument(
        "--weight-decay", type=float, default=_TRAIN.weight_decay, help="AdamW weight decay (paper: 1e-2)"
    )
    p.add_argument(
        "--early-stop",
        type=int,
        default=_TRAIN.early_stop,
        help="stop after this many epochs without validation gain (default %(default)s)",
    )
    p.add_argument("--seed", type=int, default=_TRAIN.seed, help="seed of split, init and sampling")
    p.add_argument(
        "--train-stride",
        type=positive_int,
        default=_TRAIN.train_stride,
        help="an epoch visits one window in this many per session (default %(default)s)",
    )
    p.add_argument(
        "--eval-stride",
        type=positive_int,
        default=_TRAIN.eval_stride,
        help="validation uses every k-th window (default %(default)s)",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=_TRAIN.max_minutes,
        help="stop training after this many minutes (0 = none)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=_TRAIN.threads,
        help="torch threads (default %(default)s: the machine is shared)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train the S-ST-GCN on keypoint sessions",
        description="Train with the paper's recipe (AdamW, ReduceLROnPlateau, cross-entropy).",
    )
    p.add_argument("--data", type=Path, required=True, help="directory of .npz sessions")
    p.add_argument(
        "--out", type=Path, required=True, help="output directory (checkpoint, metrics.json, PNGs)"
    )
    p.add_argument(
        "--window", type=positive_int, default=_TRAIN.window, help="N_w, frames per window (paper: 40)"
    )
    p.add_argument(
        "--idle",
        action=argparse.BooleanOptionalAction,
        default=_TRAIN.idle,
        help="add the idle output (5 classes); --no-idle = the paper's 4 classes",
    )
    p.add_argument("--init", type=Path, default=None, help="start from this checkpoint's weights (fine-tune)")
    p.add_argument(
        "--onset-frames",
        type=int,
        default=_TRAIN.onset_frames,
        help="label a window with the action it ends in once that action fills this many of its "
        "frames (default %(default)s, 0.3 s at 20 fps; 0 = the paper's majority label)",
    )
    p.add_argument(
        "--tempo-augment",
        type=_tempo_range,
        default=None,
        metavar="LOW,HIGH",
        help="add one copy of each training session resampled to a tempo drawn from [LOW, HIGH] "
        "(e.g. 0.6,1.0: slower operators than the synthetic ones; default off)",
    )
    p.add_argument(
        "--augment",
        type=_augments,
        default=_TRAIN.augment,
        metavar="NAMES",
        help="window augmentations drawn for every training batch, comma-separated: rotate, scale, "
        "shear, dropout, or all (docs/model.md says what each measured; default none)",
    )
    p.add_argument(
        "--schedule",
        choices=["plateau", "cosine"],
        default=_TRAIN.schedule,
        help="learning rate: plateau = the paper's ReduceLROnPlateau; cosine = decay to 0 over --epochs",
    )
    p.add_argument(
        "--pool",
        choices=POOLS,
        default=_TRAIN.pool,
        help="how the window's frames are pooled: mean (the paper's) or position (a learned weight "
        "per frame position, so the newest frames can count more; docs/model.md) (default: the --init "
        f"checkpoint's, else {DEFAULT_POOL})",
    )
    _add_train_args(p)
    p.set_defaults(func=_guarded(_train))

    p = sub.add_parser(
        "calibrate",
        help="recalibrate a checkpoint's BatchNorm and recompute its metrics",
        description="Re-estimate BatchNorm statistics with dropout off on the checkpoint's training split "
        "(what `teleop train` does at its end), then test as `teleop train` does.",
    )
    p.add_argument("--checkpoint", type=Path, required=True, help="checkpoint written by teleop train")
    p.add_argument("--data", type=Path, required=True, help="the directory of sessions it was trained on")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: the checkpoint's)")
    p.set_defaults(func=_guarded(_calibrate))

    p = sub.add_parser(
        "eval",
        help="evaluate a checkpoint on keypoint sessions",
        description="Window accuracy, per class, confusion; frame metrics on scripted sessions.",
    )
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--data", type=Path, required=True, help="directory of .npz sessions, or one file")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument(
        "--stride", type=positive_int, default=1, help="evaluate every k-th window (default 1 = all)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch's default)")
    p.set_defaults(func=_guarded(_eval))

    p = sub.add_parser(
        "gate",
        help="fit a checkpoint's unfamiliar-motion gate",
        description="Fit the familiarity threshold (Mahalanobis distance of the pooled features "
        "by default) that passes --tpr of the checkpoint's correctly "
        "recognised action windows of --data (the data it was trained on), and write the "
        "checkpoint with it. The recognizer then never counts a window below it toward an action.",
    )
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--data", type=Path, required=True, help="directory of .npz sessions it was trained on")
    p.add_argument("--out", type=Path, default=None, help="where to write it (default: in place)")
    p.add_argument(
        "--tpr",
        type=float,
        default=0.95,
        help="share of familiar action windows the threshold must pass (default 0.95)",
    )
    p.add_argument(
        "--score",
        choices=["mahalanobis", "energy", "msp"],
        default="mahalanobis",
        help="familiarity score (default mahalanobis; docs/model.md compares them)",
    )
    p.set_defaults(func=_guarded(_gate))

    p = sub.add_parser(
        "ablate",
        help="window-size ablation (paper Table I)",
        description="Train and test one model per window size; writes markdown, JSON and a plot.",
    )
    p.add_argument("--data", type=Path, required=True, help="directory of .npz sessions")
    p.add_argument("--out", type=Path, default=Path("runs/ablate"), help="output directory")
    p.add_argument(
        "--windows",
        type=_window_list,
        default=[1, 2, 5, 10, 20, 40, 60, 80, 150],
        help="comma-separated window sizes (default 1,2,5,10,20,40,60,80,150)",
    )
    p.add_argument(
        "--epochs", type=positive_int, default=15, help="maximum epochs per window size (default 15)"
    )
    p.add_argument(
        "--idle",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="5 classes with idle (default: the paper's 4)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed")
    p.add_argument(
        "--train-stride", type=positive_int, default=8, help="an epoch visits one window in this many"
    )
    p.add_argument("--max-minutes", type=float, default=0.0, help="time limit per window size (0 = none)")
    p.set_defaults(func=_guarded(_ablate))

    p = sub.add_parser(
        "robustness",
        help="accuracy under perturbations (paper Table II layout)",
        description="Camera shift, operator scale, landmark and object dropouts, slower/faster operator.",
    )
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--data", type=Path, required=True, help="directory of .npz single-action sessions")
    p.add_argument("--out", type=Path, default=Path("runs/robustness"), help="output directory")
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbations")
    p.add_argument("--stride", type=positive_int, default=4, help="evaluate every k-th window (default 4)")
    p.set_defaults(func=_guarded(_robustness))

    # perception commands
    try:
        from services.recognizer.perception.training import cli as perception_cli
    except ModuleNotFoundError as exc:
        if not (exc.name or "").startswith("services.recognizer.perception"):
            raise
    else:
        perception_cli.register(sub)
