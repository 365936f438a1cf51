"""The Perceiver: 8 nodes per frame in NODE_NAMES order, detection on its own thread, every-k-th detection, wire form."""

from __future__ import annotations

import argparse
import threading
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from services.recognizer.perception.detector.backends import Box, ColorDetector, OnnxYolo
from services.recognizer.perception.frames import FrameError
from services.recognizer.perception.perceiver import Perceiver, to_observation
from services.recognizer.perception.photo_stream import operator_frame
from services.recognizer.perception.settings import DEFAULT_WEIGHTS, PerceptionSettings
from shared.codec import decode, encode
from shared.schemas import Observation
from shared.settings import SettingsError, add_settings_arguments, load_settings


class CountingColor(ColorDetector):
    """The real colour detector, noting which thread ran it and how often."""

    def __init__(self) -> None:
        super().__init__()
        self.threads: list[str] = []

    def detect(self, image: np.ndarray) -> list[Box]:
        self.threads.append(threading.current_thread().name)
        return super().detect(image)


class CountingOnnx(OnnxYolo):
    """The committed ONNX detector, counting its calls."""

    def __init__(self) -> None:
        super().__init__(DEFAULT_WEIGHTS)
        self.calls = 0

    def detect(self, image: np.ndarray) -> list[Box]:
        self.calls += 1
        return super().detect(image)


@pytest.fixture(scope="module")
def onnx_detector() -> Iterator[CountingOnnx]:
    assert DEFAULT_WEIGHTS.is_file(), f"the committed detector {DEFAULT_WEIGHTS} is missing"
    yield CountingOnnx()


def stride_perceiver(det: CountingOnnx, k: int, max_age_s: float = 0.25) -> Perceiver:
    det.calls = 0
    return Perceiver(PerceptionSettings(detect_every=k, detect_max_age_s=max_age_s), detector=det)


def test_nodes_in_order_with_object_centre_and_wire_round_trip() -> None:
    frame = operator_frame()
    with Perceiver(PerceptionSettings(backend="color")) as p:
        for i in range(3):
            r = p.process(frame.image, i, 100.0 + i)
    assert r.nodes.shape == (8, 2) and r.nodes.dtype == np.float32
    assert r.confidence.shape == (8,) and r.confidence.dtype == np.float32
    assert np.isfinite(r.nodes).all() and r.person
    box = frame.sponge_box
    assert np.allclose(r.nodes[7], ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2), atol=0.01)
    assert r.object_box is not None and np.allclose(r.object_box, box, atol=0.01)
    assert set(r.timings_ms) == {"pose", "detect", "total", "object_age"}
    assert r.timings_ms["object_age"] == 0.0 and r.object_age_frames == 0 and r.detector_ran
    assert r.timings_ms["total"] >= max(r.timings_ms["pose"], r.timings_ms["detect"]) - 0.5
    obs = to_observation(r, "default", dropped=4, truth=2)
    back = decode(encode(obs), Observation)
    assert back.seq == 2 and back.frame_time == 102.0 and back.dropped_frames == 4 and back.truth == 2
    assert back.source == "perception" and np.array_equal(back.nodes, r.nodes, equal_nan=True)
    assert back.object_box == pytest.approx(r.object_box)


def test_detector_runs_on_its_own_thread() -> None:
    det = CountingColor()
    with Perceiver(PerceptionSettings(backend="color"), detector=det) as p:
        p.process(operator_frame().image, 0, 0.0)
    assert det.threads and all(name.startswith("perception-detect") for name in det.threads)
    assert threading.current_thread().name not in det.threads


def test_detect_every_k_carries_the_box() -> None:
    det = CountingColor()
    frames = [operator_frame(dx=3.0 * i, sponge=(0.6 + 0.02 * i, 0.85)) for i in range(7)]
    with Perceiver(PerceptionSettings(backend="color", detect_every=3), detector=det) as p:
        results = [p.process(f.image, i, 0.03 * i) for i, f in enumerate(frames)]
    assert [r.detector_ran for r in results] == [True, False, False, True, False, False, True]
    assert len(det.threads) == 3
    assert np.array_equal(results[1].nodes[7], results[0].nodes[7])  # carried, though the sponge moved
    assert np.array_equal(results[2].object_box, results[0].object_box)
    assert results[3].nodes[7, 0] > results[0].nodes[7, 0] + 0.04  # re-detected where it went
    assert results[1].timings_ms["detect"] == 0.0
    assert [r.object_age_frames for r in results] == [0, 1, 2, 0, 1, 2, 0]


