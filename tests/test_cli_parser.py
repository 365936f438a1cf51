"""The `teleop` parser: training flags take the trainers' defaults, and building it stays light."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import fields
from pathlib import Path

from services.cli import build_parser
from services.recognizer.perception.training.settings import TrainSettings
from services.recognizer.perception.training.train import TrainConfig as DetectorTrainConfig
from services.recognizer.training.settings import (
    AblateSettings,
    EvalSettings,
    RecognizerTrainSettings,
    RobustnessSettings,
)
from services.recognizer.training.train_config import TrainConfig
from shared.settings import SettingsError, load_settings

REPO = Path(__file__).resolve().parents[1]


def test_teleop_train_flags_default_to_the_train_config() -> None:
    s = load_settings(
        RecognizerTrainSettings, build_parser().parse_args(["train", "--data", "d", "--out", "o"])
    )
    cfg = TrainConfig(data=Path("d"), out=Path("o"))
    shared = [f.name for f in fields(TrainConfig) if f.name in RecognizerTrainSettings.model_fields]
    assert {"epochs", "onset_frames", "window", "schedule", "threads", "pool", "augment"} <= set(shared)
    assert s.train_config() == cfg


def test_detector_train_settings_default_to_the_detector_train_config() -> None:
    settings = TrainSettings()
    cfg = DetectorTrainConfig(data=settings.data)
    common = [f.name for f in fields(DetectorTrainConfig) if f.name in TrainSettings.model_fields]
    assert {"epochs", "lr0", "warmup_epochs", "imgsz", "time_hours"} <= set(common)
    for name in common:
        assert getattr(settings, name) == getattr(cfg, name), name


def test_building_the_parser_imports_no_heavy_library() -> None:
    """`teleop --help` must not pay for torch, ultralytics, mediapipe or pybullet."""
    code = (
        "import sys; from services.cli import build_parser; build_parser(); "
        "print(','.join(m for m in ('torch', 'ultralytics', 'mediapipe', 'pybullet', 'cv2') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_counts_and_strides_must_be_positive() -> None:
    """--stride 0 divided by zero in robustness, a negative one was taken as 1 by eval, and
    ablate's --windows 0 / 4,x / '' failed deep inside training or not at all."""
    import pytest

    p = build_parser()

    def load(argv: list[str]):
        args = p.parse_args(argv)
        model = {
            c.toml_table: c
            for c in (RobustnessSettings, EvalSettings, AblateSettings, RecognizerTrainSettings)
        }
        return load_settings(model[args.command], args)

    for argv, flag in (
        (["robustness", "--data", "d", "--stride", "0"], "stride"),
        (["eval", "--data", "d", "--stride", "-3"], "stride"),
        (["ablate", "--data", "d", "--windows", "4,x"], "windows.1"),
        (["ablate", "--data", "d", "--windows", "0,5"], "windows"),
        (["ablate", "--data", "d", "--windows", ","], "windows"),
        (["train", "--data", "d", "--out", "o", "--train-stride", "0"], "train_stride"),
        (["train", "--data", "d", "--out", "o", "--epochs", "0"], "epochs"),
    ):
        with pytest.raises(SettingsError, match=rf"{flag} \(flag --"):
            load(argv)
    assert load(["ablate", "--data", "d", "--windows", "1, 5,40"]).windows == [1, 5, 40]
    assert load(["ablate", "--data", "d"]).windows == [1, 2, 5, 10, 20, 40, 60, 80, 150]


