"""Perception's commands: the detector's dataset, training and evaluation, and video extraction.

    teleop detector synth --out runs/detector/synth --count 500 --seed 0
    teleop detector train --data runs/detector/synth/data.yaml --install
    teleop detector install --run runs/detector/train       # or: train ... --install
    teleop detector eval --split test                       # the shipped detector on that split
    teleop extract clip.mp4 --out runs/data/mine --label cut --preview clip-graph.mp4

`register(sub)` is called by `services/recognizer/cli.py`; this module can also be run on its
own (`python -m services.recognizer.perception.cli ...`) with the same arguments. Heavy imports
(MediaPipe, ultralytics, onnxruntime) happen inside the handlers so `teleop --help` stays fast.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from services.recognizer.perception.settings import (
    WEIGHTS_DIR,
    PerceptionSettings,
    SynthSettings,
    TrainSettings,
)
from shared.settings import add_config_argument, add_settings_arguments, load_settings

log = logging.getLogger(__name__)


def _synth(args: argparse.Namespace) -> int:
    from services.recognizer.perception.detector.dataset import synthesize

    s = load_settings(SynthSettings, args)
    try:
        path = synthesize(s.out, s.count, s.seed, s.width, s.height, progress=not args.no_progress)
    except FileExistsError as exc:
        print(f"teleop detector synth: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


def _train(args: argparse.Namespace) -> int:
    from services.recognizer.perception.detector.train import TrainConfig, install, train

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
    except FileNotFoundError as exc:
        print(f"teleop detector train: {exc}", file=sys.stderr)
        return 2
    for split in ("val", "test"):
        if split in result.metrics:
            m = result.metrics[split]
            print(f"{split}: mAP50 {m['map50']:.3f}  mAP50-95 {m['map50_95']:.3f}")
    if s.install:
        print(f"installed {install(result, WEIGHTS_DIR)}")
    return 0


def _install(args: argparse.Namespace) -> int:
    from services.recognizer.perception.detector.train import install, load_result

    try:
        result = load_result(args.run)
    except FileNotFoundError as exc:
        print(f"teleop detector install: {exc}", file=sys.stderr)
        return 2
    print(f"installed {install(result, args.target)}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from services.recognizer.perception.detector.backends import make_detector
    from services.recognizer.perception.detector.evaluate import dataset_samples, evaluate, synthetic_samples

    s = load_settings(PerceptionSettings, args)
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
        samples = synthetic_samples(args.synth_count, args.synth_seed, args.split)
        where = f"synthetic dataset count={args.synth_count} seed={args.synth_seed} [{args.split}], made in memory"
    result = evaluate(detector, samples, s.target_class, node_conf=s.conf)
    print(f"{detector.name} on {where}")
    print(json.dumps(result.as_dict(), indent=2))
    return 0


def _extract(args: argparse.Namespace) -> int:
    from services.recognizer.perception.extract import ExtractError, extract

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
        "--synth-count", type=int, default=500, help="count of the synthetic dataset (default 500)"
    )
    p.add_argument("--synth-seed", type=int, default=0, help="seed of the synthetic dataset (default 0)")
    p.add_argument(
        "--conf-eval", type=float, default=0.001, help="score floor for mAP (default 0.001, as ultralytics)"
    )
    p.set_defaults(func=_eval)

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
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
