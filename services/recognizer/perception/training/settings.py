"""Settings of the detector's dataset and training jobs (`teleop detector synth` / `train`).

They have their own tables ([detector_synth], env TELEOP_DETECTOR_SYNTH_*; [detector_train], env
TELEOP_DETECTOR_TRAIN_*) so a config file's run-time [perception] settings never collide with
training options of the same name.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.recognizer.perception.training.train import TrainConfig
from shared.settings import TeleopSettings


class SynthSettings(TeleopSettings):
    """`teleop detector synth`: the synthetic sponge dataset."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_DETECTOR_SYNTH_")
    toml_table: ClassVar[str] = "detector_synth"

    out: Path = Field(Path("runs/detector/synth"), description="dataset folder (data.yaml goes there)")
    count: int = Field(500, ge=3, description="number of images, split 70/20/10 train/val/test")
    seed: int = Field(0, ge=0, description="seed of the generator and of the split")
    width: int = Field(640, ge=32, le=4096, description="image width, px (the camera's)")
    height: int = Field(480, ge=32, le=4096, description="image height, px")
    recipe: Literal["v1", "v2"] = Field(
        "v2",
        description="scene recipe: v2 adds a person, more sponge-free scenes and real photographs "
        "(never the evaluation set); v1 is the shipped detector's data",
    )


# the training job's defaults are the trainer's (torch-free to import): one place for them
_TRAIN = TrainConfig(data=Path("runs/detector/synth/data.yaml"))


class TrainSettings(TeleopSettings):
    """`teleop detector train`: ultralytics training of YOLO11n (defaults: the paper's settings)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_DETECTOR_TRAIN_")
    toml_table: ClassVar[str] = "detector_train"

    data: Path = Field(_TRAIN.data, description="YOLO dataset yaml")
    model: str = Field(
        _TRAIN.model,
        description="start from: yolo11n.yaml (untrained), a .pt on disk, or a one-class YOLO .onnx "
        "export (e.g. the shipped detector) rebuilt as a trainable model",
    )
    out: Path = Field(_TRAIN.out, description="training folder")
    epochs: int = Field(_TRAIN.epochs, ge=1, description="epochs (paper: 100)")
    lr0: float = Field(_TRAIN.lr0, gt=0, description="initial learning rate (paper: 0.001)")
    batch: int = Field(_TRAIN.batch, ge=1, description="batch size (paper: 16)")
    optimizer: str = Field(_TRAIN.optimizer, description="optimizer (paper: AdamW)")
    imgsz: int = Field(_TRAIN.imgsz, ge=32, le=1280, description="training input size: the run-time one")
    seed: int = Field(_TRAIN.seed, description="training seed")
    workers: int = Field(_TRAIN.workers, ge=0, description="dataloader worker processes")
    patience: int = Field(_TRAIN.patience, ge=1, description="early-stopping patience, epochs")
    time_hours: float | None = Field(
        _TRAIN.time_hours, gt=0, description="wall-clock budget in hours; overrides epochs"
    )
    warmup_epochs: float = Field(
        _TRAIN.warmup_epochs,
        ge=0,
        description="LR warm-up epochs (ultralytics' default 3; 0 when fine-tuning a trained model)",
    )
    export_onnx: bool = Field(_TRAIN.export_onnx, description="export a static ONNX model after training")
    install: bool = Field(False, description="copy the detector into the package's weights/ folder")
