"""The offline commands' settings (the recognizer's lab, `teleop demo`, `teleop synth`) read through the
same layers as the services': defaults < TOML table < TELEOP_* env < flags, with the errors naming the
layer and the misspelt-variable warning. Parse and validate only: nothing is trained or started."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.cli import build_parser
from services.demo.settings import DemoSettings
from services.recognizer.training.settings import EvalSettings, RecognizerTrainSettings
from shared.settings import SettingsError, TeleopSettings, load_settings

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch) -> None:
    for key in list(os.environ):
        if key.startswith(
            (
                "TELEOP_TRAIN_",
                "TELEOP_EVAL_",
                "TELEOP_DEMO_",
                "TELEOP_SYNTH_",
                "TELEOP_DETECTOR_",
                "TELEOP_EXTRACT_",
                "TELEOP_CERTS_",
            )
        ):
            monkeypatch.delenv(key)


def _load(model: type[TeleopSettings], *argv: str) -> TeleopSettings:
    return load_settings(model, build_parser().parse_args(list(argv)))


def test_train_reads_toml_then_env_then_flags(tmp_path: Path, monkeypatch) -> None:
    cfg = tmp_path / "lab.toml"
    cfg.write_text('[train]\ndata = "runs/data/a"\nout = "runs/train/a"\nepochs = 3\nseed = 4\n')
    s = _load(RecognizerTrainSettings, "train", "--config", str(cfg))
    assert (s.data, s.out, s.epochs, s.seed, s.window) == (
        Path("runs/data/a"),
        Path("runs/train/a"),
        3,
        4,
        40,
    )
    monkeypatch.setenv("TELEOP_TRAIN_EPOCHS", "5")
    monkeypatch.setenv("TELEOP_TRAIN_AUGMENT", "none")
    s = _load(RecognizerTrainSettings, "train", "--config", str(cfg))
    assert (s.epochs, s.seed, s.augment) == (5, 4, ())
    s = _load(RecognizerTrainSettings, "train", "--config", str(cfg), "--epochs", "7", "--no-idle")
    assert (s.epochs, s.idle) == (7, False)
    cfg_out = s.train_config()
    assert (cfg_out.epochs, cfg_out.idle, cfg_out.data) == (7, False, Path("runs/data/a"))


def test_train_lists_and_optionals_from_flags(tmp_path: Path) -> None:
    s = _load(RecognizerTrainSettings, "train", "--data", "d", "--out", "o", "--tempo-augment", "0.6,1.0")
    assert s.tempo_augment == (0.6, 1.0) and s.pool is None and s.init is None
    cfg = tmp_path / "t.toml"
    cfg.write_text('[train]\ntempo_augment = [0.5, 0.9]\npool = "mean"\n')
    s = _load(RecognizerTrainSettings, "train", "--config", str(cfg), "--data", "d", "--out", "o")
    assert s.tempo_augment == (0.5, 0.9) and s.pool == "mean"
    s = _load(
        RecognizerTrainSettings, "train", "--config", str(cfg), "--data", "d", "--out", "o", "--pool", "none"
    )
    assert s.pool is None  # a flag unsets what the file set


def test_bad_values_name_the_layer_that_set_them(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(SettingsError, match=r"tempo_augment \(flag --tempo-augment\): .*0 < LOW <= HIGH"):
        _load(RecognizerTrainSettings, "train", "--data", "d", "--out", "o", "--tempo-augment", "1.0,0.5")
    monkeypatch.setenv("TELEOP_TRAIN_SCHEDULE", "linear")
    with pytest.raises(SettingsError, match=r"schedule \(env TELEOP_TRAIN_SCHEDULE\): .*\(got 'linear'\)"):
        _load(RecognizerTrainSettings, "train", "--data", "d", "--out", "o")
    cfg = tmp_path / "e.toml"
    cfg.write_text("[eval]\nstride = 0\n")
    with pytest.raises(SettingsError, match=r"stride \(config file .*e.toml \[eval\]\): "):
        _load(EvalSettings, "eval", "--config", str(cfg), "--data", "d")
    cfg.write_text("[evaluate]\nstride = 2\n")
    with pytest.raises(SettingsError, match=r"unknown table\(s\) \['evaluate'\]"):
        _load(EvalSettings, "eval", "--config", str(cfg), "--data", "d")


def test_a_required_option_says_where_it_can_be_given() -> None:
    with pytest.raises(
        SettingsError,
        match=r"data: required: give --data, env TELEOP_TRAIN_DATA or data in \[train\] of --config",
    ):
        _load(RecognizerTrainSettings, "train", "--out", "o")


def test_a_misspelt_lab_variable_is_warned_about(monkeypatch, caplog) -> None:
    monkeypatch.setenv("TELEOP_TRAIN_EPOCH", "5")
    with caplog.at_level(logging.WARNING, logger="shared.settings"):
        s = _load(RecognizerTrainSettings, "train", "--data", "d", "--out", "o")
    assert s.epochs == 40
    warned = [r.getMessage() for r in caplog.records if r.name == "shared.settings"]
    assert len(warned) == 1 and "did you mean TELEOP_TRAIN_EPOCHS?" in warned[0], warned


def test_eval_json_from_the_file_and_off_by_flag(tmp_path: Path) -> None:
    cfg = tmp_path / "e.toml"
    cfg.write_text('[eval]\njson = true\ndata = "runs/data/test"\n')
    assert _load(EvalSettings, "eval", "--config", str(cfg)).json is True
    assert _load(EvalSettings, "eval", "--config", str(cfg), "--no-json").json is False


def test_demo_layers(tmp_path: Path, monkeypatch) -> None:
    cfg = tmp_path / "demo.toml"
    cfg.write_text('[demo]\nseed = 3\nscript = "idle:2,stab:4"\nconsole = false\n')
    s = _load(DemoSettings, "demo", "--config", str(cfg))
    assert (s.seed, s.script, s.console, s.k, s.log_dir) == (3, "idle:2,stab:4", False, 5, "runs/demo")
    monkeypatch.setenv("TELEOP_DEMO_SEED", "9")
    assert _load(DemoSettings, "demo", "--config", str(cfg)).seed == 9
    assert _load(DemoSettings, "demo", "--config", str(cfg), "--seed", "1", "--console").console is True
    with pytest.raises(SettingsError, match=r"console_port \(flag --console-port\): .*65535"):
        _load(DemoSettings, "demo", "--console-port", "70000")
    with pytest.raises(SettingsError, match=r"session_id \(flag --session-id\): "):
        _load(DemoSettings, "demo", "--session-id", "Not Valid")


def test_demo_refuses_a_bad_setting_with_one_json_object(tmp_path: Path) -> None:
    """A bad value from the environment: exit 2 before anything starts, stdout one JSON object."""
    env = {**os.environ, "TELEOP_DEMO_SEED": "-1", "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "demo", "--json", "--log-dir", str(tmp_path / "l")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert out.returncode == 2, out.stderr
    summary = json.loads(out.stdout)
    assert summary["ok"] is False and "seed (env TELEOP_DEMO_SEED)" in summary["error"], summary
    assert not (tmp_path / "l").exists()


def test_help_names_every_lab_and_demo_variable() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices
    for command, model in (
        ("train", RecognizerTrainSettings),
        ("eval", EvalSettings),
        ("demo", DemoSettings),
    ):
        text = sub[command].format_help()
        for name in model.model_fields:
            assert (
                "--" + name.replace("_", "-") in text and f"TELEOP_{command.upper()}_{name.upper()}" in text
            )


def test_synth_layers_and_its_checks(tmp_path: Path, monkeypatch) -> None:
    from services.operator_side.settings import SynthSettings

    cfg = tmp_path / "synth.toml"
    cfg.write_text('[synth]\nout = "runs/data/x"\ngenerator = "3d"\nsessions = 8\n')
    s = _load(SynthSettings, "synth", "--config", str(cfg), "--sessions", "4")
    assert (s.out, s.generator, s.sessions, s.styles) == (Path("runs/data/x"), "3d", 4, "all")
    monkeypatch.setenv("TELEOP_SYNTH_STYLES", "stab:wobble")
    with pytest.raises(
        SettingsError, match=r"styles \(env TELEOP_SYNTH_STYLES\): .*unknown style 'stab:wobble'"
    ):
        _load(SynthSettings, "synth", "--config", str(cfg))
    monkeypatch.delenv("TELEOP_SYNTH_STYLES")
    with pytest.raises(SettingsError, match=r"non_action_share \(flag --non-action-share\): "):
        _load(SynthSettings, "synth", "--config", str(cfg), "--non-action-share", "1.5")


def _parameters(path: str, function: str) -> set[str]:
    """A function's parameter names read from its source (importing the trainer costs torch)."""
    import ast

    tree = ast.parse((REPO / path).read_text(encoding="utf-8"))
    node = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == function)
    return {a.arg for a in (*node.args.args, *node.args.kwonlyargs)}


