"""Settings of `teleop adapt` (per-operator calibration), read like every command's: defaults <
TOML [adapt] < TELEOP_ADAPT_* < flags. Torch-free, so `teleop --help` stays fast; the defaults are
the calibration's own (adapt.AdaptConfig's, chosen by measurement in docs/calibration.md)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.recognizer.training.settings import augment_names
from shared.settings import TeleopSettings

#: adapt.AdaptConfig's defaults, repeated here so this module needs no torch (a test checks they agree).
DEFAULTS = {
    "tune": "head",
    "steps": 100,
    "batch_size": 32,
    "lr": 3e-3,
    "l2sp": 1e-2,
    "augment": ("rotate", "scale"),
    "recalibrate": True,
    "base_share": 0.25,
    "tpr": 0.95,
    "gate_ridge": 0.1,
    "minutes": 3.0,
    "threads": 2,
    "seed": 0,
}


class AdaptSettings(TeleopSettings):
    """`teleop adapt`: fine-tune a checkpoint on a few labelled clips of one operator."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_ADAPT_")
    toml_table: ClassVar[str] = "adapt"

    data: Path = Field(
        description="the operator's labelled clips: a directory of .npz sessions (teleop extract "
        "--label ACTION writes them; rest clips named idle*.npz)"
    )
    out: Path = Field(description="output directory (checkpoint.pt, adapt.json)")
    checkpoint: Path | None = Field(None, description="checkpoint to adapt (none: the shipped one)")
    tune: Literal["all", "head", "none"] = Field(
        DEFAULTS["tune"],  # type: ignore[arg-type]
        json_schema_extra={"metavar": "{all,head,none}"},
        description="what is fine-tuned: head = head and frame weights on the GCN's features (the "
        "measured best, docs/calibration.md), all = every layer (L2-SP), none = only BatchNorm "
        "statistics and the gate",
    )
    steps: int = Field(
        DEFAULTS["steps"],
        ge=0,
        description="optimiser steps of --tune all; head takes 10x as many (cheap ones) at 10x --lr",
    )
    batch_size: int = Field(DEFAULTS["batch_size"], ge=1, description="windows per step")
    lr: float = Field(DEFAULTS["lr"], gt=0, allow_inf_nan=False, description="Adam learning rate")
    l2sp: float = Field(
        DEFAULTS["l2sp"],
        ge=0,
        allow_inf_nan=False,
        description="pull of each weight toward the base's (L2-SP)",
    )
    augment: tuple[str, ...] = Field(
        DEFAULTS["augment"],
        json_schema_extra={"metavar": "NAMES"},
        description="window augmentations per step, comma-separated (those of teleop train: rotate, "
        "scale, shear, dropout, ..., all, none)",
    )
    recalibrate: bool = Field(
        DEFAULTS["recalibrate"], description="re-estimate BatchNorm statistics on the clips first"
    )
    base_data: Path | None = Field(
        None, description="sessions the base was trained on, mixed into every step (against forgetting)"
    )
    base_share: float = Field(
        DEFAULTS["base_share"], ge=0, lt=1, description="share of each batch from --base-data"
    )
    tpr: float = Field(
        DEFAULTS["tpr"], gt=0, le=1, description="share of the clips' action windows the refitted gate passes"
    )
    gate_ridge: float = Field(
        DEFAULTS["gate_ridge"],
        gt=0,
        allow_inf_nan=False,
        description="shrinkage of the gate's covariance toward its mean variance (larger: passes more of "
        "the operator's other sessions, and more non-actions; docs/calibration.md)",
    )
    minutes: float = Field(DEFAULTS["minutes"], ge=0, description="time limit of the whole adapt (0 = none)")
    threads: int = Field(DEFAULTS["threads"], ge=0, description="torch threads (0 = torch's default)")
    seed: int = Field(DEFAULTS["seed"], description="seed of sampling and augmentation")

    @field_validator("augment", mode="before")
    @classmethod
    def _augment_names(cls, names: object) -> object:
        return augment_names(names)