def test_stride_reuses_the_onnx_box_and_says_how_old_it_is(onnx_detector: CountingOnnx) -> None:
    frames = [operator_frame(dx=3.0 * i, sponge=(0.55 + 0.03 * i, 0.85)) for i in range(7)]
    with stride_perceiver(onnx_detector, 3) as p:
        results = [p.process(f.image, i, 100.0 + 0.05 * i) for i, f in enumerate(frames)]
    assert onnx_detector.calls == 3
    assert [r.detector_ran for r in results] == [True, False, False, True, False, False, True]
    assert [r.object_age_frames for r in results] == [0, 1, 2, 0, 1, 2, 0]
    ages = [r.timings_ms["object_age"] for r in results]
    assert ages == pytest.approx([0, 50, 100, 0, 50, 100, 0], abs=1e-3)
    for i in (1, 2, 4, 5):
        ref = results[3 * (i // 3)]
        assert results[i].object_box == ref.object_box and np.array_equal(results[i].nodes[7], ref.nodes[7])
        assert results[i].timings_ms["detect"] == 0.0
    for i in (0, 3, 6):  # fresh boxes sit on the sponge of their own frame
        truth = frames[i].sponge_box
        assert np.allclose(results[i].object_box, truth, atol=0.03), (i, results[i].object_box, truth)
    # the pose nodes are fresh on every frame, reused box or not
    assert not np.array_equal(results[2].nodes[:7], results[0].nodes[:7])


def test_a_detection_that_finds_nothing_clears_the_box(onnx_detector: CountingOnnx) -> None:
    with_sponge = operator_frame().image
    # a bare grey table: nothing sponge-like at all (the astronaut photo without its sponge is
    # not that: the committed detector scores 0.33 on a region at the top of it, docs/perception.md)
    empty = np.full_like(with_sponge, 128)
    assert onnx_detector.detect(empty) == []
    onnx_detector.calls = 0
    seq = [with_sponge, with_sponge, empty, empty, with_sponge, with_sponge]
    with stride_perceiver(onnx_detector, 2) as p:
        results = [p.process(f, i, 10.0 + 0.04 * i) for i, f in enumerate(seq)]
    found = [r.object_found for r in results]
    assert found == [True, True, False, False, True, True]
    for r in results[2:4]:
        assert np.isnan(r.nodes[7]).all() and np.isnan(r.confidence[7]) and r.object_age_frames is None
        assert "object_age" not in r.timings_ms
    assert onnx_detector.calls == 3


def test_a_box_older_than_max_age_is_detected_afresh(onnx_detector: CountingOnnx) -> None:
    frame = operator_frame().image
    with stride_perceiver(onnx_detector, 3, max_age_s=0.1) as p:
        slow = [p.process(frame, i, 5.0 + 0.15 * i) for i in range(4)]  # 0.15 s apart: every box too old
        assert [r.detector_ran for r in slow] == [True] * 4
        assert all(r.object_age_frames == 0 for r in slow)
        back = p.process(frame, 4, 1.0)  # capture time went backwards: no reuse either
        assert back.detector_ran
        fast = [p.process(frame, 5 + i, 1.0 + 0.04 * (i + 1)) for i in range(3)]
    assert [r.detector_ran for r in fast] == [False, False, True]
    assert fast[1].timings_ms["object_age"] == pytest.approx(80.0, abs=1e-3)
    assert onnx_detector.calls == 6


def test_stride_settings_from_env_and_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELEOP_PERCEPTION_DETECT_EVERY", "4")
    assert load_settings(PerceptionSettings).detect_every == 4
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser, PerceptionSettings, "perception")
    args = parser.parse_args(["--detect-every", "2", "--detect-max-age-s", "0.5"])
    s = load_settings(PerceptionSettings, args)
    assert (s.detect_every, s.detect_max_age_s) == (2, 0.5)
    with pytest.raises(SettingsError, match="detect_every"):
        load_settings(PerceptionSettings, parser.parse_args(["--detect-every", "0"]))


def test_no_object_gives_nan_node() -> None:
    with Perceiver(PerceptionSettings(backend="color")) as p:
        r = p.process(operator_frame(sponge=None).image, 0, 0.0)
    assert np.isnan(r.nodes[7]).all() and np.isnan(r.confidence[7]) and r.object_box is None
    assert np.isfinite(r.nodes[:2]).all()


def test_bad_image_and_closed_perceiver() -> None:
    p = Perceiver(PerceptionSettings(backend="color"))
    with pytest.raises(FrameError, match="dtype float32"):
        p.process(np.zeros((480, 640, 3), np.float32), 0, 0.0)
    p.close()
    p.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        p.process(np.zeros((480, 640, 3), np.uint8), 0, 0.0)


class GatedOnnx(CountingOnnx):
    """The committed ONNX detector, held back until `gate` is set (to see frames not wait for it)."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gate.set()
        self.finished = threading.Event()

    def detect(self, image: np.ndarray) -> list[Box]:
        self.finished.clear()
        assert self.gate.wait(30), "gate never opened"
        boxes = super().detect(image)
        self.finished.set()
        return boxes


def test_background_detection_never_holds_a_frame_back() -> None:
    det = GatedOnnx()
    frame = operator_frame()
    settings = PerceptionSettings(detect_every=1, detect_async=True, detect_max_age_s=0.25)
    with Perceiver(settings, detector=det) as p:
        first = p.process(frame.image, 0, 50.0)  # nothing detected yet: this one has to wait
        assert first.detector_ran and first.object_age_frames == 0 and first.object_found
        assert np.allclose(first.object_box, frame.sponge_box, atol=0.03)
        det.gate.clear()  # the detector now blocks
        second = p.process(frame.image, 1, 50.04)  # sent off, answered from frame 0 without waiting
        assert second.detector_ran and second.object_age_frames == 1
        assert second.timings_ms["object_age"] == pytest.approx(40.0, abs=1e-3)
        assert second.object_box == first.object_box and second.timings_ms["detect"] == 0.0
        third = p.process(frame.image, 2, 50.08)  # still in flight: nothing new is sent
        assert not third.detector_ran and third.object_age_frames == 2
        det.gate.set()
        assert det.finished.wait(30)
        fourth = p.process(frame.image, 3, 50.12)  # picks up frame 1's result, sends frame 3
        assert fourth.detector_ran and fourth.object_age_frames == 2 and fourth.timings_ms["detect"] > 0
        late = p.process(frame.image, 4, 51.0)  # every result is too old: waits for a fresh one
        assert late.object_age_frames == 0 and late.timings_ms["object_age"] == 0.0
    assert det.calls == 4  # frames 0, 1, 3, 4


class _StillPose:
    """A pose stage that costs nothing: these tests are about the object node."""

    def process(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.full((7, 2), 0.5, np.float32), np.ones(7, np.float32)

    def close(self) -> None:
        pass


class _Scores:
    name = "fixed"

    def __init__(self, *boxes: Box) -> None:
        self.boxes = list(boxes)

    def detect(self, image: np.ndarray) -> list[Box]:
        return list(self.boxes)


def test_the_score_floor_holds_for_every_backend() -> None:
    """`conf` is the perceiver's floor, not only the YOLO decoder's: the colour backend had none."""
    image = np.full((480, 640, 3), (70, 105, 140), np.uint8)
    weak = _Scores(Box(0.1, 0.1, 0.2, 0.2, 0.1), Box(0.5, 0.5, 0.6, 0.6, 0.9, cls=1))
    for conf, found in ((0.25, False), (0.05, True)):
        s = PerceptionSettings(
            backend="color", detect_every=1, conf=conf, box_select="score", object_min_confidence=0.0
        )
        with Perceiver(s, detector=weak, pose=_StillPose()) as p:
            r = p.process(image, 0, 0.0)
        assert r.object_found is found and bool(np.isfinite(r.nodes[7]).all()) is found
        if found:
            assert r.confidence[7] == pytest.approx(0.1)  # the other class's 0.9 box never counts
    # the real colour backend on a thin yellow stripe: one large, sparse blob scoring under 0.25
    cv2.line(image, (100, 100), (400, 400), (0, 220, 240), 14)
    with Perceiver(PerceptionSettings(backend="color", detect_every=1), pose=_StillPose()) as p:
        assert 0 < p.detector.detect(image)[0].score < 0.25
        r = p.process(image, 0, 0.0)
    assert not r.object_found and np.isnan(r.nodes[7]).all() and np.isnan(r.confidence[7])


def test_a_low_confidence_object_node_is_missing_for_the_graph_but_its_box_is_kept() -> None:
    """Issue 24 item 3: under object_min_confidence the node is NaN (the window's missing-node
    policy takes over), while the box and its score still reach the Observation (console)."""
    image = np.full((480, 640, 3), (70, 105, 140), np.uint8)
    weak = _Scores(Box(0.4, 0.6, 0.5, 0.7, 0.3))
    for floor, trusted in ((0.4, False), (0.25, True)):
        s = PerceptionSettings(backend="color", detect_every=1, object_min_confidence=floor)
        with Perceiver(s, detector=weak, pose=_StillPose()) as p:
            r = p.process(image, 0, 0.0)
        assert r.object_found and r.object_box == pytest.approx((0.4, 0.6, 0.5, 0.7))
        assert r.confidence[7] == pytest.approx(0.3)
        assert bool(np.isfinite(r.nodes[7]).all()) is trusted
        obs = decode(encode(to_observation(r, "default")), Observation)
        assert obs.object_box is not None and obs.confidence[7] == pytest.approx(0.3)
        assert bool(np.isfinite(obs.nodes[7]).all()) is trusted
