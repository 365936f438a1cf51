"""The Perceiver: 8 nodes per frame in NODE_NAMES order, detection on its own thread, every-k-th detection, wire form."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from services.recognizer.perception.detector.backends import Box, ColorDetector
from services.recognizer.perception.frames import FrameError
from services.recognizer.perception.perceiver import Perceiver, to_observation
from services.recognizer.perception.photo_stream import operator_frame
from services.recognizer.perception.settings import PerceptionSettings
from shared.codec import decode, encode
from shared.schemas import Observation


class CountingColor(ColorDetector):
    """The real colour detector, noting which thread ran it and how often."""

    def __init__(self) -> None:
        super().__init__()
        self.threads: list[str] = []

    def detect(self, image: np.ndarray) -> list[Box]:
        self.threads.append(threading.current_thread().name)
        return super().detect(image)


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
    assert set(r.timings_ms) == {"pose", "detect", "total"}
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
        results = [p.process(f.image, i, float(i)) for i, f in enumerate(frames)]
    assert [r.detector_ran for r in results] == [True, False, False, True, False, False, True]
    assert len(det.threads) == 3
    assert np.array_equal(results[1].nodes[7], results[0].nodes[7])  # carried, though the sponge moved
    assert np.array_equal(results[2].object_box, results[0].object_box)
    assert results[3].nodes[7, 0] > results[0].nodes[7, 0] + 0.04  # re-detected where it went
    assert results[1].timings_ms["detect"] == 0.0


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
