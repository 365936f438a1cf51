"""Settings of the robot service (`teleop robot`): defaults < TOML [robot] < TELEOP_ROBOT_* env < flags."""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import FieldError, TeleopSettings


class RobotSettings(TeleopSettings):
    model_config = SettingsConfigDict(env_prefix="TELEOP_ROBOT_")
    toml_table: ClassVar[str] = "robot"

    realtime: bool = Field(
        True, description="pace the simulation to the wall clock (off: as fast as possible)"
    )
    physics_hz: float = Field(
        240.0, ge=60, le=2000, description="physics and joint-control rate of the sim, Hz"
    )
    state_hz: float = Field(
        50.0, gt=0, le=500, description="RobotState publishing rate, Hz of sim time (at most physics_hz)"
    )
    camera_hz: float = Field(
        10.0, ge=0, le=60, description="robot camera rate, Hz of sim time (0 = off; at most physics_hz)"
    )
    camera_width: int = Field(320, ge=16, le=1920, description="robot camera image width, px")
    camera_height: int = Field(240, ge=16, le=1080, description="robot camera image height, px")
    camera_quality: int = Field(80, ge=10, le=100, description="robot camera JPEG quality")
    camera_render_scale: float = Field(
        0.5,
        gt=0.1,
        le=1.0,
        description="render at this fraction of the camera size and upscale: 0.5 costs ~1/5 of full size (bench/robot.py)",
    )
    watchdog_s: float = Field(
        1.0, gt=0, le=60, description="hold the arm after the recognizer is lost this long, s"
    )
    heartbeat_timeout_s: float = Field(
        1.5, gt=0, le=60, description="recognizer heartbeats silent this long = lost, s"
    )
    speed_ratio: float = Field(
        0.6, ge=0.05, le=1.0, description="joint speed ratio of the preset trajectories"
    )
    api: bool = Field(True, description="serve the Intera-style request/reply API on robot/api")

    @model_validator(mode="after")
    def _rates_within_physics(self) -> RobotSettings:
        # State and camera go out at most once per physics step: state_hz 500 at physics_hz 240
        # logged "500 Hz" and published 240/s. (camera_hz's bound, 60, is physics_hz's floor
        # today: checked too so that widening either bound cannot bring the problem back.)
        for name in ("state_hz", "camera_hz"):
            rate = getattr(self, name)
            if rate > self.physics_hz:
                raise FieldError(
                    name,
                    f"{name} ({rate:g}) exceeds physics_hz ({self.physics_hz:g}): it is published at most "
                    "once per physics step; lower it or raise physics_hz",
                )
        return self
