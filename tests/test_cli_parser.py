"""The `teleop` parser: training flags take the trainers' defaults, and building it stays light."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import fields
from pathlib import Path

from services.cli import build_parser
from services.recognizer.perception.detector.train import TrainConfig as DetectorTrainConfig
from services.recognizer.perception.settings import TrainSettings
from services.recognizer.train_config import TrainConfig

REPO = Path(__file__).resolve().parents[1]


def test_teleop_train_flags_default_to_the_train_config() -> None:
    args = build_parser().parse_args(["train", "--data", "d", "--out", "o"])
    cfg = TrainConfig(data=Path("d"), out=Path("o"))
    shared = [f.name for f in fields(TrainConfig) if hasattr(args, f.name) and f.name not in ("data", "out")]
    assert {"epochs", "onset_frames", "window", "schedule", "threads"} <= set(shared)
    for name in shared:
        assert getattr(args, name) == getattr(cfg, name), name


def test_detector_train_settings_default_to_the_detector_train_config() -> None:
    settings = TrainSettings()
    cfg = DetectorTrainConfig(data=settings.data)
    common = [f.name for f in fields(DetectorTrainConfig) if f.name in TrainSettings.model_fields]
    assert {"epochs", "lr0", "warmup_epochs", "imgsz", "time_hours"} <= set(common)
    for name in common:
        assert getattr(settings, name) == getattr(cfg, name), name


def test_building_the_parser_imports_no_heavy_library() -> None:
    """`teleop --help` must not pay for torch, ultralytics, mediapipe or pybullet."""
    code = (
        "import sys; from services.cli import build_parser; build_parser(); "
        "print(','.join(m for m in ('torch', 'ultralytics', 'mediapipe', 'pybullet', 'cv2') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_counts_and_strides_must_be_positive() -> None:
    """--stride 0 divided by zero in robustness, a negative one was taken as 1 by eval, and
    ablate's --windows 0 / 4,x / '' failed deep inside training or not at all."""
    import pytest

    p = build_parser()
    for argv in (
        ["robustness", "--data", "d", "--stride", "0"],
        ["eval", "--data", "d", "--stride", "-3"],
        ["ablate", "--data", "d", "--windows", "4,x"],
        ["ablate", "--data", "d", "--windows", "0,5"],
        ["ablate", "--data", "d", "--windows", ","],
        ["train", "--data", "d", "--out", "o", "--train-stride", "0"],
        ["train", "--data", "d", "--out", "o", "--epochs", "0"],
    ):
        with pytest.raises(SystemExit):
            p.parse_args(argv)
    assert p.parse_args(["ablate", "--data", "d", "--windows", "1, 5,40"]).windows == [1, 5, 40]
    assert p.parse_args(["ablate", "--data", "d"]).windows == [1, 2, 5, 10, 20, 40, 60, 80, 150]
