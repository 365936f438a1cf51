"""Recognizer lab commands of `teleop`: train, calibrate, eval, adapt, ablate, robustness (model side), plus perception's.

    teleop train --data runs/data/train --out runs/train/w40
    teleop calibrate --checkpoint runs/train/w40/checkpoint.pt --data runs/data/train
    teleop eval --data runs/data/test --json
    teleop adapt --data runs/data/me --out runs/adapt/me
    teleop ablate --data runs/data/train --windows 1,2,5,10,20,40,60,80,150
    teleop robustness --data runs/data/test

Heavy imports (torch, PyG) happen inside the handlers so `teleop --help` stays fast.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable

from services.recognizer.training import json_out
from services.recognizer.training.adapt_settings import AdaptSettings
from services.recognizer.training.settings import (
    AblateSettings,
    CalibrateSettings,
    EvalSettings,
    GateSettings,
    RecognizerTrainSettings,
    RobustnessSettings,
)
from shared.settings import add_settings_command, load_settings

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
        except _user_errors() as exc:  # SettingsError is a ValueError too: the same exit 2
            print(f"teleop {args.command}: {exc}", file=sys.stderr)
            return 2

    return run


def _train(args: argparse.Namespace) -> int:
    cfg = load_settings(RecognizerTrainSettings, args).train_config()
    from services.recognizer.training.report import print_train_summary
    from services.recognizer.training.train import train

    metrics = train(cfg)
    print_train_summary(metrics, cfg.out)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    s = load_settings(CalibrateSettings, args)
    from services.recognizer.training.report import print_train_summary
    from services.recognizer.training.train import finish_checkpoint

    out = s.out or s.checkpoint.parent
    metrics = finish_checkpoint(s.checkpoint, s.data, out)
    print_train_summary(metrics, out)
    return 0


def _eval(args: argparse.Namespace) -> int:
    s = load_settings(EvalSettings, args)
    from services.recognizer.training.evaluate import evaluate_checkpoint
    from services.recognizer.training.report import print_eval

    result = evaluate_checkpoint(s.checkpoint, s.data, threads=s.threads, stride=s.stride)
    if s.json:
        sys.stdout.write(json_out.dumps(result) + "\n")
    else:
        print_eval(result)
    return 0


def _gate(args: argparse.Namespace) -> int:
    s = load_settings(GateSettings, args)
    from services.recognizer.training.gate_fit import fit_and_save

    path, gate = fit_and_save(s.checkpoint, s.data, s.out, s.tpr, s.score, s.ridge)
    print(
        f"gate: {gate.score_name} >= {gate.threshold:.4f}, passing {100 * gate.tpr:.0f} % of "
        f"{gate.fitted_windows} recognised action windows; written to {path}"
    )
    return 0


def _adapt(args: argparse.Namespace) -> int:
    s = load_settings(AdaptSettings, args)
    from services.recognizer.training.adapt import AdaptConfig, adapt

    rep = adapt(AdaptConfig(**s.model_dump()))  # the fields are AdaptConfig's
    acc = rep["clip_accuracy"]
    print(
        f"adapted on {sum(rep['clips_per_class'].values())} clips in {rep['time_s']:.0f} s: clip windows "
        f"{100 * acc['base']:.1f} % -> {100 * acc['final']:.1f} %; written to {rep['checkpoint']}\n"
        f"run it: teleop recognizer --checkpoint {rep['checkpoint']}"
    )
    return 0


def _ablate(args: argparse.Namespace) -> int:
    s = load_settings(AblateSettings, args)
    from services.recognizer.training.ablate import run_ablation

    run_ablation(**s.model_dump())  # the fields are run_ablation's arguments
    return 0


def _robustness(args: argparse.Namespace) -> int:
    s = load_settings(RobustnessSettings, args)
    from services.recognizer.training.robustness import run_robustness

    run_robustness(s.checkpoint, s.data, s.out, seed=s.seed, stride=s.stride)
    return 0


#: (command, --help line, description, settings model, handler), in --help order.
_COMMANDS = (
    ("train", "train the S-ST-GCN on keypoint sessions", RecognizerTrainSettings, _train),
    (
        "calibrate",
        "recalibrate a checkpoint's BatchNorm and recompute its metrics",
        CalibrateSettings,
        _calibrate,
    ),
    ("eval", "evaluate a checkpoint on keypoint sessions", EvalSettings, _eval),
    ("gate", "fit a checkpoint's unfamiliar-motion gate", GateSettings, _gate),
    ("adapt", "calibrate a checkpoint to one operator from a few labelled clips", AdaptSettings, _adapt),
    ("ablate", "window-size ablation (paper Table I)", AblateSettings, _ablate),
    ("robustness", "accuracy under perturbations (paper Table II layout)", RobustnessSettings, _robustness),
)

_DESCRIPTIONS = {
    "train": "Train with the paper's recipe (AdamW, ReduceLROnPlateau, cross-entropy).",
    "calibrate": "Re-estimate BatchNorm statistics with dropout off on the checkpoint's training split "
    "(what `teleop train` does at its end), then test as `teleop train` does.",
    "eval": "Window accuracy, per class, confusion; frame metrics on scripted sessions.",
    "gate": "Fit the familiarity threshold (Mahalanobis distance of the pooled features by default) "
    "that passes --tpr of the checkpoint's correctly recognised action windows of --data (the data "
    "it was trained on), and write the checkpoint with it. The recognizer then never counts a "
    "window below it toward an action.",
    "adapt": "Fine-tune a checkpoint on a few labelled clips of one operator (about 5 of each action "
    "and of rest), refit its unfamiliar-motion gate on them, and write --out/checkpoint.pt for "
    "`teleop recognizer --checkpoint`; docs/calibration.md gives the recording protocol and figures.",
    "ablate": "Train and test one model per window size; writes markdown, JSON and a plot.",
    "robustness": "Camera shift, operator scale, landmark and object dropouts, slower/faster operator.",
}


def register(sub: argparse._SubParsersAction) -> None:
    for name, help_line, model, handler in _COMMANDS:
        add_settings_command(sub, name, help_line, _DESCRIPTIONS[name], [(model, name)], _guarded(handler))

    # perception commands
    try:
        from services.recognizer.perception.training import cli as perception_cli
    except ModuleNotFoundError as exc:
        if not (exc.name or "").startswith("services.recognizer.perception"):
            raise
    else:
        perception_cli.register(sub)
