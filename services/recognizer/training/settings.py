"""Settings of the recognizer's lab commands: `teleop train`, `calibrate`, `eval`, `gate`, `ablate`,
`robustness`, read as every service's are: defaults < TOML [train] (...) < TELEOP_TRAIN_* (...) < flags.

The defaults of `teleop train` are the trainer's own (train_config.TrainConfig, torch-free): one place
for them. Each model is torch-free to import, so `teleop --help` stays fast; a field whose check
needs the lab (the augmentation names) imports it only when it is given.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.recognizer.pooling import DEFAULT_POOL, POOLS
from services.recognizer.training.train_config import TrainConfig
from shared.settings import TeleopSettings

_TRAIN = TrainConfig(data=Path(), out=Path())

#: Fields of several commands: what a bad value means is the same in all of them.
_SESSIONS = "directory of .npz sessions"
_SHIPPED = "checkpoint (none: the shipped one)"
_POSITIVE = {"ge": 1}


def augment_names(names: object) -> object:
    """An `augment` setting: 'rotate,scale' (split into a list by the flag and env layers), 'all'
    or 'none' -> the augmentation names; anything else is left for the field's own check."""
    text = ",".join(map(str, names)) if isinstance(names, list | tuple) else names
    if not isinstance(text, str) or text.strip() in ("", "none"):
        return () if isinstance(text, str) else names
    from services.recognizer.training.augment import parse_augments  # the lab: torch

    return parse_augments(text)


class RecognizerTrainSettings(TeleopSettings):
    """`teleop train`: the paper's recipe (AdamW, ReduceLROnPlateau, cross-entropy)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_TRAIN_")
    toml_table: ClassVar[str] = "train"

    data: Path = Field(description=_SESSIONS)
    out: Path = Field(description="output directory (checkpoint, metrics.json, PNGs)")
    window: int = Field(_TRAIN.window, **_POSITIVE, description="N_w, frames per window (paper: 40)")
    idle: bool = Field(
        _TRAIN.idle, description="add the idle output (5 classes); --no-idle = the paper's 4 classes"
    )
    init: Path | None = Field(None, description="start from this checkpoint's weights (fine-tune)")
    onset_frames: int = Field(
        _TRAIN.onset_frames,
        ge=0,
        description="label a window with the action it ends in once that action fills this many of its "
        "frames (0.3 s at 20 fps; 0 = the paper's majority label)",
    )
    tempo_augment: tuple[float, float] | None = Field(
        None,
        json_schema_extra={"metavar": "LOW,HIGH"},
        description="add one copy of each training session resampled to a tempo drawn from [LOW, HIGH] "
        "(e.g. 0.6,1.0: slower operators than the synthetic ones)",
    )
    augment: tuple[str, ...] = Field(
        _TRAIN.augment,
        json_schema_extra={"metavar": "NAMES"},
        description="window augmentations drawn for every training batch, comma-separated: rotate, "
        "scale, shear, dropout, hand_tilt, amplitude, offset, free_offset, or all (docs/model.md says "
        "what each measured)",
    )
    schedule: Literal["plateau", "cosine"] = Field(
        _TRAIN.schedule,  # type: ignore[arg-type]
        json_schema_extra={"metavar": "{plateau,cosine}"},
        description="learning rate: plateau = the paper's ReduceLROnPlateau; cosine = decay to 0 over --epochs",
    )
    pool: Literal[POOLS] | None = Field(  # type: ignore[valid-type]
        _TRAIN.pool,
        json_schema_extra={"metavar": "{" + ",".join(POOLS) + "}"},
        description="how the window's frames are pooled: mean (the paper's) or position (a learned weight "
        "per frame position, so the newest frames can count more; docs/model.md); none: the --init "
        f"checkpoint's, else {DEFAULT_POOL}",
    )
    epochs: int = Field(_TRAIN.epochs, **_POSITIVE, description="maximum epochs")
    batch_size: int = Field(_TRAIN.batch_size, **_POSITIVE, description="windows per batch")
    lr: float = Field(_TRAIN.lr, gt=0, allow_inf_nan=False, description="AdamW learning rate (paper: 1e-3)")
    weight_decay: float = Field(
        _TRAIN.weight_decay, ge=0, allow_inf_nan=False, description="AdamW weight decay (paper: 1e-2)"
    )
    early_stop: int = Field(
        _TRAIN.early_stop, description="stop after this many epochs without validation gain"
    )
    seed: int = Field(_TRAIN.seed, description="seed of split, init and sampling")
    train_stride: int = Field(
        _TRAIN.train_stride, **_POSITIVE, description="an epoch visits one window in this many per session"
    )
    eval_stride: int = Field(_TRAIN.eval_stride, **_POSITIVE, description="validation uses every k-th window")
    max_minutes: float = Field(
        _TRAIN.max_minutes, ge=0, description="stop training after this many minutes (0 = none)"
    )
    threads: int = Field(_TRAIN.threads, ge=0, description="torch threads (the machine is shared)")

    @field_validator("tempo_augment")
    @classmethod
    def _tempo_range(cls, span: tuple[float, float] | None) -> tuple[float, float] | None:
        # inf passed and crashed in rng.uniform (OverflowError)
        if span is not None and not 0 < span[0] <= span[1] < math.inf:
            raise ValueError(f"need 0 < LOW <= HIGH, both finite, got {span[0]},{span[1]}")
        return span

    @field_validator("augment", mode="before")
    @classmethod
    def _augment_names(cls, names: object) -> object:
        return augment_names(names)

    def train_config(self) -> TrainConfig:
        """The trainer's configuration: these fields, the rest at the trainer's defaults."""
        return TrainConfig(**{name: getattr(self, name) for name in type(self).model_fields})


class CalibrateSettings(TeleopSettings):
    """`teleop calibrate`: re-estimate a checkpoint's BatchNorm statistics, recompute its metrics."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_CALIBRATE_")
    toml_table: ClassVar[str] = "calibrate"

    checkpoint: Path = Field(description="checkpoint written by teleop train")
    data: Path = Field(description="the directory of sessions it was trained on")
    out: Path | None = Field(None, description="output directory (none: the checkpoint's)")