def _teleop(args: list[str], cwd: Path = REPO, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """`teleop ARGS` against a router port nobody listens on: what must fail, fails before it."""
    import os

    from tests.helpers import free_port

    env = {**os.environ, "TELEOP_NET_CONNECT": f"tcp/127.0.0.1:{free_port()}", "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def test_operator_refuses_a_bad_source_before_joining_the_network() -> None:
    """The source was opened inside the service body: with no router reachable, a missing file
    was never reported (the operator retried the router for ever)."""
    out = _teleop(["operator", "--source", "session", "--input", "missing.npz"], timeout=30)
    assert out.returncode == 2 and "missing.npz" in out.stderr, out.stderr
    out = _teleop(["operator", "--source", "synthetic", "--script", "idle:2,dance:3"], timeout=30)
    assert out.returncode == 2 and "dance:3" in out.stderr, out.stderr


def test_operator_wait_for_names_known_services() -> None:
    out = _teleop(["operator", "--wait-for", "recogniser,robot"], timeout=30)
    assert out.returncode == 2, out.stderr
    assert "recogniser" in out.stderr and "recognizer" in out.stderr and "robot" in out.stderr


def test_demo_checks_its_inputs_before_starting_anything(tmp_path: Path) -> None:
    """A bad --session / --script / --impair failed only once the router and services were up
    (or as a service's exit code in its log); with --json stdout is still one JSON object."""
    import json

    cases = [
        (["--session", "missing.npz"], "missing.npz"),
        (["--script", "idle:2,dance:3"], "dance:3"),
        (["--impair", "robot/command=latency:abc"], "abc"),
        (["--checkpoint", "nope.pt"], "nope.pt"),
    ]
    for i, (flags, needle) in enumerate(cases):
        log_dir = tmp_path / f"logs{i}"
        out = _teleop(["demo", "--json", "--no-console", "--log-dir", str(log_dir), *flags], cwd=tmp_path)
        assert out.returncode == 2, (flags, out.stderr)
        summary = json.loads(out.stdout)  # the whole of stdout: one object
        assert summary["ok"] is False and needle in summary["error"] and needle in out.stderr, (
            flags,
            summary,
        )
        assert not log_dir.exists(), f"{flags}: something was started ({sorted(log_dir.iterdir())})"


def test_demo_resolves_path_flags_against_the_callers_directory(tmp_path: Path, monkeypatch) -> None:
    """The services run with the repository root as their cwd: a relative --session or
    --checkpoint passed on as it was named another file, or none."""
    from services.demo import _absolute

    monkeypatch.chdir(tmp_path)
    assert _absolute("rec/s.npz") == str(tmp_path / "rec" / "s.npz")
    assert _absolute(None) is None
    # and the demo checks the file it will pass on: one that exists only under the repo root is refused
    out = _teleop(
        ["demo", "--json", "--no-console", "--session", "pyproject.toml", "--log-dir", "l"], cwd=tmp_path
    )
    assert out.returncode == 2 and str(tmp_path / "pyproject.toml") in out.stderr, out.stderr


def test_an_unknown_flag_is_named_by_its_subcommand_with_the_closest_flag(capsys) -> None:
    """argparse reported it from the top level: 'teleop: error: unrecognized arguments:
    --watchdog 2', naming neither `teleop robot` nor its --watchdog-s."""
    import pytest

    from services.cli import _parse

    for argv, owner, hint in (
        (["robot", "--watchdog", "2"], "teleop robot", "--watchdog-s"),
        (["detector", "train", "--epoch", "3"], "teleop detector train", "--epochs"),
    ):
        with pytest.raises(SystemExit) as stop:
            _parse(build_parser(), argv)
        err = capsys.readouterr().err
        assert stop.value.code == 2
        assert f"{owner}: error: unrecognized arguments: {argv[-2]} (did you mean {hint}?)" in err


def test_a_teleop_option_after_the_subcommand_says_where_it_goes(capsys) -> None:
    import pytest

    from services.cli import _parse

    with pytest.raises(SystemExit):
        _parse(build_parser(), ["robot", "--quiet"])
    assert "--quiet (a teleop option: put it before the subcommand)" in capsys.readouterr().err


def test_an_unknown_flag_before_the_subcommand_is_the_top_level_parsers(capsys) -> None:
    """`teleop --foo robot` said 'teleop robot: error: ... --foo', blaming the robot's flags."""
    import pytest

    from services.cli import _parse

    for argv, expected in (
        (["--foo", "robot"], "teleop: error: unrecognized arguments: --foo\n"),
        (["--quiett", "robot"], "teleop: error: unrecognized arguments: --quiett (did you mean --quiet?)"),
    ):
        with pytest.raises(SystemExit) as stop:
            _parse(build_parser(), argv)
        assert stop.value.code == 2
        err = capsys.readouterr().err
        assert expected in err and "teleop robot: error" not in err, err
