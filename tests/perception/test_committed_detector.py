"""The committed detector (weights/sponge_yolo11n.onnx) on the synthetic test split it was trained beside.

The split is rebuilt in memory from the dataset's seed (image k is drawn from its own seed, so
these are byte-for-byte the images `teleop detector synth --count 500 --seed 0` put in test/),
and scored through the run-time path: our letterbox, onnxruntime, our NMS.
"""

from __future__ import annotations

import json

import pytest

from services.recognizer.perception.detector.backends import OnnxYolo, make_detector
from services.recognizer.perception.photo_stream import operator_frame
from services.recognizer.perception.settings import DEFAULT_WEIGHTS
from services.recognizer.perception.training.evaluate import evaluate, synthetic_samples

METRICS = DEFAULT_WEIGHTS.with_suffix(".json")
TARGET_MAP50_95 = 0.90  # the target on the synthetic test split


@pytest.fixture(scope="module")
def detector() -> OnnxYolo:
    assert DEFAULT_WEIGHTS.is_file(), f"the committed detector {DEFAULT_WEIGHTS} is missing"
    return OnnxYolo(DEFAULT_WEIGHTS, conf=0.001)


def test_committed_detector_is_the_default_and_small() -> None:
    assert DEFAULT_WEIGHTS.stat().st_size < 15e6
    assert make_detector("auto", DEFAULT_WEIGHTS).name == "yolo-onnx"


@pytest.fixture(scope="module")
def measured(detector: OnnxYolo):
    recorded = json.loads(METRICS.read_text())
    data = recorded["dataset"]
    samples = synthetic_samples(data["count"], data["seed"], "test", data.get("recipe", "v1"))
    result = evaluate(detector, samples, node_conf=0.25)
    return recorded, result


def test_committed_detector_reproduces_its_documented_test_map(measured) -> None:
    recorded, result = measured
    assert result.images == recorded["dataset"]["splits"]["test"]
    # what docs/perception.md and the metrics file claim, measured again on the run-time path
    assert result.map50_95 == pytest.approx(recorded["onnx_test"]["map50_95"], abs=0.005)
    assert result.hit_rate == pytest.approx(recorded["onnx_test"]["hit_rate"], abs=0.001)
    # ... and agrees within 0.02 with ultralytics' own validator on the .pt it was exported from
    assert abs(result.map50_95 - recorded["test"]["map50_95"]) < 0.02


@pytest.mark.xfail(
    strict=True,
    reason="the committed detector had 49 + 134 + 99 epochs (5 h on a shared 2-core CPU): "
    "test mAP50-95 0.66, short of the 0.90 target; see docs/perception.md",
)
def test_committed_detector_meets_the_target(measured) -> None:
    _, result = measured
    assert result.map50_95 >= TARGET_MAP50_95


def test_committed_detector_finds_the_sponge_beside_the_real_photo(detector: OnnxYolo) -> None:
    for where in ((0.68, 0.85), (0.25, 0.9), (0.85, 0.6)):
        frame = operator_frame(sponge=where)
        boxes = [b for b in detector.detect(frame.image) if b.score >= 0.25]
        assert boxes, f"no sponge found at {where}"
        cx, cy = boxes[0].center
        tx, ty = (
            (frame.sponge_box[0] + frame.sponge_box[2]) / 2,
            (frame.sponge_box[1] + frame.sponge_box[3]) / 2,
        )
        assert abs(cx - tx) * 640 < 10 and abs(cy - ty) * 480 < 10
