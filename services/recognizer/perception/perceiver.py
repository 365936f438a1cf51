"""One camera frame -> the 8 graph nodes: MediaPipe Pose and the object detector, concurrently.

    with Perceiver(PerceptionSettings()) as perceiver:
        result = perceiver.process(image_bgr, seq=0, capture_time=time.time())
        observation = to_observation(result, session="default")

Pose runs in the calling thread and detection in one worker thread; both spend their time in
native code that releases the GIL, so with a free core a frame costs about max(pose, detect)
rather than their sum (on a loaded machine, where the two share about one core, it is nearer
the sum: hence the stride below). Each stage uses one thread (torch / onnxruntime), which on two cores is as fast as more and
avoids oversubscription.

With `detect_every` k > 1 the detector runs on every k-th frame and its result is reused in
between: the sponge lies on the table and moves little, and the object node is only its box
centre. A detection that finds nothing clears the box (the reused frames get NaN too), and a
result is never reused once it is older than `detect_max_age_s` (capture time to capture time)
or when capture times go backwards: that frame is detected afresh whatever the stride. Each
result says how old its box is (`object_age_frames`, and `timings_ms["object_age"]` in ms;
0 = detected on this very frame).

The object node is the box `selection.BoxSelector` chooses among all the detector's boxes of the
target class scoring `conf` or more (`box_select="track"`, the default: a small tracker with
size, table, hand and jump-gate rules, fed the pose of the latest frame), or the most confident
one (`box_select="score"`). It runs once per detection, so frames that reuse one cost nothing. A box scoring under
`object_min_confidence` stays the box (`object_box`, its score in `confidence[7]`: the console
shows it) but its node is NaN: the recognizer's window treats it as missing, with the same
fill-forward policy as training (preprocess.fill_missing), and `teleop extract` writes the same.

With `detect_async` the frame does not wait for the detector: a detection is sent off (every
k-th frame, when none is in flight) and its result is picked up by the first frame after it
finished, so the box is a frame or two older and no frame's latency includes a whole detection.
The max age still holds: a frame whose last result is too old waits for a fresh one. Frames
that cannot be used are counted in `rejections`, never raised by `process_frame`.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from services.recognizer.perception.detector.backends import Box, Detector, make_detector
from services.recognizer.perception.frames import FrameError, RejectionCounter, check_image, decode_frame
from services.recognizer.perception.pose import PoseEstimator
from services.recognizer.perception.selection import BoxSelector, SelectionConfig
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
    object_box: tuple[float, float, float, float] | None  # normalised x1, y1, x2, y2 (also when
    # its score is under object_min_confidence and the object node is NaN)
    timings_ms: dict[str, float] = field(default_factory=dict)
    person: bool = False
    detector_ran: bool = True
    object_age_frames: int | None = None  # frames since the box was detected (0 = this frame); None: no box

    @property
    def object_found(self) -> bool:
        return self.object_box is not None


@dataclass(frozen=True)
class _Detection:
    box: Box | None  # the object node's box (selected); None: none found or none accepted
    capture_time: float  # of the frame it was run on
    frame: int  # index of that frame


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
        self._frame = 0  # index of the next frame
        self._result: _Detection | None = None  # the last detection collected (its box may be None)
        self._pending: tuple[Future[tuple[list[Box], float]], float, int] | None = None
        self.selector: BoxSelector | None = (
            BoxSelector(
                SelectionConfig(
                    max_area=s.select_max_area,
                    above_shoulders=s.select_above_shoulders,
                    max_speed=s.select_max_speed,
                    confirm=s.select_confirm,
                    coast_s=s.select_coast_s,
                    rules=frozenset(s.select_rules),
                )
            )
            if s.box_select == "track"
            else None
        )
        self._pose_nodes: np.ndarray | None = None  # the latest frame's pose, for the selector
        self._last_submit: int | None = None  # frame index last sent to the detector
        self.rejections = RejectionCounter(log)
        self._closed = False
        log.info(
            "perception: MediaPipe Pose (full, video mode) + %s detector, detect every %d frame(s)%s "
            "(a result reused up to %.2f s), object box by %s",
            getattr(detector, "name", type(detector).__name__),
            s.detect_every,
            ", in the background" if s.detect_async else "",
            s.detect_max_age_s,
            f"track ({', '.join(sorted(s.select_rules))})" if s.box_select == "track" else "top score",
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
        s = self.settings
        idx = self._frame
        self._frame += 1
        detect_ms = 0.0
        if s.detect_async and self._pending is not None and self._pending[0].done():
            detect_ms += self._collect()
        submitted = False
        if self._pending is None and (self._stride_due(idx) or not self._usable(capture_time)):
            self._submit(image_bgr, capture_time, idx)
            submitted = True
        pose_nodes, pose_conf = self.pose.process(image_bgr)
        self._pose_nodes = pose_nodes
        pose_ms = (time.perf_counter() - t0) * 1000
        if not s.detect_async and self._pending is not None:
            detect_ms += self._collect()
        if not self._usable(capture_time):
            # never reuse a result past its age: wait for the detection in flight, and if that one
            # is too old as well (background mode only), detect this frame and wait for it
            if self._pending is not None:
                detect_ms += self._collect()
            if not self._usable(capture_time):
                self._submit(image_bgr, capture_time, idx)
                submitted = True
                detect_ms += self._collect()
        r = self._result
        assert r is not None
        best = r.box
        nodes = np.full((N_NODES, 2), np.nan, np.float32)
        conf = np.full(N_NODES, np.nan, np.float32)
        nodes[:OBJECT_NODE], conf[:OBJECT_NODE] = pose_nodes, pose_conf
        if best is not None:
            conf[OBJECT_NODE] = best.score
            if best.score >= s.object_min_confidence:  # else: the box is shown, the graph gets NaN
                nodes[OBJECT_NODE] = best.center
        total_ms = (time.perf_counter() - t0) * 1000
        timings = {"pose": pose_ms, "detect": detect_ms, "total": total_ms}
        if best is not None:
            timings["object_age"] = (capture_time - r.capture_time) * 1000
        return PerceptionResult(
            seq=seq,
            capture_time=capture_time,
            nodes=nodes,
            confidence=conf,
            object_box=best.as_tuple() if best is not None else None,
            timings_ms=timings,
            person=bool(np.isfinite(pose_conf).any()),
            detector_ran=submitted,
            object_age_frames=idx - r.frame if best is not None else None,
        )

    def _stride_due(self, idx: int) -> bool:
        return self._last_submit is None or idx - self._last_submit >= self.settings.detect_every

    def _usable(self, capture_time: float) -> bool:
        """The last result may stand for this frame: there is one, not older than the max age, not from the future."""
        r = self._result
        return r is not None and 0.0 <= capture_time - r.capture_time <= self.settings.detect_max_age_s

    def _submit(self, image_bgr: np.ndarray, capture_time: float, idx: int) -> None:
        assert self._pending is None
        self._pending = (self._pool.submit(self._detect, image_bgr), capture_time, idx)
        self._last_submit = idx

    def _collect(self) -> float:
        """Wait for the detection in flight and keep its result; its run time, ms."""
        assert self._pending is not None
        future, capture_time, idx = self._pending
        self._pending = None
        boxes, ms = future.result()
        if self.selector is not None:
            box = self.selector.update(boxes, capture_time, self._pose_nodes)
        else:
            box = max(boxes, key=lambda b: b.score) if boxes else None
        self._result = _Detection(box, capture_time, idx)
        return ms

    def _detect(self, image_bgr: np.ndarray) -> tuple[list[Box], float]:
        """Every box of the target class scoring `conf` or more, and the run time, ms.

        The floor is applied here, not only inside a backend: the colour backend has no score
        floor of its own, and an injected detector may not either, yet `conf` holds for all.
        """
        t0 = time.perf_counter()
        s = self.settings
        boxes = [b for b in self.detector.detect(image_bgr) if b.cls == s.target_class and b.score >= s.conf]
        return boxes, (time.perf_counter() - t0) * 1000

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
