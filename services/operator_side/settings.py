"""Settings of the operator side (`teleop operator`) and of its synthetic operator's sessions (`teleop synth`)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import TeleopSettings

#: The services --wait-for can wait for: those that declare a liveliness token (the router has none).
WAITABLE_SERVICES: tuple[str, ...] = ("operator", "recognizer", "robot")
#: Feedback (a recognition, the robot's state, its camera) older than this is stale: the status
#: line says the service is silent and the console fades its panel. One value for both.
FEEDBACK_STALE_S = 1.0
#: Frame's width/height limit (shared/schemas.py): larger frames are scaled down to fit.
FRAME_MAX_SIDE = 8192


class OperatorSettings(TeleopSettings):
    model_config = SettingsConfigDict(env_prefix="TELEOP_OPERATOR_")
    toml_table: ClassVar[str] = "operator"

    source: Literal["synthetic", "session", "video", "images", "camera"] = Field(
        "synthetic",
        description="what the operator camera is: synthetic scripted operator, a keypoint session "
        "(.npz), a video file, an image folder, or a camera index",
    )
    input: str = Field("", description="path of the session/video/image folder, or the camera index")
    script: str = Field(
        "demo", description="synthetic script: 'demo' or segments like 'idle:3,stab:5,idle:2' (seconds)"
    )
    seed: int = Field(0, ge=0, description="seed of the synthetic operator")
    fps: float = Field(
        20.0,
        gt=0,
        le=120,
        description="publishing rate (sources with their own rate keep it unless this is set explicitly)",
    )
    loop: bool = Field(False, description="start the source again when it ends")
    jpeg_quality: int = Field(80, ge=10, le=100, description="JPEG quality of published frames")
    max_width: int = Field(
        640,
        gt=0,
        le=FRAME_MAX_SIDE,
        description="frames wider than this are scaled down before publishing (and any taller than "
        f"{FRAME_MAX_SIDE}, the wire's limit)",
    )
    wait_for: list[str] = Field(
        default_factory=lambda: ["recognizer"],
        description="services to wait for (liveliness) before streaming",
    )
    wait_timeout_s: float = Field(60.0, gt=0, description="give up waiting for them after this long")
    linger_s: float = Field(1.0, ge=0, description="keep running this long after the source ends")
    # Bounded like heartbeat_hz: 1e-6 wrote 80,913 log lines (7.1 MB) in 8 s; inf/nan never log.
    status_period_s: float = Field(
        1.0,
        ge=0.1,
        allow_inf_nan=False,
        description="period of the live feedback log line, s (at least 0.1)",
    )
    record: str = Field(
        "",
        description="also record the session into this MCAP file (teleop record, started beside "
        "the operator and stopped with it; docs/recording.md)",
    )
    console: bool = Field(False, description="serve the operator console web page")
    console_host: str = Field("127.0.0.1", description="console bind address")
    console_port: int = Field(8080, ge=0, le=65535, description="console port (0 = any free port)")
    console_allowed_hosts: list[str] = Field(
        default_factory=list,
        description="host names the console answers to besides loopback and console_host (e.g. this "
        "machine's LAN name when bound to 0.0.0.0); any other Host or cross-site Origin is refused",
    )
    console_token: str | None = Field(
        None,
        min_length=16,
        description="token the console requires (page ?token=, cookie or 'Authorization: Bearer'); bound"
        " off loopback one is made and printed at start when none is set; on loopback none is needed",
    )

    @field_validator("wait_for")
    @classmethod
    def _known_services(cls, names: list[str]) -> list[str]:
        """A misspelt name would be waited for until the timeout, then streamed anyway."""
        unknown = [n for n in names if n not in WAITABLE_SERVICES]
        if unknown:
            raise ValueError(
                f"unknown service {', '.join(unknown)}: known are {', '.join(WAITABLE_SERVICES)}"
            )
        return names


class SynthSettings(TeleopSettings):
    """`teleop synth`: the synthetic operator's keypoint sessions (the recognizer's training data)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_SYNTH_")
    toml_table: ClassVar[str] = "synth"

    out: Path = Field(description="output directory")
    sessions: int = Field(280, ge=0, description="single-action clips, classes balanced")
    frames: int = Field(150, ge=1, description="frames per clip (150 = 7.5 s at 20 fps)")
    fps: float = Field(20.0, gt=0, allow_inf_nan=False, description="frame rate")
    idle_sessions: int = Field(0, ge=0, description="idle-only clips of the same length")
    scripted_sessions: int = Field(
        0, ge=0, description="scripted sessions: several actions with idle stretches and transitions"
    )
    generator: str = Field(
        "planar",
        description="planar (body drawn in the image plane) or 3d (a 3D body seen by a per-session "
        "pinhole camera)",
    )
    styles: str = Field(
        "all",
        description="which ways of doing each action: all, first (each action's first style: the planar "
        "data written before styles existed) or a list such as push:edge,cut:depth (actions not named "
        "keep all their styles)",
    )
    non_action_sessions: int = Field(
        0,
        ge=0,
        description="clips of motions that are none of the four actions (waving, drinking, ...), labelled -1",
    )
    non_action_share: float = Field(
        0.0, ge=0, le=1, description="share of the rests between a script's actions made non-actions"
    )
    seed: int = Field(0, description="seed")
    plot: Path | None = Field(None, description="also write a PNG of a few generated sessions")

    @field_validator("generator")
    @classmethod
    def _known_generator(cls, name: str) -> str:
        from services.operator_side.styles import check_generator

        return check_generator(name)

    @field_validator("styles")
    @classmethod
    def _known_styles(cls, text: str) -> str:
        from services.operator_side.styles import parse_styles

        if text not in ("all", "first"):
            parse_styles(text)  # a ValueError naming the unknown style and the valid ones
        return text