class EvalSettings(TeleopSettings):
    """`teleop eval`: window accuracy, per class, confusion; frame metrics on scripted sessions."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_EVAL_")
    toml_table: ClassVar[str] = "eval"

    checkpoint: Path | None = Field(None, description=_SHIPPED)
    data: Path = Field(description=_SESSIONS + ", or one file")
    json: bool = Field(False, description="print one JSON object on stdout")
    stride: int = Field(1, **_POSITIVE, description="evaluate every k-th window (1 = all)")
    threads: int = Field(1, ge=0, description="torch threads (0 = torch's default)")


class GateSettings(TeleopSettings):
    """`teleop gate`: fit a checkpoint's unfamiliar-motion gate."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_GATE_")
    toml_table: ClassVar[str] = "gate"

    checkpoint: Path | None = Field(None, description=_SHIPPED)
    data: Path = Field(description=_SESSIONS + " it was trained on")
    out: Path | None = Field(None, description="where to write it (none: in place)")
    tpr: float = Field(
        0.95, gt=0, le=1, description="share of familiar action windows the threshold must pass"
    )
    score: Literal["mahalanobis", "energy", "msp"] = Field(
        "mahalanobis",
        json_schema_extra={"metavar": "{mahalanobis,energy,msp}"},
        description="familiarity score (docs/model.md compares them)",
    )
    ridge: float = Field(
        1e-3,
        gt=0,
        allow_inf_nan=False,
        description="shrinkage of the Mahalanobis covariance (larger passes more windows of an unseen "
        "operator; teleop adapt uses 0.1)",
    )


class AblateSettings(TeleopSettings):
    """`teleop ablate`: one model per window size (the paper's Table I)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_ABLATE_")
    toml_table: ClassVar[str] = "ablate"

    data: Path = Field(description=_SESSIONS)
    out: Path = Field(Path("runs/ablate"), description="output directory")
    windows: list[int] = Field(
        default_factory=lambda: [1, 2, 5, 10, 20, 40, 60, 80, 150],
        json_schema_extra={"metavar": "WINDOWS"},
        description="comma-separated window sizes",
    )
    epochs: int = Field(15, **_POSITIVE, description="maximum epochs per window size")
    idle: bool = Field(False, description="5 classes with idle; --no-idle: the paper's 4")
    seed: int = Field(0, description="seed")
    train_stride: int = Field(8, **_POSITIVE, description="an epoch visits one window in this many")
    max_minutes: float = Field(0.0, ge=0, description="time limit per window size (0 = none)")

    @field_validator("windows")
    @classmethod
    def _window_sizes(cls, sizes: list[int]) -> list[int]:
        if not sizes:
            raise ValueError("needs at least one window size, e.g. 1,2,5,10,20,40")
        small = [w for w in sizes if w < 1]
        if small:
            raise ValueError(f"window sizes must be >= 1, got {small}")
        return sizes


class RobustnessSettings(TeleopSettings):
    """`teleop robustness`: accuracy under perturbations (the paper's Table II layout)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_ROBUSTNESS_")
    toml_table: ClassVar[str] = "robustness"

    checkpoint: Path | None = Field(None, description=_SHIPPED)
    data: Path = Field(description="directory of .npz single-action sessions")
    out: Path = Field(Path("runs/robustness"), description="output directory")
    seed: int = Field(0, description="seed of the perturbations")
    stride: int = Field(4, **_POSITIVE, description="evaluate every k-th window")
