"""Perception's commands: the detector's dataset, training and evaluation, and video extraction.

    teleop detector synth --out runs/detector/synth --count 500 --seed 0
    teleop detector train --data runs/detector/synth/data.yaml --install
    teleop detector install --run runs/detector/train       # or: train ... --install
    teleop detector eval --split test                       # the shipped detector on that split
    teleop detector negatives --out runs/detector/negatives # the sponge-free evaluation photographs
    teleop detector eval --negatives runs/detector/negatives   # false positives per image / frame
    teleop extract clip.mp4 --out runs/data/mine --label cut --preview clip-graph.mp4

`register(sub)` is called by `services/recognizer/training/cli.py`; this module can also be run on its
own (`python -m services.recognizer.perception.training.cli ...`) with the same arguments. Heavy imports
(MediaPipe, ultralytics, onnxruntime) happen inside the handlers so `teleop --help` stays fast.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from services.recognizer.perception.settings import WEIGHTS_DIR, PerceptionSettings
from services.recognizer.perception.training.settings import (
    DetectorEvalSettings,
    DetectorInstallSettings,
    DetectorNegativesSettings,
    ExtractSettings,
    SynthSettings,
    TrainSettings,
)
from shared.settings import SettingsError, add_settings_command, load_settings

log = logging.getLogger(__name__)


def _synth(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.dataset import synthesize

    s = load_settings(SynthSettings, args)
    try:
        path = synthesize(s.out, s.count, s.seed, s.width, s.height, progress=s.progress, recipe=s.recipe)
    except FileExistsError as exc:
        print(f"teleop detector synth: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


def _train(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.train import DetectorJobError, TrainConfig, train

    s = load_settings(TrainSettings, args)
    cfg = TrainConfig(
        data=s.data,
        out=s.out,
        model=s.model,
        epochs=s.epochs,
        lr0=s.lr0,
        batch=s.batch,
        optimizer=s.optimizer,
        imgsz=s.imgsz,
        seed=s.seed,
        workers=s.workers,
        patience=s.patience,
        time_hours=s.time_hours,
        warmup_epochs=s.warmup_epochs,
        export_onnx=s.export_onnx,
    )
    try:
        result = train(cfg)
    except (FileNotFoundError, DetectorJobError) as exc:
        print(f"teleop detector train: {exc}", file=sys.stderr)
        return 2
    for split in ("val", "test"):
        if split in result.metrics:
            m = result.metrics[split]
            print(f"{split}: mAP50 {m['map50']:.3f}  mAP50-95 {m['map50_95']:.3f}")
    return _installed(lambda: result, WEIGHTS_DIR, "train: trained, but not installed") if s.install else 0


def _installed(result: Callable[[], Any], target: Path, what: str) -> int:
    """Install the detector of `result()` into `target`; exit 2 naming the step if it cannot be."""
    from services.recognizer.perception.training.train import DetectorJobError, install

    try:
        print(f"installed {install(result(), target)}")
    except (FileNotFoundError, DetectorJobError) as exc:
        print(f"teleop detector {what}: {exc}", file=sys.stderr)
        return 2
    return 0


def _install(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.train import load_result

    s = load_settings(DetectorInstallSettings, args)
    return _installed(lambda: load_result(s.run), s.target, "install")


def _eval(args: argparse.Namespace) -> int:
    from services.recognizer.perception.detector.backends import make_detector
    from services.recognizer.perception.training.evaluate import (
        dataset_samples,
        evaluate,
        split_items,
        synthetic_samples,
    )

    s = load_settings(PerceptionSettings, args)
    e = load_settings(DetectorEvalSettings, args)
    if e.negatives is not None:
        return _eval_negatives(e, s)
    if e.data is not None:
        try:
            split_items(e.data, e.split)  # the yaml and the split's folder, before any work
        except ValueError as exc:
            print(f"teleop detector eval: {exc}", file=sys.stderr)
            return 2
    detector = make_detector(
        s.backend,
        s.weights,
        e.conf_eval,
        s.imgsz,
        s.threads,
        s.color_low,
        s.color_high,
        s.color_min_area,
    )
    if e.data is not None:
        samples = dataset_samples(e.data, e.split, s.target_class)
        where = f"{e.data} [{e.split}]"
    else:
        samples = synthetic_samples(e.synth_count, e.synth_seed, e.split, e.synth_recipe)
        where = (
            f"synthetic dataset count={e.synth_count} seed={e.synth_seed} recipe={e.synth_recipe} "
            f"[{e.split}], made in memory"
        )
    result = evaluate(detector, samples, s.target_class, node_conf=s.conf)
    print(f"{detector.name} on {where}")
    print(json.dumps(result.as_dict(), indent=2))
    return 0


def _eval_negatives(e: DetectorEvalSettings, s: PerceptionSettings) -> int:
    """`eval --negatives DIR`: false positives on sponge-free photographs (training/negatives.py)."""
    from services.recognizer.perception.training.negatives import evaluate_negatives, load_folder

    try:
        images = load_folder(e.negatives)
    except ValueError as exc:
        print(f"teleop detector eval: {exc}", file=sys.stderr)
        return 2
    if "detect_every" not in s.model_fields_set:  # as teleop extract: every frame offline
        s = s.model_copy(update={"detect_every": 1})
    result = evaluate_negatives(images, s, frames=e.frames_per_image, progress=e.progress)
    print(f"{s.backend} detector {s.weights} on {e.negatives}: {result.summary()}")
    print(json.dumps(result.as_dict(), indent=2))
    return 0


def _negatives(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.negatives import write_evaluation_set

    out = load_settings(DetectorNegativesSettings, args).out
    try:
        written = write_evaluation_set(out)
    except (OSError, FileNotFoundError) as exc:
        print(f"teleop detector negatives: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(written)} photographs without a sponge to {out}")
    return 0


def _extract(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.extract import ExtractError, extract

    s = load_settings(PerceptionSettings, args)
    x = load_settings(ExtractSettings, args)
    if "detect_every" not in s.model_fields_set:
        # offline there is no frame budget: detect on every frame unless flag, env or config says otherwise
        s = s.model_copy(update={"detect_every": 1})
    try:
        written = extract(args.inputs, x.out, s, x.label, x.fps, x.preview, x.progress)
    except ExtractError as exc:
        print(f"teleop extract: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    det = sub.add_parser("detector", help="object detector: synthetic dataset, YOLO11n training, evaluation")
    dsub = det.add_subparsers(dest="detector_command", metavar="STEP")
    dsub.required = True
    perception = (PerceptionSettings, "perception")
    for name, help_line, groups, func in (
        (
            "synth",
            "write a synthetic sponge dataset in YOLO format (70/20/10 split)",
            [(SynthSettings, "dataset")],
            _synth,
        ),
        (
            "train",
            "train YOLO11n from yolo11n.yaml offline (paper's settings), report mAP",
            [(TrainSettings, "training")],
            _train,
        ),
        (
            "install",
            "copy a finished training's detector (and metrics) into the package",
            [(DetectorInstallSettings, "install")],
            _install,
        ),
        (
            "eval",
            "mAP50/mAP50-95, hit rate and speed of a run-time detector backend",
            [(DetectorEvalSettings, "evaluation"), perception],
            _eval,
        ),
        (
            "negatives",
            "write the evaluation photographs (scikit-image's colour ones, ultralytics' two; no sponge)",
            [(DetectorNegativesSettings, "negatives")],
            _negatives,
        ),
    ):
        add_settings_command(dsub, name, help_line, None, groups, func)

    p = add_settings_command(
        sub,
        "extract",
        "run perception over videos / image folders and write keypoint sessions",
        None,
        [(ExtractSettings, "extract"), perception],
        _extract,
    )
    p.add_argument("inputs", nargs="+", type=Path, metavar="VIDEO_OR_IMAGE_DIR")


def main(argv: list[str] | None = None) -> int:
    from shared.logs import setup_logging

    parser = argparse.ArgumentParser(prog="teleop", description="perception commands")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    args = parser.parse_args(argv)
    setup_logging(logging.INFO)
    try:
        return int(args.func(args) or 0)
    except SettingsError as exc:  # as `teleop` itself reports them (services/cli.py)
        print(f"teleop {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
