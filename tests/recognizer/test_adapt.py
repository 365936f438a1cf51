"""`teleop adapt`: a real (tiny) calibration of the shipped checkpoint writes a checkpoint the live
recognizer loads, unlike the base; bad clips are refused naming the file; an interrupt writes nothing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from services.cli import main
from services.operator_side.synthetic import Segment, synthesize
from services.recognizer.checkpoint import load_checkpoint, save_checkpoint
from services.recognizer.streaming import StreamingRecognizer
from services.recognizer.training import adapt as adapt_mod
from services.recognizer.training.adapt import AdaptConfig, AdaptInputError, adapt, load_clips
from services.recognizer.training.adapt_settings import DEFAULTS
from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData, save_session


def _clips(out: Path, seconds: float = 3.0, per_class: int = 2, seed: int = 40) -> Path:
    """`per_class` clips of each action and of rest, named as `teleop extract` users name them."""
    out.mkdir(parents=True, exist_ok=True)
    for i in range(per_class):
        for a in (*ACTION_CLASSES, None):
            data = synthesize([Segment(a, seconds)], seed=seed + i)
            save_session(out / f"{a or 'idle'}_{i:02d}.npz", data)
    return out


def _tiny(data: Path, out: Path, **kw: object) -> AdaptConfig:
    args: dict = {"steps": 3, "batch_size": 8, "threads": 1, **kw}
    return AdaptConfig(data=data, out=out, **args)


@pytest.fixture(scope="module")
def adapted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("adapt")
    rep = adapt(_tiny(_clips(root / "clips"), root / "out"))
    return root, rep


def test_adapted_checkpoint_loads_in_the_recognizer_and_differs(adapted: tuple[Path, dict]) -> None:
    root, rep = adapted
    path = root / "out" / "checkpoint.pt"
    assert Path(rep["checkpoint"]) == path and rep["steps"] == 30  # head: 10 x --steps
    assert rep["clips_per_class"] == {"cut": 2, "flip": 2, "idle": 2, "push": 2, "stab": 2}
    base, new = load_checkpoint(), load_checkpoint(path)
    assert (new.window_size, new.classes, new.preprocess) == (base.window_size, base.classes, base.preprocess)
    changed = [
        k
        for k, v in base.model.state_dict().items()
        if v.dtype.is_floating_point and not torch.allclose(v, new.model.state_dict()[k])
    ]
    # the default tunes the head and frame weights on the statistics re-estimated on the clips
    assert {"head.weight", "time_logits", "norms.0.running_mean"} <= set(changed), changed
    assert "convs.0.lin.weight" not in changed
    assert new.gate and new.gate["threshold"] != base.gate["threshold"]
    assert new.gate["fitted_windows"] >= 20
    assert (
        new.train["adapt"]["data"] == str(root / "clips") and new.train["onset_frames"] == base.onset_frames
    )
    assert json.loads((root / "out" / "adapt.json").read_text())["steps"] == 30
    rec = StreamingRecognizer.from_checkpoint(path)
    assert rec.gate is not None
    nodes = synthesize([Segment("cut", 2.5)], seed=5).nodes
    outs = [rec.push(f) for f in nodes]
    p = outs[-1].probabilities
    assert outs[-1].ready and p is not None and np.isclose(p.sum(), 1.0, atol=1e-4)
    assert outs[-1].familiarity is not None
    # a checkpoint without a fitted gate still loads, the gate off
    ck = load_checkpoint(path)
    ck.gate = {}
    assert StreamingRecognizer.from_checkpoint(save_checkpoint(root / "nogate.pt", ck)).gate is None


def test_a_base_without_a_gate_is_adapted_and_gets_one(adapted: tuple[Path, dict], tmp_path: Path) -> None:
    root, _ = adapted
    ck = load_checkpoint()
    ck.gate = {}
    base = save_checkpoint(tmp_path / "nogate.pt", ck)
    rep = adapt(_tiny(root / "clips", tmp_path / "out", checkpoint=base, tune="all", steps=2))
    new = load_checkpoint(rep["checkpoint"])
    assert new.gate["score_name"] == "mahalanobis" and rep["steps"] == 2
    assert not torch.allclose(new.model.convs[0].lin.weight, ck.model.convs[0].lin.weight)  # all: every layer


def _refused(data: Path, out: Path, match: str) -> None:
    with pytest.raises(AdaptInputError, match=match):
        adapt(_tiny(data, out))
    assert not out.exists() or not any(out.iterdir())


def test_clips_without_labels_are_refused_naming_the_file(adapted: tuple[Path, dict], tmp_path: Path) -> None:
    root, _ = adapted
    d = _clips(tmp_path / "clips", per_class=1, seconds=2.5)
    unlabelled = synthesize([Segment("stab", 2.5)], seed=1)
    unlabelled.labels[:] = -1
    save_session(d / "take_07.npz", unlabelled)
    _refused(d, tmp_path / "out", r"take_07\.npz: no labelled frame")


def test_clips_of_another_rate_length_or_layout_are_refused(tmp_path: Path) -> None:
    d = _clips(tmp_path / "clips", per_class=1, seconds=2.5)
    s = synthesize([Segment("flip", 2.5)], seed=2)
    save_session(d / "flip_30fps.npz", SessionData(s.nodes, s.labels, fps=30.0))
    _refused(
        d, tmp_path / "out", r"flip_30fps\.npz: recorded at 30 fps, the checkpoint's windows are 40 frames"
    )
    (d / "flip_30fps.npz").unlink()
    save_session(d / "short.npz", synthesize([Segment("flip", 1.0)], seed=2))
    _refused(d, tmp_path / "out", r"short\.npz: 20 frames, shorter than the checkpoint's window of 40")
    (d / "short.npz").unlink()
    t = 60  # a 17-keypoint (COCO) session instead of the 8-node graph
    np.savez(
        d / "coco.npz",
        nodes=np.zeros((t, 17, 2), np.float32),
        labels=np.zeros(t, np.int16),
        classes=np.array(ACTION_CLASSES),
        fps=np.float32(20.0),
    )
    _refused(d, tmp_path / "out", r"coco\.npz, key 'nodes': shape \(60, 17, 2\)")


def test_too_few_windows_to_fit_are_refused(tmp_path: Path) -> None:
    d = _clips(tmp_path / "clips", per_class=1, seconds=2.5)  # 11 windows an action
    with pytest.raises(AdaptInputError, match=r"too few windows .*cut 11.*>= 20 windows"):
        load_clips(d, load_checkpoint())
    _refused(tmp_path / "empty", tmp_path / "out", "no such file or directory")


def test_an_interrupted_adapt_writes_nothing(
    adapted: tuple[Path, dict], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root, _ = adapted

    def ctrl_c(*_: object) -> None:  # Ctrl-C arriving as the gate is refitted, after the training
        raise KeyboardInterrupt

    monkeypatch.setattr(adapt_mod, "_fit_gate", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        adapt(_tiny(root / "clips", tmp_path / "out"))
    assert not (tmp_path / "out" / "checkpoint.pt").exists()


def test_cli_refuses_bad_clips_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _clips(tmp_path / "clips", per_class=1, seconds=2.5)
    assert main(["adapt", "--data", str(d), "--out", str(tmp_path / "out"), "--steps", "1"]) == 2
    assert "teleop adapt:" in capsys.readouterr().err and not (tmp_path / "out").exists()
    assert main(["adapt", "--data", str(d), "--out", str(tmp_path / "o"), "--tune", "last"]) == 2


def test_settings_defaults_are_the_calibrations() -> None:
    cfg = AdaptConfig(data=Path(), out=Path())
    assert {k: getattr(cfg, k) for k in DEFAULTS} == DEFAULTS
