"""A tiny real ultralytics run (YOLO11n from yolo11n.yaml, a few synthetic images, one epoch) with the network cut.

Every way Python opens a connection or resolves a name raises while it runs; the test fails if
anything so much as tried. This is the proof that `teleop detector train` works offline.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest
import yaml

from services.recognizer.perception.cli import main as perception_main


@pytest.fixture
def no_network(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    attempts: list[str] = []

    def refuse(name: str):
        def call(*args: object, **kwargs: object) -> None:
            attempts.append(f"{name}{args[:2]!r}")
            raise OSError(f"network access attempted in an offline test: {name}")

        return call

    monkeypatch.setattr(socket.socket, "connect", refuse("socket.connect"))
    monkeypatch.setattr(socket.socket, "connect_ex", refuse("socket.connect_ex"))
    monkeypatch.setattr(socket, "create_connection", refuse("socket.create_connection"))
    monkeypatch.setattr(socket, "getaddrinfo", refuse("socket.getaddrinfo"))
    return attempts


@pytest.mark.slow
def test_tiny_training_offline_then_onnx_runs(
    tmp_path: Path, no_network: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # a fresh ultralytics settings folder: nothing cached from earlier runs helps
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "yolo-config"))
    data = tmp_path / "ds"
    assert (
        perception_main(
            ["detector", "synth", "--out", str(data), "--count", "6", "--seed", "2", "--no-progress"]
        )
        == 0
    )
    out = tmp_path / "train"
    rc = perception_main(
        [
            "detector",
            "train",
            "--data",
            str(data / "data.yaml"),
            "--out",
            str(out),
            "--epochs",
            "1",
            "--batch",
            "2",
            "--imgsz",
            "64",
            "--workers",
            "0",
            "--warmup-epochs",
            "0",
        ]
    )
    assert rc == 0
    assert no_network == [], f"network access attempted: {no_network}"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["epochs_run"] == 1
    assert metrics["config"]["optimizer"] == "AdamW" and metrics["config"]["lr0"] == 0.001
    # the flag reaches ultralytics (its own record of the run's arguments)
    assert yaml.safe_load((out / "run" / "args.yaml").read_text())["warmup_epochs"] == 0
    for split in ("val", "test"):
        assert 0.0 <= metrics[split]["map50_95"] <= 1.0
    onnx = Path(metrics["onnx"])
    assert onnx.is_file()
    assert (
        perception_main(["detector", "install", "--run", str(out), "--target", str(tmp_path / "weights")])
        == 0
    )
    installed = json.loads((tmp_path / "weights" / "sponge_yolo11n.json").read_text())
    assert installed["dataset"]["seed"] == 2 and installed["dataset"]["count"] == 6
    assert 0.0 <= installed["onnx_test"]["map50_95"] <= 1.0
    assert (tmp_path / "weights" / "sponge_yolo11n.onnx").read_bytes() == onnx.read_bytes()

    from services.recognizer.perception.detector.backends import OnnxYolo

    detector = OnnxYolo(onnx, conf=0.0)
    # the export follows --imgsz: a 640x480 frame letterboxed at 64 (it was a fixed 256x320)
    assert detector.shape == (64, 64)
    boxes = detector.detect(np.zeros((480, 640, 3), np.uint8))
    assert all(0 <= b.x1 <= b.x2 <= 1 and 0 <= b.y1 <= b.y2 <= 1 for b in boxes)


def test_train_names_a_missing_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert perception_main(["detector", "train", "--data", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml not found" in capsys.readouterr().err
