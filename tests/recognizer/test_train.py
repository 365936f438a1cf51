"""A tiny real training run beats chance by a wide margin; `teleop eval --json` keeps its schema."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.operator_side.synthetic import Segment, synthesize
from services.recognizer.training.dataset import Session
from services.recognizer.training.train import train_on_sessions
from shared.schemas import ACTION_CLASSES
from tests.helpers import tiny_train_config


def _tiny_sessions() -> list[Session]:
    return [
        Session(f"{a}_{i}", synthesize([Segment(a, 2.5)], seed=100 + i), a)
        for i in range(12)
        for a in ACTION_CLASSES
    ]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("train")
    # the paper's model; the fine-tunes below turn it into the position pool
    cfg = tiny_train_config(out, pool="mean")
    metrics = train_on_sessions(cfg, _tiny_sessions(), np.random.default_rng(0))
    return out, metrics


def test_tiny_training_beats_chance(trained: tuple[Path, dict]) -> None:
    out, metrics = trained
    assert metrics["test"]["n_windows"] > 100
    assert metrics["test"]["accuracy"] > 0.55  # chance is 0.25; held-out operators
    for name in ("checkpoint.pt", "metrics.json", "confusion.png", "curves.png"):
        assert (out / name).is_file()
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["test"]["accuracy"] == pytest.approx(metrics["test"]["accuracy"])


def test_eval_json_schema(
    trained: tuple[Path, dict], tiny_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = trained
    assert main(["eval", "--checkpoint", str(out / "checkpoint.pt"), "--data", str(tiny_data), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert isinstance(result["accuracy"], float) and 0.0 <= result["accuracy"] <= 1.0
    assert set(result["per_class"]) == set(ACTION_CLASSES)
    assert isinstance(result["n_windows"], int) and result["n_windows"] > 0
    assert "scripted" in result and set(result["scripted"]["f1"]) == {"F1@10", "F1@25", "F1@50"}


def test_eval_names_a_bad_checkpoint(
    tmp_path: Path, tiny_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"nope")
    assert main(["eval", "--checkpoint", str(bad), "--data", str(tiny_data), "--json"]) == 2
    assert "bad.pt" in capsys.readouterr().err


def _fine_tune(init: Path, out: Path, pool: str | None) -> dict:
    cfg = tiny_train_config(out, epochs=1, plots=False, init=init, pool=pool)
    return train_on_sessions(cfg, _tiny_sessions(), np.random.default_rng(0))


def test_fine_tune_a_mean_pool_checkpoint_into_the_position_pool(
    trained: tuple[Path, dict], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from services.recognizer.checkpoint import load_checkpoint

    out, _ = trained
    with caplog.at_level(logging.INFO, logger="services.recognizer.training.train"):
        tuned = _fine_tune(out / "checkpoint.pt", tmp_path, "position")
    assert "was a mean pool: frame weights start uniform" in caplog.text  # the weights were loaded
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck.model.cfg.pool == "position" and ck.model.cfg.window == 10
    assert ck.train["pool"] == "position"
    w = ck.model.frame_weights().detach()
    assert float(w.sum()) == pytest.approx(1.0) and float(w.max() - w.min()) > 0.0  # it trained
    assert tuned["test"]["accuracy"] > 0.55


def test_a_fine_tune_keeps_its_checkpoints_pool_and_refuses_position_to_mean(
    trained: tuple[Path, dict], tmp_path: Path
) -> None:
    from services.recognizer.checkpoint import load_checkpoint

    out, _ = trained
    _fine_tune(out / "checkpoint.pt", tmp_path / "kept", None)  # no --pool: the checkpoint's
    assert load_checkpoint(tmp_path / "kept" / "checkpoint.pt").model.cfg.pool == "mean"
    _fine_tune(out / "checkpoint.pt", tmp_path / "pos", "position")
    with pytest.raises(ValueError, match="cannot be fine-tuned into --pool mean"):
        _fine_tune(tmp_path / "pos" / "checkpoint.pt", tmp_path / "back", "mean")


def test_calibrate_splits_as_training_did_and_training_is_seeded(tmp_path: Path) -> None:
    """`teleop calibrate` must test on the sessions training held out: it rebuilt the split with
    the default fractions and no tempo copies, so a run trained with another split was "tested"
    partly on its own training sessions. And train_on_sessions seeds torch itself (ablate calls it
    directly; its weights were unseeded)."""
    import torch

    from services.recognizer.checkpoint import load_checkpoint
    from services.recognizer.training.dataset import load_sessions
    from services.recognizer.training.train import finish_checkpoint
    from shared.sessions import save_session

    data = tmp_path / "data"
    data.mkdir()
    for s in _tiny_sessions():
        save_session(data / f"{s.name}.npz", s.data)
    sessions = load_sessions(data)  # the order calibrate will see
    runs = []
    for i in range(2):
        cfg = tiny_train_config(tmp_path / f"run{i}", epochs=1, plots=False, tempo_augment=(0.8, 0.9))
        cfg.out.mkdir()
        runs.append(train_on_sessions(cfg, sessions, np.random.default_rng(0)))
    a, b = (load_checkpoint(tmp_path / f"run{i}" / "checkpoint.pt").model.head.weight for i in range(2))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    trained = runs[0]
    calibrated = finish_checkpoint(tmp_path / "run0" / "checkpoint.pt", data, tmp_path / "calib")
    assert calibrated["n_sessions"] == trained["n_sessions"]  # (0.5, 0.25, 0.25) + tempo copies
    assert calibrated["test"]["n_windows"] == trained["test"]["n_windows"]
    # the epoch history is kept (the checkpoint leaves it out; it was read from there only, so
    # calibrating a finished run in place wrote an empty one over its metrics.json)
    assert calibrated["history"] == trained["history"] and len(trained["history"]) == 1


def test_a_missed_action_does_not_take_the_next_ones_detection(monkeypatch) -> None:
    """The onset search ran 2 N_w frames past a segment's end, into the next cut: a cut never
    recognised got the next cut's detection (3.0 s) instead of counting as missed."""
    import services.recognizer.training.evaluate as ev
    from shared.sessions import SessionData

    lab = np.full(160, -1, np.int16)
    lab[40:60] = 0
    lab[100:160] = 0
    pred = np.full(160, 4)
    pred[:39] = -2
    pred[100:] = 0
    monkeypatch.setattr(ev, "frame_predictions", lambda model, nodes, n_w, cfg: (pred.copy(), pred >= 0))
    s = Session("x", SessionData(nodes=np.zeros((160, 8, 2), np.float32), labels=lab), "script")
    m = ev.scripted_metrics(None, [s], 40, ["cut", "stab", "flip", "push", "idle"], None)
    assert m["onset_delay_s"]["n"] == 1 and m["onset_delay_s"]["missed"] == 1


def test_results_are_strict_json() -> None:
    """A class without windows made `teleop eval --json` print a bare NaN, which is not JSON."""
    from services.recognizer.training import json_out

    text = json_out.dumps({"per_class": {"stab": float("nan"), "cut": np.float32(0.5)}, "n": np.int64(3)})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}")) == {
        "per_class": {"stab": None, "cut": 0.5},
        "n": 3,
    }


@pytest.mark.parametrize("flags", [["--fps", "0"], ["--frames", "0"], ["--fps", "-5"]])
def test_synth_refuses_a_rate_or_length_that_cannot_be(flags, tmp_path: Path, capsys) -> None:
    assert main(["synth", "--out", str(tmp_path / "d"), "--sessions", "4", *flags]) == 2
    assert f"(flag {flags[0]})" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
