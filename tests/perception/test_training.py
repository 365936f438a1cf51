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

from services.recognizer.perception.training.cli import main as perception_main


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


COMMITTED_ONNX = (
    Path(__file__).resolve().parents[2] / "services/recognizer/perception/weights/sponge_yolo11n.onnx"
)


def _run_folder(root: Path, **metrics: object) -> Path:
    """A finished training's --out folder: just the metrics.json `install` reads."""
    run = root / "runs" / "detector" / "stage"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps(metrics))
    return run


def test_install_finds_a_relative_dataset_from_another_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Older metrics.json files store --data as given (runs/detector/synth/data.yaml): resolved
    against the folders above the run, wherever install is started from."""
    assert (
        perception_main(
            ["detector", "synth", "--out", str(tmp_path / "runs/detector/synth"), "--count", "3"]
            + ["--width", "160", "--height", "120", "--no-progress"]
        )
        == 0
    )
    run = _run_folder(
        tmp_path,
        config={"data": "runs/detector/synth/data.yaml", "imgsz": 320},
        weights=str(tmp_path / "best.pt"),
        onnx=str(COMMITTED_ONNX),
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    target = tmp_path / "weights"
    assert perception_main(["detector", "install", "--run", str(run), "--target", str(target)]) == 0
    installed = json.loads((target / "sponge_yolo11n.json").read_text())
    assert installed["config"]["data"] == str(tmp_path / "runs/detector/synth/data.yaml")
    assert installed["dataset"]["count"] == 3 and "onnx_test" in installed
    assert (target / "sponge_yolo11n.onnx").stat().st_size == COMMITTED_ONNX.stat().st_size


def test_install_checks_everything_before_copying_anything(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _run_folder(
        tmp_path,
        config={"data": "runs/detector/synth/data.yaml", "imgsz": 320},
        weights=str(tmp_path / "best.pt"),
        onnx=str(COMMITTED_ONNX),
    )
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "weights"
    assert perception_main(["detector", "install", "--run", str(run), "--target", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("teleop detector install: dataset file") and "nothing was installed" in err
    assert not target.exists()  # the ONNX model used to be copied before the crash


def test_install_refuses_a_run_without_an_onnx_export(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Run time loads sponge_yolo11n.onnx: a copied .pt never ran, yet its metrics replaced the JSON."""
    (tmp_path / "data.yaml").write_text("path: .\ntrain: images/train\n")
    pt = tmp_path / "best.pt"
    pt.write_bytes(b"a checkpoint")
    run = _run_folder(
        tmp_path,
        config={"data": str(tmp_path / "data.yaml"), "imgsz": 320, "export_onnx": False},
        weights=str(pt),
        onnx=None,
    )
    target = tmp_path / "weights"
    target.mkdir()
    (target / "sponge_yolo11n.json").write_text("{}")
    assert perception_main(["detector", "install", "--run", str(run), "--target", str(target)]) == 2
    assert "no ONNX export" in capsys.readouterr().err
    assert sorted(p.name for p in target.iterdir()) == ["sponge_yolo11n.json"]
    assert (target / "sponge_yolo11n.json").read_text() == "{}"


def test_a_model_ultralytics_would_download_is_refused(
    tmp_path: Path, no_network: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    from services.recognizer.perception.training.train import DetectorJobError, check_model

    data = tmp_path / "data.yaml"
    data.write_text("train: images\n")
    for model in ("yolo11n", "nothere.yaml", "yolo11n.onnx"):
        rc = perception_main(
            ["detector", "train", "--data", str(data), "--model", model, "--out", str(tmp_path)]
        )
        assert rc == 2 and "nothing is downloaded here" in capsys.readouterr().err
    assert no_network == []
    check_model("yolo11n.yaml")  # ultralytics' yolo11.yaml at scale n
    check_model("yolov8s.yaml")
    with pytest.raises(FileNotFoundError, match="not found"):
        check_model(str(tmp_path / "missing.pt"))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DetectorJobError, match="expected a .pt"):
        check_model(str(tmp_path / "notes.txt"))


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (
            ["--synth-count", "2"],
            "synth_count (flag --synth-count): Input should be greater than or equal to 3",
        ),
        (
            ["--synth-count", "-5"],
            "synth_count (flag --synth-count): Input should be greater than or equal to 3",
        ),
        (["--conf-eval", "2"], "conf_eval (flag --conf-eval): Input should be less than or equal to 1"),
    ],
)
def test_eval_flags_are_checked_before_any_work(
    flags: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert perception_main(["detector", "eval", *flags]) == 2
    assert words in capsys.readouterr().err


def test_eval_names_a_missing_dataset_or_weights(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert perception_main(["detector", "eval", "--data", str(tmp_path / "missing.yaml")]) == 2
    assert (
        capsys.readouterr().err
        == f"teleop detector eval: dataset file {tmp_path / 'missing.yaml'} not found\n"
    )
    for weights, words in ((tmp_path / "none.onnx", "does not exist"), (tmp_path / "w.txt", ".onnx or .pt")):
        rc = perception_main(["detector", "eval", "--backend", "yolo", "--weights", str(weights)])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("teleop detector: invalid PerceptionSettings") and words in err
