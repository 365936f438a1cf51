"""Settings of the recognizer service (`teleop recognizer`)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import FieldError, TeleopSettings


class RecognizerSettings(TeleopSettings):
    model_config = SettingsConfigDict(env_prefix="TELEOP_RECOGNIZER_")
    toml_table: ClassVar[str] = "recognizer"

    checkpoint: Path | None = Field(None, description="S-ST-GCN checkpoint (none = the shipped N_w=40 model)")
    k: int = Field(
        5, ge=1, le=100, description="FSM: consecutive identical recognitions needed to act or switch"
    )
    confidence_floor: float = Field(
        0.85,
        ge=0.0,
        le=1.0,
        description="FSM: an action below this probability counts as no confident action",
    )
    uncertain_hold_frames: int | None = Field(
        None,
        ge=1,
        le=1000,
        description="FSM: while executing, frames of no confident action (mostly not idle) before hold; "
        "at least k (none = max(20, k))",
    )
    hold_frames: int | None = Field(
        10,
        ge=1,
        le=1000,
        description="FSM: while executing, idle recognitions (in a row, or half of a run) that stop the "
        "action; 10 (0.5 s) rides out an operator's brief pause mid-action, which K = 5 stopped and "
        "restarted, at 0.25 s more to stop (docs/model.md); none = k; at most the uncertain hold",
    )
    lost_timeout_s: float = Field(
        1.0, gt=0, le=10.0, description="FSM: hold after this long without a classifiable window"
    )
    min_frames: int | None = Field(
        None,
        ge=1,
        le=1000,
        description="classify a stream's first windows from this many frames on, the missing start "
        "padded with the first frame, so the first action need not wait for a full window (none = "
        "wait for the full window)",
    )
    smooth_frames: int = Field(
        1,
        ge=1,
        le=40,
        description="average the class probabilities of this many frames before the FSM (1 = off)",
    )
    gate: bool = Field(
        False,
        description="unfamiliar-motion gate: a window unlike the checkpoint's training windows "
        "(Mahalanobis distance of its pooled features past the fitted threshold) never counts toward "
        "an action. Off by default: with the shipped model it stops 10.7 robot starts a minute of "
        "non-action motion but misses 13 percent of actions and adds 0.55 s (docs/model.md)",
    )
    command_hz: float = Field(
        10.0, gt=0, le=200, description="rate at which the desired action is re-published"
    )
    command_ttl_s: float = Field(0.5, gt=0, le=10, description="time-to-live of each ActionCommand")
    observation_backlog: int = Field(8, ge=1, description="observations queued before the oldest are dropped")
    torch_threads: int = Field(
        1,
        ge=1,
        le=16,
        description="torch threads for the GCN (the per-frame work is tiny; more threads only "
        "contend with perception on 2 cores)",
    )
    perception: bool = Field(
        True, description="run perception on incoming camera Frames (else keypoints only)"
    )

    @field_validator("checkpoint")
    @classmethod
    def _checkpoint_file(cls, v: Path | None) -> Path | None:
        # checked with the settings, before the network: with no router up a missing file was
        # never mentioned (only "router not reachable" for ever), with one it failed seconds later
        if v is not None and not v.is_file():
            raise ValueError(f"{v} is not a file")
        return v

    @model_validator(mode="after")
    def _uncertain_hold_not_shorter_than_k(self) -> RecognizerSettings:
        # Shorter than K would hold the robot on uncertainty before K idle frames could.
        if self.uncertain_hold_frames is not None and self.uncertain_hold_frames < self.k:
            raise FieldError(
                "uncertain_hold_frames",
                f"uncertain_hold_frames ({self.uncertain_hold_frames}) must be >= k ({self.k})",
            )
        # the default (10) yields to a shorter uncertain hold (`hold`); a value asked for is refused
        if "hold_frames" in self.model_fields_set and (self.hold_frames or 0) > self.uncertain_hold:
            raise FieldError(
                "hold_frames",
                f"hold_frames ({self.hold_frames}) must be <= the uncertain hold ({self.uncertain_hold})",
            )
        return self

    @property
    def hold(self) -> int:
        """Idle frames that stop a running action: hold_frames (k when none), at most the uncertain hold."""
        return min(self.k if self.hold_frames is None else self.hold_frames, self.uncertain_hold)

    @property
    def uncertain_hold(self) -> int:
        """The FSM's uncertain-hold length: the setting, or max(20, k) when unset."""
        return self.uncertain_hold_frames if self.uncertain_hold_frames is not None else max(20, self.k)
