"""A Ctrl-C while `teleop synth` / `teleop train` write leaves whole files, one run's outputs, and a
line saying what was kept.

The interrupt is simulated deterministically: the writer (numpy's array writer, torch.save) puts
some bytes into the file it was given and then raises KeyboardInterrupt, as a Ctrl-C half-way
through a write would. The final path must then hold the old complete file, or nothing.
"""

from __future__ import annotations

import gc
import io
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from services.operator_side import synthetic
from services.operator_side.synthetic import Segment, generate_dataset, synthesize
from services.recognizer.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from services.recognizer.preprocess import PreprocessConfig
from services.recognizer.training import train as train_mod
from services.recognizer.training.dataset import Session
from services.recognizer.training.train import TrainConfig, train_on_sessions
from shared.layout import FRAME_LAYOUT
from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData, load_session, save_session
from tests.helpers import random_model, tiny_train_config


def _session(t: int, value: float) -> SessionData:
    return SessionData(nodes=np.full((t, 8, 2), value, np.float32), labels=np.zeros(t, np.int16))


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".part"))


def _half_then_interrupt(payload: bytes, target: Any) -> None:
    """Write the first half of `payload` into `target` (a path or a file object), then 'Ctrl-C'."""
    half = payload[: max(1, len(payload) // 2)]
    if isinstance(target, str | Path):
        Path(target).write_bytes(half)
    else:
        target.write(half)
    raise KeyboardInterrupt


def test_an_interrupted_session_write_leaves_the_old_file_and_no_noise(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """numpy's archive writer interrupted inside its second array: the old session stays readable,
    and numpy's unclosed ZipFile, collected later, no longer writes to a closed file ("Exception
    ignored in ZipFile.__del__ ... seek of closed file")."""
    path = save_session(tmp_path / "cut_0000.npz", _session(20, 0.25))
    real_write_array = np.lib.format.write_array
    calls = {"n": 0}

    def write_array(fp: Any, array: np.ndarray, *args: Any, **kwargs: Any) -> None:
        calls["n"] += 1
        if calls["n"] == 2:
            fp.write(b"\x93NUMPY half an array")
            raise KeyboardInterrupt
        real_write_array(fp, array, *args, **kwargs)

    unraisable: list[Any] = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    monkeypatch.setattr(np.lib.format, "write_array", write_array)
    with pytest.raises(KeyboardInterrupt):
        save_session(path, _session(5000, 0.75))
    gc.collect()  # the traceback's frames, and numpy's ZipFile in them, are gone now
    monkeypatch.undo()
    assert [u.exc_value for u in unraisable] == []
    assert load_session(path).n_frames == 20  # the old file, whole
    assert _leftovers(tmp_path) == []


def test_an_interrupted_first_session_write_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_savez = np.savez_compressed

    def savez(file: Any, **arrays: np.ndarray) -> None:
        buf = io.BytesIO()
        real_savez(buf, **arrays)
        _half_then_interrupt(buf.getvalue(), file)

    monkeypatch.setattr(np, "savez_compressed", savez)
    with pytest.raises(KeyboardInterrupt):
        save_session(tmp_path / "stab_0001.npz", _session(200, 0.5))
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no truncated stab_0001.npz


def _fake_checkpoint(window: int = 40) -> Checkpoint:
    classes = ["cut", "stab", "flip", "push", "idle"]
    return Checkpoint(random_model(), FRAME_LAYOUT, window, classes, PreprocessConfig())


def _interrupting_torch_save(monkeypatch: pytest.MonkeyPatch, on_call: int) -> None:
    """torch.save writes half of its file and raises KeyboardInterrupt on call `on_call` (1-based)."""
    real_save = torch.save
    calls = {"n": 0}

    def save(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        calls["n"] += 1
        if calls["n"] != on_call:
            return real_save(obj, f, *args, **kwargs)
        buf = io.BytesIO()
        real_save(obj, buf)
        _half_then_interrupt(buf.getvalue(), f)

    monkeypatch.setattr(torch, "save", save)


def test_an_interrupted_checkpoint_write_keeps_the_previous_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = save_checkpoint(tmp_path / "checkpoint.pt", _fake_checkpoint(window=40))
    _interrupting_torch_save(monkeypatch, on_call=1)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, _fake_checkpoint(window=12))
    assert load_checkpoint(path).window_size == 40  # the previous one, loadable
    assert _leftovers(tmp_path) == []


# --- a real (tiny) training run, interrupted ------------------------------------------------------


def _sessions() -> list[Session]:
    return [
        Session(f"{a}_{i}", synthesize([Segment(a, 2.0)], seed=200 + i), a)
        for i in range(4)
        for a in ACTION_CLASSES
    ]


def _config(out: Path, **overrides: Any) -> TrainConfig:
    return tiny_train_config(
        out,
        **{
            "data": out / "data",
            "epochs": 3,
            "batch_size": 16,
            "train_stride": 4,
            "eval_stride": 4,
            **overrides,
        },
    )


def _earlier_run(out: Path) -> None:
    """What a finished run of other settings left in the folder."""
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / "checkpoint.pt", _fake_checkpoint(window=40))
    (out / "metrics.json").write_text('{"window": 40, "history": [{}, {}, {}]}')
    for name in ("confusion.png", "curves.png"):
        (out / name).write_bytes(b"\x89PNG of the earlier run")


def _interrupt_on_call(monkeypatch: pytest.MonkeyPatch, name: str, on_call: int) -> None:
    """Make train.<name> raise KeyboardInterrupt on its `on_call`-th call (1-based)."""
    real = getattr(train_mod, name)
    calls = {"n": 0}

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == on_call:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_mod, name, wrapped)


@pytest.mark.parametrize(
    "name, on_call, said",
    [
        # _strided: once for the validation rows, then once at the start of every epoch
        ("_strided", 3, "interrupted after epoch 1: {ck} holds the best epoch so far (1)"),
        ("calibrate_best", 1, "interrupted while finishing the run (after epoch 3): {ck} holds the best"),
    ],
)
def test_an_interrupted_run_leaves_one_runs_outputs_and_says_what_it_kept(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    name: str,
    on_call: int,
    said: str,
) -> None:
    """Into a folder holding a finished earlier run: the new checkpoint was left beside the old
    run's metrics.json and plots, and the command exited 130 without a word."""
    out = tmp_path / "run"
    _earlier_run(out)
    _interrupt_on_call(monkeypatch, name, on_call)
    cfg = _config(out)  # no time limit, and early stopping (12 epochs) cannot end 3 epochs
    with (
        caplog.at_level(logging.INFO, logger="services.recognizer.training.train"),
        pytest.raises(KeyboardInterrupt),
    ):
        train_on_sessions(cfg, _sessions(), np.random.default_rng(0))
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck.window_size == 10 and ck.metrics["best_epoch"] >= 1  # this run's, whole
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt"]  # no other run's metrics
    assert "removed the earlier run's metrics.json, confusion.png, curves.png" in caplog.text
    assert said.format(ck=out / "checkpoint.pt") in caplog.text


def test_an_interrupted_first_checkpoint_keeps_the_earlier_one_and_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    out = tmp_path / "run"
    _earlier_run(out)
    _interrupting_torch_save(monkeypatch, on_call=1)  # epoch 1's checkpoint, half-written
    with caplog.at_level(logging.WARNING), pytest.raises(KeyboardInterrupt):
        train_on_sessions(_config(out), _sessions(), np.random.default_rng(0))
    assert load_checkpoint(out / "checkpoint.pt").window_size == 40  # the earlier one, still loads
    assert _leftovers(out) == []
    ck = out / "checkpoint.pt"
    assert f"interrupted after epoch 1: no checkpoint written by this run ({ck} is an earlier run's)" in (
        caplog.text
    )


def test_a_fine_tune_from_the_checkpoint_in_its_own_out_folder_still_works(tmp_path: Path) -> None:
    """The earlier outputs are removed after --init is read, and only metrics and plots."""
    out = tmp_path / "run"
    first = train_on_sessions(_config(out, epochs=1), _sessions(), np.random.default_rng(0))
    again = train_on_sessions(
        _config(out, epochs=1, init=out / "checkpoint.pt"), _sessions(), np.random.default_rng(0)
    )
    assert len(first["history"]) == len(again["history"]) == 1
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint.pt",
        "confusion.png",
        "curves.png",
        "metrics.json",
    ]


def test_an_interrupted_synth_says_how_many_sessions_it_wrote(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    real = synthetic.synthesize
    calls = {"n": 0}

    def synth(*args: Any, **kwargs: Any) -> SessionData:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(synthetic, "synthesize", synth)
    with caplog.at_level(logging.WARNING), pytest.raises(KeyboardInterrupt):
        generate_dataset(tmp_path, sessions=8, frames=20, progress=False)
    assert f"interrupted: 2 of 8 sessions written to {tmp_path}" in caplog.text
    assert len(list(tmp_path.glob("*.npz"))) == 2
