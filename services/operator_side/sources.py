"""What the operator side can stream: keypoint sources (synthetic operator, recorded session)
publish Observations directly; image sources (video file, image folder, camera) publish JPEG
Frames for the recognizer's perception. All are plain iterators; pacing is the service's job.
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.operator_side.settings import OperatorSettings
from shared.image_files import IMAGE_SUFFIXES, image_files
from shared.schemas import ACTION_CLASSES

log = logging.getLogger(__name__)

#: Native frame rates a video or a session file is played at; outside this (0 when a container
#: does not say, a bogus 1000, a session saved with fps=1e6 that streamed at 18 kHz) it plays
#: at DEFAULT_VIDEO_FPS unless --fps is given.
VIDEO_FPS_RANGE = (1.0, 120.0)
DEFAULT_VIDEO_FPS = 20.0


class SourceError(ValueError):
    """A source that cannot be opened; the message names the path or setting."""


def playing_fps(what: str, native: float, explicit: float | None) -> float:
    """The rate a source with a rate of its own plays at: --fps when given, else its own when
    plausible (VIDEO_FPS_RANGE), else DEFAULT_VIDEO_FPS with a warning naming `what`."""
    lo, hi = VIDEO_FPS_RANGE
    if explicit:
        return explicit
    if lo <= native <= hi:  # (False for NaN)
        return native
    log.warning(
        "%s reports %g fps, outside %g-%g: playing it at %g fps (give --fps to choose)",
        what,
        native,
        lo,
        hi,
        DEFAULT_VIDEO_FPS,
    )
    return DEFAULT_VIDEO_FPS


@dataclass
class KeypointItem:
    nodes: np.ndarray  # float32 [8, 2], NaN = not detected
    label: int | None
    confidence: np.ndarray | None = None


@dataclass
class ImageItem:
    image: np.ndarray  # BGR uint8
    label: int | None = None


def parse_script(text: str):
    """'demo' or 'idle:3,stab:5,idle:2' -> list of Segment."""
    from services.operator_side.synthetic import DEMO_SCRIPT, Segment

    if text.strip() == "demo":
        return list(DEMO_SCRIPT)
    segments = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        m = re.fullmatch(r"([a-z]+):([0-9]*\.?[0-9]+)", part)
        if not m:
            raise SourceError(f"script segment {part!r}: expected ACTION:SECONDS, e.g. stab:5")
        action = None if m.group(1) == "idle" else m.group(1)
        if action is not None and action not in ACTION_CLASSES:  # Segment's own error says "None"
            raise SourceError(
                f"script segment {part!r}: unknown action {action!r}; expected one of idle, "
                + ", ".join(ACTION_CLASSES)
            )
        try:
            segments.append(Segment(action, float(m.group(2))))
        except ValueError as exc:
            raise SourceError(f"script segment {part!r}: {exc}") from None
    if not segments:
        raise SourceError("script is empty")
    return segments


class Source:
    kind: str = "keypoints"  # or "images"
    fps: float = 20.0
    observation_source: str = "synthetic"
    name: str = "source"  # what the user gave, for messages: "video file kitchen.mp4"

    def items(self) -> Iterator[KeypointItem | ImageItem]:
        raise NotImplementedError

    def close(self) -> None:
        pass


class SyntheticSource(Source):
    observation_source = "synthetic"

    def __init__(self, script: str, fps: float, seed: int, loop: bool) -> None:
        from services.operator_side.synthetic import SyntheticOperator

        self.fps = fps
        self.name = f"synthetic script {script!r}"
        self.segments = parse_script(script)
        self._op = SyntheticOperator(self.segments, fps=fps, seed=seed, loop=loop)

    def items(self) -> Iterator[KeypointItem]:
        for nodes, label in self._op.frames():
            yield KeypointItem(nodes.astype(np.float32), int(label))


class SessionSource(Source):
    observation_source = "replay"

    def __init__(self, path: str, loop: bool, fps: float | None) -> None:
        from shared.sessions import load_session

        if not path:
            raise SourceError("--source session needs --input FILE.npz")
        self.data = load_session(path)  # raises SessionFileError naming file and key
        if self.data.n_frames == 0:
            raise SourceError(f"session {path} holds no frames")
        if list(self.data.classes) != list(ACTION_CLASSES):
            # its labels are indices into ACTION_CLASSES everywhere downstream (truth, scoring)
            raise SourceError(f"session {path}: classes {self.data.classes}, expected {list(ACTION_CLASSES)}")
        self.name = f"session {path}"
        self.fps = playing_fps(f"session {path}: key 'fps'", float(self.data.fps), fps)
        self.loop = loop

    def items(self) -> Iterator[KeypointItem]:
        d = self.data
        while True:
            for t in range(d.n_frames):
                conf = d.confidence[t] if d.confidence is not None else None
                yield KeypointItem(d.nodes[t].astype(np.float32), int(d.labels[t]), conf)
            if not self.loop:
                return


class VideoSource(Source):
    """A video file or a camera (cv2.VideoCapture).

    The first frame is decoded here, so a file that opens but holds nothing decodable is
    reported at once (before the peer wait), not as "source ended after 0 frames". Reads and
    close() may come from different threads (the service reads off its event loop, and closes
    when stopped): a lock keeps a release from landing inside a read."""

    kind = "images"

    def __init__(self, target: str | int, loop: bool, fps: float | None) -> None:
        import cv2

        self.target = target
        self.loop = loop
        self.name = f"camera {target}" if isinstance(target, int) else f"video file {target}"
        self._lock = threading.Lock()
        self._closed = False
        self.cap = cv2.VideoCapture(target)
        if not self.cap.isOpened():
            raise SourceError(f"cannot open {self.name}")
        self.fps = playing_fps(self.name, self.cap.get(cv2.CAP_PROP_FPS) or 0.0, fps)
        ok, frame = self._read()
        if not ok:
            self.cap.release()
            raise SourceError(f"{self.name}: no decodable frames")
        # a file's first frame is played first; a camera's would be stale by then (the peer wait)
        self._first: np.ndarray | None = None if isinstance(target, int) else frame

    def _read(self) -> tuple[bool, np.ndarray | None]:
        with self._lock:
            if self._closed:
                return False, None
            ok, frame = self.cap.read()
            if self._closed:  # close() came during the read and left the release to us
                self.cap.release()
            return ok, frame

    def _reopen(self) -> None:
        """Back to the first frame. Reopened, not seeked: a raw .mjpeg seeks "successfully" and
        then reads nothing, which ended a --loop with a false "no decodable frames"."""
        import cv2

        with self._lock:
            if not self._closed:
                self.cap.release()
                self.cap = cv2.VideoCapture(self.target)

    def items(self) -> Iterator[ImageItem]:
        frame, self._first = self._first, None
        while True:
            if frame is None:
                ok, frame = self._read()
                if not ok:
                    if not self.loop or isinstance(self.target, int) or self._closed:
                        return
                    self._reopen()
                    ok, frame = self._read()
                    if not ok:  # nothing after reopening: rewinding again would spin for ever
                        if self._closed:
                            return
                        raise SourceError(f"{self.name}: no decodable frames after rewinding (--loop)")
            yield ImageItem(frame)
            frame = None

    def close(self) -> None:
        self._closed = True
        if self._lock.acquire(blocking=False):  # else a read is under way: it releases
            try:
                self.cap.release()
            finally:
                self._lock.release()


class ImageFolderSource(Source):
    """The images of a folder in natural order. The first one is read here, so a folder whose
    images are junk is reported at once, not after the peer wait."""

    kind = "images"

    def __init__(self, folder: str, loop: bool, fps: float) -> None:
        if not folder:  # Path("") is the current directory
            raise SourceError("--source images needs --input FOLDER")
        p = Path(folder)
        if not p.exists():
            raise SourceError(f"image folder {folder} does not exist")
        if not p.is_dir():
            raise SourceError(f"image folder {folder} is not a folder (--source video plays a video file)")
        self.name = f"image folder {folder}"
        self.paths = image_files(p)  # natural order, the suffixes `teleop extract` reads
        if not self.paths:
            raise SourceError(f"image folder {folder} holds no {'/'.join(IMAGE_SUFFIXES)} files")
        self.fps = fps
        self.loop = loop
        self._first: np.ndarray | None = _read_image(self.paths[0])

    def items(self) -> Iterator[ImageItem]:
        first, self._first = self._first, None
        while True:
            for path in self.paths:
                image = first if first is not None else _read_image(path)
                first = None
                yield ImageItem(image)
            if not self.loop:
                return


def _read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path))
    if img is None:
        raise SourceError(f"image {path} cannot be read")
    return img


def open_source(s: OperatorSettings, fps_explicit: bool) -> Source:
    fps = s.fps if fps_explicit else None
    if s.source == "synthetic":
        return SyntheticSource(s.script, s.fps, s.seed, s.loop)
    if s.source == "session":
        return SessionSource(s.input, s.loop, fps)
    if s.source == "video":
        _check_video_path(s.input)
        return VideoSource(s.input, s.loop, fps)
    if s.source == "images":
        return ImageFolderSource(s.input, s.loop, s.fps)
    try:
        index = int(s.input or "0")
    except ValueError:
        raise SourceError(f"camera index must be an integer, got {s.input!r}") from None
    return VideoSource(index, False, fps)


def _check_video_path(path: str) -> None:
    p = Path(path)
    if not path or not p.exists():
        raise SourceError(f"video file {path or '(none: use --input)'} does not exist")
    if p.is_dir():
        raise SourceError(f"video file {path} is a folder, not a video file (--source images plays a folder)")
    if not p.is_file():
        raise SourceError(f"video file {path} is not a regular file")
