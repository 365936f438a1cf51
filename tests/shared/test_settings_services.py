"""The services' own settings models as `teleop` loads them: bounds between fields, optional
fields set back to none, and errors naming the layer (flag, env, config file) that set a value."""

from __future__ import annotations

import argparse

import pytest

from services.operator_side.settings import OperatorSettings
from services.recognizer.perception.training.settings import TrainSettings
from services.recognizer.settings import RecognizerSettings
from services.robot_side.settings import RobotSettings
from shared.settings import (
    SettingsError,
    TeleopSettings,
    add_config_argument,
    add_settings_arguments,
    load_settings,
)


def _args(model: type[TeleopSettings], *argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_config_argument(p)
    add_settings_arguments(p, model, "settings")
    return p.parse_args(list(argv))


def test_robot_state_rate_above_the_physics_rate_is_refused_naming_both() -> None:
    """States went out at most once per physics step: state_hz 500 logged 500 Hz, sent 240/s.
    (camera_hz's own bound, 60, is physics_hz's floor: the same check cannot trip for it today.)"""
    with pytest.raises(
        SettingsError, match=r"state_hz \(flag --state-hz\):.*state_hz \(61\) exceeds physics_hz \(60\)"
    ):
        load_settings(RobotSettings, _args(RobotSettings, "--physics-hz", "60", "--state-hz", "61"))
    s = load_settings(RobotSettings, _args(RobotSettings, "--physics-hz", "240", "--state-hz", "240"))
    assert s.state_hz == s.physics_hz == 240


@pytest.mark.parametrize("value", ["1e-6", "0", "nan", "inf"])
def test_operator_status_period_is_bounded_and_finite(value: str) -> None:
    """1e-6 wrote 80,913 log lines (7.1 MB) in 8 s."""
    with pytest.raises(SettingsError, match="status_period_s"):
        load_settings(OperatorSettings, _args(OperatorSettings, "--status-period-s", value))
    assert (
        load_settings(OperatorSettings, _args(OperatorSettings, "--status-period-s", "0.1")).status_period_s
        == 0.1
    )


def test_optional_fields_can_be_set_back_to_none_over_the_config_file(tmp_path, monkeypatch) -> None:
    """ "default: none" could not be given back: 'none' was "unable to parse string as an integer"."""
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"")
    cfg = tmp_path / "teleop.toml"
    cfg.write_text(
        f"[recognizer]\nuncertain_hold_frames = 30\ncheckpoint = '{ckpt}'\n[detector_train]\ntime_hours = 2.0\n"
    )
    s = load_settings(RecognizerSettings, _args(RecognizerSettings, "--config", str(cfg)))
    assert (s.uncertain_hold_frames, s.checkpoint) == (30, ckpt)
    s = load_settings(
        RecognizerSettings,
        _args(
            RecognizerSettings,
            "--config",
            str(cfg),
            "--uncertain-hold-frames",
            "none",
            "--checkpoint",
            "None",
        ),
    )
    assert (s.uncertain_hold_frames, s.checkpoint) == (None, None)
    monkeypatch.setenv("TELEOP_RECOGNIZER_UNCERTAIN_HOLD_FRAMES", "")
    assert (
        load_settings(
            RecognizerSettings, _args(RecognizerSettings, "--config", str(cfg))
        ).uncertain_hold_frames
        is None
    )
    assert load_settings(TrainSettings, _args(TrainSettings, "--config", str(cfg))).time_hours == 2.0
    assert (
        load_settings(
            TrainSettings, _args(TrainSettings, "--config", str(cfg), "--time-hours", "none")
        ).time_hours
        is None
    )
    text = argparse.ArgumentParser()
    add_settings_arguments(text, RecognizerSettings, "r")
    assert "(default: none; 'none' unsets it; env TELEOP_RECOGNIZER_UNCERTAIN_HOLD_FRAMES)" in " ".join(
        text.format_help().split()
    )


def test_a_model_validators_error_names_its_field_and_layer(tmp_path, monkeypatch) -> None:
    """It was reported as "?: ... (got {...})", with no field and no layer."""
    cfg = tmp_path / "v.toml"
    cfg.write_text("[recognizer]\nuncertain_hold_frames = 3\n")
    with pytest.raises(
        SettingsError, match=r"uncertain_hold_frames \(config file .*v.toml \[recognizer\]\):.*\(got 3\)$"
    ):
        load_settings(RecognizerSettings, _args(RecognizerSettings, "--config", str(cfg)))
    monkeypatch.setenv("TELEOP_RECOGNIZER_UNCERTAIN_HOLD_FRAMES", "4")
    with pytest.raises(
        SettingsError, match=r"uncertain_hold_frames \(env TELEOP_RECOGNIZER_UNCERTAIN_HOLD_FRAMES\)"
    ):
        load_settings(RecognizerSettings, _args(RecognizerSettings, "--config", str(cfg)))
