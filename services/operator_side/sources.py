"""What the operator side can stream: keypoint sources (synthetic operator, recorded session)
publish Observations directly; image sources (video file, image folder, camera) publish JPEG
Frames for the recognizer's perception. All are plain iterators; pacing is the service's job.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.operator_side.settings import OperatorSettings
from shared.image_files import IMAGE_SUFFIXES, image_files
from shared.schemas import ACTION_CLASSES

log = logging.getLogger(__name__)

#: Native frame rates a video is played at; outside this (0 when the container does not say,
#: or a bogus 1000) it plays at DEFAULT_VIDEO_FPS unless --fps is given.
VIDEO_FPS_RANGE = (1.0, 120.0)
DEFAULT_VIDEO_FPS = 20.0


class SourceError(ValueError):
    """A source that cannot be opened; the message names the path or setting."""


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

    def items(self) -> Iterator[KeypointItem | ImageItem]:
        raise NotImplementedError

    def close(self) -> None:
        pass


class SyntheticSource(Source):
    observation_source = "synthetic"

    def __init__(self, script: str, fps: float, seed: int, loop: bool) -> None:
        from services.operator_side.synthetic import SyntheticOperator

        self.fps = fps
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
        self.fps = fps or float(self.data.fps)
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
    """A video file or a camera (cv2.VideoCapture)."""

    kind = "images"

    def __init__(self, target: str | int, loop: bool, fps: float | None) -> None:
        import cv2

        self.target = target
        self.loop = loop
        self.cap = cv2.VideoCapture(target)
        if not self.cap.isOpened():
            what = f"camera {target}" if isinstance(target, int) else f"video file {target}"
            raise SourceError(f"cannot open {what}")
        native = self.cap.get(cv2.CAP_PROP_FPS) or 0.0
        lo, hi = VIDEO_FPS_RANGE
        if fps:
            self.fps = fps
        elif lo <= native <= hi:
            self.fps = native
        else:
            self.fps = DEFAULT_VIDEO_FPS
            what = f"camera {target}" if isinstance(target, int) else f"video file {target}"
            log.warning(
                "%s reports %g fps, outside %g-%g: playing it at %g fps (give --fps to choose)",
                what,
                native,
                lo,
                hi,
                DEFAULT_VIDEO_FPS,
            )

    def items(self) -> Iterator[ImageItem]:
        import cv2

        read_since_rewind = 0
        while True:
            ok, frame = self.cap.read()
            if not ok:
                if self.loop and not isinstance(self.target, int):
                    if read_since_rewind == 0:  # rewinding again would spin for ever
                        raise SourceError(f"video file {self.target}: no decodable frames")
                    self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    read_since_rewind = 0
                    continue
                return
            read_since_rewind += 1
            yield ImageItem(frame)

    def close(self) -> None:
        self.cap.release()


class ImageFolderSource(Source):
    kind = "images"

    def __init__(self, folder: str, loop: bool, fps: float) -> None:
        if not folder:  # Path("") is the current directory
            raise SourceError("--source images needs --input FOLDER")
        p = Path(folder)
        if not p.is_dir():
            raise SourceError(f"image folder {folder} does not exist")
        self.paths = image_files(p)  # natural order, the suffixes `teleop extract` reads
        if not self.paths:
            raise SourceError(f"image folder {folder} holds no {'/'.join(IMAGE_SUFFIXES)} files")
        self.fps = fps
        self.loop = loop

    def items(self) -> Iterator[ImageItem]:
        import cv2

        while True:
            for path in self.paths:
                img = cv2.imread(str(path))
                if img is None:
                    raise SourceError(f"image {path} cannot be read")
                yield ImageItem(img)
            if not self.loop:
                return


def open_source(s: OperatorSettings, fps_explicit: bool) -> Source:
    fps = s.fps if fps_explicit else None
    if s.source == "synthetic":
        return SyntheticSource(s.script, s.fps, s.seed, s.loop)
    if s.source == "session":
        return SessionSource(s.input, s.loop, fps)
    if s.source == "video":
        if not s.input or not Path(s.input).is_file():
            raise SourceError(f"video file {s.input or '(none: use --input)'} does not exist")
        return VideoSource(s.input, s.loop, fps)
    if s.source == "images":
        return ImageFolderSource(s.input, s.loop, s.fps)
    try:
        index = int(s.input or "0")
    except ValueError:
        raise SourceError(f"camera index must be an integer, got {s.input!r}") from None
    return VideoSource(index, False, fps)
