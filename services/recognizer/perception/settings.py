"""Settings of perception (pose + object detector), what the recognizer service runs with.

`PerceptionSettings` is the [perception] table, env TELEOP_PERCEPTION_*. The detector's dataset
and training jobs have their own tables and models in the lab (`perception/training/settings.py`)
so a config file's run-time settings never collide with training options of the same name.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, ValidationInfo, field_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import TeleopSettings

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "sponge_yolo11n.onnx"


class PerceptionSettings(TeleopSettings):
    """Pose (MediaPipe) and object-detector options of the recognizer's perception stage."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_PERCEPTION_")
    toml_table: ClassVar[str] = "perception"

    backend: Literal["auto", "yolo", "color"] = Field(
        "auto",
        description="object detector: yolo (weights), color (HSV threshold), auto = yolo if weights exist",
    )
    weights: Path = Field(
        DEFAULT_WEIGHTS, description="YOLO detector file (.onnx for onnxruntime, .pt for torch)"
    )
    imgsz: int = Field(320, ge=32, le=1280, description="detector input size (long side), as trained")
    conf: float = Field(0.25, ge=0.0, le=1.0, description="minimum detector score for the object node")
    target_class: int = Field(0, ge=0, description="detector class index of the target object")
    object_min_confidence: float = Field(
        0.4,
        ge=0.0,
        le=1.0,
        description="an object node whose box scores under this is NaN (missing) for the recognizer; "
        "the box and its score are still reported (conf is the floor for a box at all)",
    )
    detect_every: int = Field(
        3,
        ge=1,
        le=30,
        description="run the detector on every k-th frame and reuse its result (box or none) in between "
        "(3: ~1.35x the frame rate of every frame on two loaded cores, bench/perception.py; "
        "`teleop extract` detects every frame unless this is set)",
    )
    detect_async: bool = Field(
        False,
        description="run the detector in the background: frames take its latest finished result and "
        "never wait for it (measured: same frame rate, p99 within noise, boxes a frame or two older)",
    )
    detect_max_age_s: float = Field(
        0.25,
        ge=0.0,
        description="never reuse a detection older than this (capture time), s: detect afresh instead",
    )
    visibility_floor: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="landmarks whose MediaPipe visibility is below this become NaN (0 keeps every reported landmark)",
    )
    drop_outside: bool = Field(True, description="landmarks MediaPipe places outside the image become NaN")
    pose_detection_confidence: float = Field(
        0.5, ge=0.0, le=1.0, description="MediaPipe min_detection_confidence"
    )
    pose_tracking_confidence: float = Field(
        0.5, ge=0.0, le=1.0, description="MediaPipe min_tracking_confidence"
    )
    threads: int = Field(
        1, ge=1, le=16, description="torch / onnxruntime threads per stage (2 cores: keep 1)"
    )
    color_low: list[int] = Field(
        default_factory=lambda: [20, 110, 120], description="colour backend: lower HSV bound (OpenCV H 0-179)"
    )
    color_high: list[int] = Field(
        default_factory=lambda: [36, 255, 255], description="colour backend: upper HSV bound"
    )
    color_min_area: float = Field(
        0.0006, ge=0.0, le=1.0, description="colour backend: smallest blob, fraction of image"
    )
    box_select: Literal["track", "score"] = Field(
        "track",
        description="which box is the object node: track (the rules in perception/selection.py) "
        "or score (the most confident box)",
    )
    select_rules: list[Literal["size", "table", "track", "hand", "jump"]] = Field(
        default_factory=lambda: ["size", "table", "track", "hand", "jump"],
        description="box-selection rules that are on (bench/box_selection.py measures each)",
    )
    select_max_area: float = Field(
        0.2, gt=0.0, le=1.0, description="size rule: largest plausible box, fraction of the image"
    )
    select_above_shoulders: float = Field(
        0.25,
        ge=0.0,
        description="table rule: a box centred this many shoulder widths above the shoulders is dropped",
    )
    select_max_speed: float = Field(
        1.5, gt=0.0, description="how fast the object can move, image widths per second (the jump gate)"
    )
    select_confirm: int = Field(
        2, ge=1, le=30, description="jump rule: detections a new place needs before it is the node"
    )
    select_coast_s: float = Field(
        0.25, ge=0.0, description="an unseen track's last box stands in for the node this long, s"
    )

    @field_validator("color_low", "color_high")
    @classmethod
    def _hsv_bound(cls, v: list[int]) -> list[int]:
        # OpenCV's 8-bit HSV: H 0-179, S and V 0-255 (a 256 used to wrap to 0 in uint8 and the
        # colour backend silently found nothing)
        if len(v) != 3:
            raise ValueError(f"an HSV bound is 3 numbers [H, S, V], got {len(v)}")
        h, sat, val = v
        if not (0 <= h <= 179 and 0 <= sat <= 255 and 0 <= val <= 255):
            raise ValueError(f"HSV bound {v} outside H 0-179, S 0-255, V 0-255")
        return v

    @field_validator("weights")
    @classmethod
    def _weights_file(cls, v: Path, info: ValidationInfo) -> Path:
        # the YOLO backend picks its runtime by suffix, and a missing file used to fail only when
        # a Perceiver was built, half way into `teleop extract`, as a traceback
        if v.suffix.lower() not in (".onnx", ".pt"):
            raise ValueError(f"detector weights must be a .onnx or .pt file, got {v}")
        if info.data.get("backend") == "yolo" and not v.is_file():
            raise ValueError(f"backend 'yolo' needs detector weights, and {v} does not exist")
        if info.data.get("backend") in ("yolo", "auto") and v.is_file():
            from services.recognizer.perception.detector.backends import check_weights

            check_weights(v)  # a foreign or many-class file is refused here, at start, naming it
        return v

    @field_validator("color_high")
    @classmethod
    def _high_not_below_low(cls, v: list[int], info: ValidationInfo) -> list[int]:
        low = info.data.get("color_low")  # absent when it failed its own check
        if low is not None and any(a > b for a, b in zip(low, v, strict=True)):
            raise ValueError(
                f"color_high {v} is below color_low {low}: the colour backend would find nothing"
            )
        return v