def test_settings_passed_whole_match_the_jobs_arguments() -> None:
    """`teleop ablate` and `teleop synth` pass their settings on as keywords: a field the job
    does not take (or a renamed argument) must fail here, not after a parse."""
    from services.operator_side.settings import SynthSettings
    from services.recognizer.training.settings import AblateSettings

    ablate = _parameters("services/recognizer/training/ablate.py", "run_ablation")
    assert set(AblateSettings.model_fields) == ablate
    synth = set(SynthSettings.model_fields) - {"out", "styles", "plot"}
    assert synth <= _parameters("services/operator_side/synthetic.py", "generate_dataset")


def test_detector_eval_extract_and_certs_layers(tmp_path: Path, monkeypatch) -> None:
    from services.certs import CertsSettings
    from services.recognizer.perception.training.settings import DetectorEvalSettings as DetectorEval
    from services.recognizer.perception.training.settings import ExtractSettings

    cfg = tmp_path / "lab.toml"
    cfg.write_text('[detector_eval]\nsplit = "val"\n[extract]\nfps = 15.0\n[certs]\ndays = 30\n')
    e = _load(DetectorEval, "detector", "eval", "--config", str(cfg), "--no-progress")
    assert (e.split, e.progress, e.synth_count) == ("val", False, 500)
    monkeypatch.setenv("TELEOP_DETECTOR_EVAL_CONF_EVAL", "2")
    with pytest.raises(SettingsError, match=r"conf_eval \(env TELEOP_DETECTOR_EVAL_CONF_EVAL\): "):
        _load(DetectorEval, "detector", "eval", "--config", str(cfg))
    x = _load(ExtractSettings, "extract", "clip.mp4", "--config", str(cfg), "--out", "o")
    assert (x.fps, x.out, x.progress) == (15.0, Path("o"), True)
    c = _load(CertsSettings, "certs", "--config", str(cfg), "--out", "c", "--renew", "robot,router")
    assert (c.days, c.renew) == (30.0, ["robot", "router"])
