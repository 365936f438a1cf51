"""Settings of `teleop record` and `teleop replay`: defaults < TOML [recorder]/[replay] < env < flags."""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import TeleopSettings

#: The services replay can wait for before it starts (those with a liveliness token).
WAITABLE = ("operator", "recognizer", "robot", "recorder")


class RecorderSettings(TeleopSettings):
    model_config = SettingsConfigDict(env_prefix="TELEOP_RECORDER_")
    toml_table: ClassVar[str] = "recorder"

    out: str = Field("", description="the MCAP file to write (required), e.g. runs/session.mcap")
    overwrite: bool = Field(
        False, description="replace --out if it exists (else an existing file is refused)"
    )
    keys: list[str] = Field(
        default_factory=lambda: ["*"],
        description="shell-style globs on the stream (the key after teleop/<session>/) to record, "
        "e.g. 'operator/*,robot/state'",
    )
    compression: Literal["zstd", "lz4", "none"] = Field("zstd", description="chunk compression")
    chunk_kib: int = Field(
        1024, ge=4, le=65536, description="a chunk is closed (compressed, on disk) at this size, KiB"
    )
    flush_s: float = Field(
        1.0,
        gt=0,
        le=60,
        allow_inf_nan=False,
        description="...or once it has been open this long, s: the most a SIGKILL can lose",
    )
    queue_size: int = Field(
        20000,
        ge=100,
        le=1_000_000,
        description="messages buffered between receipt and the file (more are dropped and counted)",
    )
    links: Literal["stream", "one"] = Field(
        "stream",
        description="'stream': a zenoh session (link to the router) for each stream of the wire "
        "contract, for each known service's heartbeats and one for other services' heartbeats, so "
        "that no link's send queue on the router overflows when several streams arrive at once; "
        "'one': a single subscription on teleop/<session>/**, which also records streams this "
        "version does not know",
    )
    status_period_s: float = Field(
        1.0, ge=0.1, le=3600, allow_inf_nan=False, description="period of the status log line, s"
    )

    @field_validator("keys")
    @classmethod
    def _some_keys(cls, globs: list[str]) -> list[str]:
        if not globs:
            raise ValueError("give at least one stream glob ('*' records everything)")
        return globs


class ReplaySettings(TeleopSettings):
    model_config = SettingsConfigDict(env_prefix="TELEOP_REPLAY_")
    toml_table: ClassVar[str] = "replay"

    speed: float = Field(
        1.0, gt=0, le=100, allow_inf_nan=False, description="playback speed (2 = twice as fast)"
    )
    loop: bool = Field(False, description="start again from the beginning when the recording ends")
    only: Literal["all", "operator"] = Field(
        "all",
        description="'operator': only what the operator side published (frames, its keypoints, stop/"
        "resume), to drive a new recognizer and robot; 'all': every data stream (not heartbeats)",
    )
    to_session: str = Field(
        "",
        description="write the recording's observations as a keypoint session .npz here instead of "
        "publishing (for teleop train / adapt)",
    )
    wait_for: list[str] = Field(
        default_factory=list,
        description="services to wait for before publishing (default: recognizer with --only "
        "operator, none otherwise)",
    )
    wait_timeout_s: float = Field(
        60.0, ge=0, allow_inf_nan=False, description="give up waiting after this long and replay anyway"
    )
    status_period_s: float = Field(
        1.0, ge=0.1, le=3600, allow_inf_nan=False, description="period of the progress log line, s"
    )

    @field_validator("wait_for")
    @classmethod
    def _known(cls, names: list[str]) -> list[str]:
        unknown = [n for n in names if n not in WAITABLE]
        if unknown:
            raise ValueError(f"unknown service {', '.join(unknown)}: known are {', '.join(WAITABLE)}")
        return names
