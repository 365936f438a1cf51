"""Settings of the detector's lab (`teleop detector synth/train/install/eval/negatives`) and of `teleop extract`.

They have their own tables ([detector_synth], env TELEOP_DETECTOR_SYNTH_*; [detector_train], env
TELEOP_DETECTOR_TRAIN_*) so a config file's run-time [perception] settings never collide with
training options of the same name.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.recognizer.perception.settings import WEIGHTS_DIR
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
    progress: bool = Field(True, description="show a progress bar")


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


class DetectorInstallSettings(TeleopSettings):
    """`teleop detector install`: copy a finished training's detector into the package."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_DETECTOR_INSTALL_")
    toml_table: ClassVar[str] = "detector_install"

    run: Path = Field(Path("runs/detector/train"), description="--out folder of the training")
    target: Path = Field(WEIGHTS_DIR, description="where to put it")


class DetectorEvalSettings(TeleopSettings):
    """`teleop detector eval`: mAP, hit rate and speed of a run-time backend, or its false positives
    on sponge-free photographs (the backend itself: the [perception] settings)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_DETECTOR_EVAL_")
    toml_table: ClassVar[str] = "detector_eval"

    data: Path | None = Field(None, description="YOLO dataset yaml (none: the synthetic one, in memory)")
    split: Literal["train", "val", "test"] = Field(
        "test", json_schema_extra={"metavar": "{train,val,test}"}, description="split to score"
    )
    synth_count: int = Field(500, ge=3, description="count of the synthetic dataset, at least 3")
    synth_seed: int = Field(0, ge=0, description="seed of the synthetic dataset")
    synth_recipe: Literal["v1", "v2"] = Field(
        "v1",
        json_schema_extra={"metavar": "{v1,v2}"},
        description="scene recipe of the synthetic dataset (v1: the split the shipped figures are on)",
    )
    conf_eval: float = Field(0.001, ge=0, le=1, description="score floor for mAP, 0-1 (0.001 as ultralytics)")
    negatives: Path | None = Field(
        None,
        json_schema_extra={"metavar": "DIR"},
        description="instead: false-positive rate per image and per frame on the sponge-free photographs "
        "in DIR (`teleop detector negatives` writes the evaluation set)",
    )
    frames_per_image: int = Field(
        20, ge=1, description="--negatives: frames each photograph plays for through the full perception"
    )
    progress: bool = Field(True, description="show a progress bar")


class DetectorNegativesSettings(TeleopSettings):
    """`teleop detector negatives`: write the sponge-free evaluation photographs."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_DETECTOR_NEGATIVES_")
    toml_table: ClassVar[str] = "detector_negatives"

    out: Path = Field(Path("runs/detector/negatives"), description="folder to write")


class ExtractSettings(TeleopSettings):
    """`teleop extract`: keypoint sessions from videos / image folders (perception: [perception])."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_EXTRACT_")
    toml_table: ClassVar[str] = "extract"

    out: Path = Field(description="folder for the .npz sessions")
    label: str | None = Field(None, description="action of every frame: cut, stab, flip or push (none: -1)")
    fps: float = Field(20.0, gt=0, allow_inf_nan=False, description="frame rate of image folders")
    preview: Path | None = Field(None, description="write the video with the 8-node graph drawn on it")
    progress: bool = Field(True, description="show a progress bar")
