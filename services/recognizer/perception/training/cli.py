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
from pathlib import Path

from services.recognizer.perception.settings import WEIGHTS_DIR, PerceptionSettings
from services.recognizer.perception.training.settings import SynthSettings, TrainSettings
from shared.argtypes import fraction, int_at_least
from shared.settings import SettingsError, add_config_argument, add_settings_arguments, load_settings

log = logging.getLogger(__name__)


def _synth(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.dataset import synthesize

    s = load_settings(SynthSettings, args)
    try:
        path = synthesize(
            s.out, s.count, s.seed, s.width, s.height, progress=not args.no_progress, recipe=s.recipe
        )
    except FileExistsError as exc:
        print(f"teleop detector synth: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


def _train(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.train import DetectorJobError, TrainConfig, install, train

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
    if s.install:
        try:
            print(f"installed {install(result, WEIGHTS_DIR)}")
        except (FileNotFoundError, DetectorJobError) as exc:
            print(f"teleop detector train: trained, but not installed: {exc}", file=sys.stderr)
            return 2
    return 0


def _install(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.train import DetectorJobError, install, load_result

    try:
        print(f"installed {install(load_result(args.run), args.target)}")
    except (FileNotFoundError, DetectorJobError) as exc:
        print(f"teleop detector install: {exc}", file=sys.stderr)
        return 2
    return 0


def _eval(args: argparse.Namespace) -> int:
    from services.recognizer.perception.detector.backends import make_detector
    from services.recognizer.perception.training.evaluate import (
        dataset_samples,
        evaluate,
        split_items,
        synthetic_samples,
    )

    s = load_settings(PerceptionSettings, args)
    if args.negatives is not None:
        return _eval_negatives(args, s)
    if args.data is not None:
        try:
            split_items(args.data, args.split)  # the yaml and the split's folder, before any work
        except ValueError as exc:
            print(f"teleop detector eval: {exc}", file=sys.stderr)
            return 2
    detector = make_detector(
        s.backend,
        s.weights,
        s.conf if args.conf_eval is None else args.conf_eval,
        s.imgsz,
        s.threads,
        s.color_low,
        s.color_high,
        s.color_min_area,
    )
    if args.data is not None:
        samples = dataset_samples(args.data, args.split, s.target_class)
        where = f"{args.data} [{args.split}]"
    else:
        samples = synthetic_samples(args.synth_count, args.synth_seed, args.split, args.synth_recipe)
        where = (
            f"synthetic dataset count={args.synth_count} seed={args.synth_seed} recipe={args.synth_recipe} "
            f"[{args.split}], made in memory"
        )
    result = evaluate(detector, samples, s.target_class, node_conf=s.conf)
    print(f"{detector.name} on {where}")
    print(json.dumps(result.as_dict(), indent=2))
    return 0


def _eval_negatives(args: argparse.Namespace, s: PerceptionSettings) -> int:
    """`eval --negatives DIR`: false positives on sponge-free photographs (training/negatives.py)."""
    from services.recognizer.perception.training.negatives import evaluate_negatives, load_folder

    try:
        images = load_folder(args.negatives)
    except ValueError as exc:
        print(f"teleop detector eval: {exc}", file=sys.stderr)
        return 2
    if "detect_every" not in s.model_fields_set:  # as teleop extract: every frame offline
        s = s.model_copy(update={"detect_every": 1})
    result = evaluate_negatives(images, s, frames=args.frames_per_image, progress=not args.no_progress)
    print(f"{s.backend} detector {s.weights} on {args.negatives}: {result.summary()}")
    print(json.dumps(result.as_dict(), indent=2))
    return 0


def _negatives(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.negatives import write_evaluation_set

    try:
        written = write_evaluation_set(args.out)
    except (OSError, FileNotFoundError) as exc:
        print(f"teleop detector negatives: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(written)} photographs without a sponge to {args.out}")
    return 0


def _extract(args: argparse.Namespace) -> int:
    from services.recognizer.perception.training.extract import ExtractError, extract

    s = load_settings(PerceptionSettings, args)
    if "detect_every" not in s.model_fields_set:
        # offline there is no frame budget: detect on every frame unless flag, env or config says otherwise
        s = s.model_copy(update={"detect_every": 1})
    try:
        written = extract(args.inputs, args.out, s, args.label, args.fps, args.preview, not args.no_progress)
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

    p = dsub.add_parser("synth", help="write a synthetic sponge dataset in YOLO format (70/20/10 split)")
    add_config_argument(p)
    add_settings_arguments(p, SynthSettings, "dataset")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_synth)

    p = dsub.add_parser(
        "train", help="train YOLO11n from yolo11n.yaml offline (paper's settings), report mAP"
    )
    add_config_argument(p)
    add_settings_arguments(p, TrainSettings, "training")
    p.set_defaults(func=_train)

    p = dsub.add_parser("install", help="copy a finished training's detector (and metrics) into the package")
    p.add_argument(
        "--run", type=Path, default=Path("runs/detector/train"), help="--out folder of the training"
    )
    p.add_argument(
        "--target", type=Path, default=WEIGHTS_DIR, help=f"where to put it (default {WEIGHTS_DIR})"
    )
    p.set_defaults(func=_install)

    p = dsub.add_parser("eval", help="mAP50/mAP50-95, hit rate and speed of a run-time detector backend")
    add_config_argument(p)
    add_settings_arguments(p, PerceptionSettings, "perception")
    p.add_argument(
        "--data", type=Path, default=None, help="YOLO dataset yaml (default: the synthetic one, in memory)"
    )
    p.add_argument(
        "--split", default="test", choices=("train", "val", "test"), help="split to score (default test)"
    )
    p.add_argument(
        "--synth-count",
        type=int_at_least(3),
        default=500,
        help="count of the synthetic dataset, at least 3 (default 500)",
    )
    p.add_argument(
        "--synth-seed", type=int_at_least(0), default=0, help="seed of the synthetic dataset (default 0)"
    )
    p.add_argument(
        "--synth-recipe",
        default="v1",
        choices=("v1", "v2"),
        help="scene recipe of the synthetic dataset (default v1: the split the shipped figures are on)",
    )
    p.add_argument(
        "--conf-eval",
        type=fraction,
        default=0.001,
        help="score floor for mAP, 0-1 (default 0.001, as ultralytics)",
    )
    p.add_argument(
        "--negatives",
        type=Path,
        default=None,
        metavar="DIR",
        help="instead: false-positive rate per image and per frame on the sponge-free photographs in DIR "
        "(`teleop detector negatives` writes the evaluation set)",
    )
    p.add_argument(
        "--frames-per-image",
        type=int_at_least(1),
        default=20,
        help="--negatives: frames each photograph plays for through the full perception (default 20)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_eval)

    p = dsub.add_parser(
        "negatives",
        help="write the evaluation photographs (scikit-image's colour ones, ultralytics' two; no sponge)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/detector/negatives"), help="folder to write")
    p.set_defaults(func=_negatives)

    p = sub.add_parser(
        "extract", help="run perception over videos / image folders and write keypoint sessions"
    )
    p.add_argument("inputs", nargs="+", type=Path, metavar="VIDEO_OR_IMAGE_DIR")
    p.add_argument("--out", type=Path, required=True, help="folder for the .npz sessions")
    p.add_argument(
        "--label", default=None, help="action of every frame: cut, stab, flip or push (default: -1)"
    )
    p.add_argument("--fps", type=float, default=20.0, help="frame rate of image folders (default 20)")
    p.add_argument(
        "--preview", type=Path, default=None, help="write the video with the 8-node graph drawn on it"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_argument(p)
    add_settings_arguments(p, PerceptionSettings, "perception")
    p.set_defaults(func=_extract)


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
