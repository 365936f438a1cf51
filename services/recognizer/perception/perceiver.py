"""One camera frame -> the 8 graph nodes: MediaPipe Pose and the object detector, concurrently.

    with Perceiver(PerceptionSettings()) as perceiver:
        result = perceiver.process(image_bgr, seq=0, capture_time=time.time())
        observation = to_observation(result, session="default")

Pose runs in the calling thread and detection in one worker thread; both spend their time in
native code that releases the GIL, so a frame costs about max(pose, detect) rather than their
sum. Each stage uses one thread (torch / onnxruntime), which on two cores is as fast as more and
avoids oversubscription. With `detect_every` k > 1 the detector runs on every k-th frame and its
box is carried in between. Frames that cannot be used are counted in `rejections`, never raised
by `process_frame`.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from services.recognizer.perception.detector.backends import Box, Detector, make_detector
from services.recognizer.perception.frames import FrameError, RejectionCounter, check_image, decode_frame
from services.recognizer.perception.pose import PoseEstimator
from services.recognizer.perception.settings import PerceptionSettings
from shared.schemas import N_NODES, Frame, Observation

log = logging.getLogger(__name__)
OBJECT_NODE = N_NODES - 1


@dataclass
class PerceptionResult:
    """What perception made of one frame. NaN in `nodes` means "not detected"."""

    seq: int
    capture_time: float
    nodes: np.ndarray  # float32 [8, 2], normalised image x, y
    confidence: np.ndarray  # float32 [8]: landmark visibility, detector score; NaN where nothing reported
    object_box: tuple[float, float, float, float] | None  # normalised x1, y1, x2, y2
    timings_ms: dict[str, float] = field(default_factory=dict)
    person: bool = False
    detector_ran: bool = True

    @property
    def object_found(self) -> bool:
        return self.object_box is not None


class Perceiver:
    """Pose + object detector over single frames; a context manager that owns one worker thread."""

    def __init__(
        self,
        settings: PerceptionSettings | None = None,
        detector: Detector | None = None,
        pose: PoseEstimator | None = None,
    ) -> None:
        self.settings = s = settings or PerceptionSettings()
        if detector is None:
            detector = make_detector(
                s.backend, s.weights, s.conf, s.imgsz, s.threads, s.color_low, s.color_high, s.color_min_area
            )
        self.detector = detector
        self.pose = pose or PoseEstimator(
            s.visibility_floor, s.drop_outside, s.pose_detection_confidence, s.pose_tracking_confidence
        )
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="perception-detect")
        self._count = 0
        self._carried: Box | None = None
        self.rejections = RejectionCounter(log)
        self._closed = False
        log.info(
            "perception: MediaPipe Pose (full, video mode) + %s detector, detect every %d frame(s)",
            getattr(detector, "name", type(detector).__name__),
            s.detect_every,
        )

    # ------------------------------------------------------------------ frames

    def process_frame(
        self, frame: Frame, expect_size: tuple[int, int] | None = None
    ) -> PerceptionResult | None:
        """Decode and process a wire Frame; None (counted and logged in `rejections`) if it is unusable."""
        try:
            image = decode_frame(frame, expect_size)
        except FrameError as exc:
            self.rejections.reject(exc)
            return None
        return self.process(image, frame.seq, frame.capture_time)

    def process(self, image_bgr: np.ndarray, seq: int, capture_time: float) -> PerceptionResult:
        """Nodes of one HxWx3 uint8 BGR image; raises FrameError for an image of the wrong kind."""
        if self._closed:
            raise RuntimeError("Perceiver is closed")
        check_image(image_bgr)
        t0 = time.perf_counter()
        run_detector = self._count % self.settings.detect_every == 0
        self._count += 1
        future = self._pool.submit(self._detect, image_bgr) if run_detector else None
        pose_nodes, pose_conf = self.pose.process(image_bgr)
        pose_ms = (time.perf_counter() - t0) * 1000
        if future is not None:
            self._carried, detect_ms = future.result()
        else:
            detect_ms = 0.0
        best = self._carried
        nodes = np.full((N_NODES, 2), np.nan, np.float32)
        conf = np.full(N_NODES, np.nan, np.float32)
        nodes[:OBJECT_NODE], conf[:OBJECT_NODE] = pose_nodes, pose_conf
        if best is not None:
            nodes[OBJECT_NODE] = best.center
            conf[OBJECT_NODE] = best.score
        total_ms = (time.perf_counter() - t0) * 1000
        return PerceptionResult(
            seq=seq,
            capture_time=capture_time,
            nodes=nodes,
            confidence=conf,
            object_box=best.as_tuple() if best is not None else None,
            timings_ms={"pose": pose_ms, "detect": detect_ms, "total": total_ms},
            person=bool(np.isfinite(pose_conf).any()),
            detector_ran=run_detector,
        )

    def _detect(self, image_bgr: np.ndarray) -> tuple[Box | None, float]:
        t0 = time.perf_counter()
        boxes = [b for b in self.detector.detect(image_bgr) if b.cls == self.settings.target_class]
        best = max(boxes, key=lambda b: b.score) if boxes else None
        return best, (time.perf_counter() - t0) * 1000

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._pool.shutdown(wait=True)
        self.pose.close()

    def __enter__(self) -> Perceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def to_observation(
    result: PerceptionResult,
    session: str,
    seq: int | None = None,
    frame_time: float | None = None,
    dropped: int = 0,
    truth: int | None = None,
) -> Observation:
    """The wire Observation of a result (seq and frame time default to the result's)."""
    return Observation(
        session=session,
        seq=result.seq if seq is None else seq,
        frame_time=result.capture_time if frame_time is None else frame_time,
        nodes=result.nodes,
        confidence=result.confidence,
        object_box=result.object_box,
        source="perception",
        timings_ms=dict(result.timings_ms),
        truth=truth,
        dropped_frames=dropped,
    )
