"""Settings of `teleop demo`: defaults < TOML [demo] < TELEOP_DEMO_* < flags, as every service's.

What the demo passes on to its services (--k, --checkpoint, --speed-ratio, --impair) is checked
again by theirs; here only what the demo itself needs to start is bounded.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.keys import SESSION_PATTERN
from shared.settings import TeleopSettings

_PORT = {"ge": 0, "le": 65535}


class DemoSettings(TeleopSettings):
    """`teleop demo`: the whole system on loopback, driven by a scripted operator."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_DEMO_")
    toml_table: ClassVar[str] = "demo"

    session: str | None = Field(
        None,
        json_schema_extra={"metavar": "FILE.npz"},
        description="a recorded keypoint session as the operator (labels from the file)",
    )
    script: str = Field("demo", description="synthetic script: demo or 'idle:3,stab:5,...'")
    seed: int = Field(0, ge=0, description="synthetic operator seed")
    record: str | None = Field(
        None,
        json_schema_extra={"metavar": "FILE.mcap"},
        description="also record the run into this MCAP file: teleop record beside the services, from "
        "before they start to after they stop (docs/recording.md)",
    )
    json: bool = Field(False, description="print only the summary as one JSON object")
    impair: str = Field("", description="impairment spec passed to every service (see docs/protocol.md)")
    k: int = Field(5, description="FSM consecutive recognitions")
    checkpoint: str | None = Field(None, description="S-ST-GCN checkpoint (none: the shipped one)")
    speed_ratio: float | None = Field(None, description="robot joint speed ratio (none: the robot's)")
    port: int = Field(0, **_PORT, description="router port (0: a free one)")
    session_id: str = Field("demo", pattern=SESSION_PATTERN, description="network session id, [a-z0-9_-]+")
    console: bool = Field(True, description="serve the operator console during the run and print its URL")
    console_port: int = Field(0, **_PORT, description="console port (0: a free one)")
    keep_console: bool = Field(
        False,
        description="keep everything running after the script ends, until Ctrl-C (no score) or "
        "--max-duration (then the script and its --tail-s are scored, as without this flag)",
    )
    log_dir: str = Field("runs/demo", description="service logs, timeline and summary")
    timeline: str | None = Field(None, description="timeline PNG path (none: LOG_DIR/timeline.png)")
    startup_timeout: float = Field(
        120.0, gt=0, allow_inf_nan=False, description="seconds to wait for the services"
    )
    tail_s: float = Field(
        1.5, ge=0, allow_inf_nan=False, description="seconds to keep recording after the operator ends"
    )
    max_duration: float = Field(
        600.0, gt=0, allow_inf_nan=False, description="stop the run after this many seconds"
    )
    secure: bool = Field(
        False,
        description="secure mode: certificates in a temporary folder, tls/ router with mutual TLS and its ACL",
    )
