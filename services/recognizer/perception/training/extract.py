"""Recorded videos (or folders of images) -> keypoint sessions, to build a dataset of real operators.

    teleop extract clips/cut_01.mp4 clips/stab_01.mp4 --out runs/data/mine --label cut
    teleop extract frames_dir/ --out runs/data/mine --fps 20 --preview graph.mp4

Each input becomes OUT/<input name>.npz in the keypoint-session format (docs/session_format.md) (nodes [T, 8, 2] with NaN where
nothing was found, per-frame labels: the `--label` class or -1, classes, fps, confidence and a
JSON `meta` with the source and the perception settings). Every frame is processed, in order,
with a fresh MediaPipe tracker per input; none is dropped. A folder's images play in natural
order (`shared/image_files.py`: frame_2 before frame_10). An unreadable image in a folder gives
an all-NaN frame and a logged warning, so frame indices stay aligned with the source.
`--preview` writes the input with the 8-node graph drawn on it, one preview frame per session
frame (frames perception could not use are written undrawn, or black).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.recognizer.perception.frames import FrameError
from services.recognizer.perception.perceiver import Perceiver
from services.recognizer.perception.preview import draw_graph
from services.recognizer.perception.settings import PerceptionSettings
from shared.image_files import IMAGE_SUFFIXES, image_files
from shared.schemas import ACTION_CLASSES, N_NODES
from shared.sessions import SessionData, save_session

log = logging.getLogger(__name__)


class ExtractError(ValueError):
    """An input that cannot be read as a video or an image folder."""


@dataclass
class Source:
    path: Path
    fps: float
    n_frames: int | None  # None when the container does not say
    frames: Iterator[np.ndarray | None]  # None = an unreadable image
    size: tuple[int, int] | None = None


def _video(path: Path, fps_default: float) -> Source:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ExtractError(f"{path}: not a video OpenCV can open")
    fps = cap.get(cv2.CAP_PROP_FPS) or fps_default
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    n = n if n > 0 else None  # some containers report 0 or -1: then the bar just counts
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))

    def frames() -> Iterator[np.ndarray | None]:
        try:
            while True:
                ok, frame = cap.read()
                if not ok:
                    return
                yield frame
        finally:
            cap.release()

    return Source(path, float(fps), n, frames(), size)


def _image_dir(path: Path, fps: float) -> Source:
    files = image_files(path)  # natural order: frame_9 before frame_10
    if not files:
        raise ExtractError(f"{path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")

    def frames() -> Iterator[np.ndarray | None]:
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                log.warning("%s: unreadable image, its frame is all NaN", f)
            yield img

    return Source(path, fps, len(files), frames())


def open_source(path: Path, fps: float = 20.0) -> Source:
    path = Path(path)
    if not np.isfinite(fps) or fps <= 0:
        raise ExtractError(f"fps must be a positive number, got {fps}")
    if not path.exists():
        raise ExtractError(f"{path}: no such file or folder")
    return _image_dir(path, fps) if path.is_dir() else _video(path, fps)


def label_index(label: str | None) -> int:
    if label is None:
        return -1
    if label not in ACTION_CLASSES:
        raise ExtractError(f"unknown label {label!r}: one of {', '.join(ACTION_CLASSES)}")
    return ACTION_CLASSES.index(label)


def extract_one(
    source: Source,
    settings: PerceptionSettings,
    label: str | None = None,
    preview: Path | None = None,
    progress: bool = True,
) -> SessionData:
    """Run perception over every frame of `source`; the session, and the preview video if asked.

    The preview has one frame per session frame: a frame perception could not use is written
    as it is (or black when unreadable), so frame k of the preview is frame k of the session.
    `meta["preview"]` names the preview file when one was written.
    """
    from tqdm import tqdm

    nodes: list[np.ndarray] = []
    conf: list[np.ndarray] = []
    preview_writer = _PreviewWriter(preview, source.fps) if preview is not None else None
    found = np.zeros(N_NODES, np.int64)
    try:
        with Perceiver(settings) as perceiver:
            for i, image in enumerate(
                tqdm(
                    source.frames,
                    total=source.n_frames,
                    desc=source.path.name,
                    unit="frame",
                    disable=not progress,
                )
            ):
                result = None
                if image is not None:
                    try:
                        result = perceiver.process(image, i, i / source.fps)
                    except FrameError as exc:  # readable but unusable (e.g. under 16 px a side)
                        log.warning("%s frame %d: %s; written as not detected", source.path.name, i, exc)
                if result is None:
                    nodes.append(np.full((N_NODES, 2), np.nan, np.float32))
                    conf.append(np.full(N_NODES, np.nan, np.float32))
                    if preview_writer is not None:
                        preview_writer.skipped(image)
                    continue
                nodes.append(result.nodes)
                conf.append(result.confidence)
                found += np.isfinite(result.nodes[:, 0])
                if preview_writer is not None:
                    assert image is not None
                    drawn = draw_graph(image, result.nodes, result.object_box, f"{source.path.name} #{i}")
                    preview_writer.write(drawn)
            detector = getattr(perceiver.detector, "name", type(perceiver.detector).__name__)
    finally:
        written_preview = preview_writer.close() if preview_writer is not None else False
    t = len(nodes)
    if t == 0:
        raise ExtractError(f"{source.path}: no frames could be read")
    if preview is not None and not written_preview:
        log.warning("%s: no frame could be processed, so no preview was written", source.path)
    data = SessionData(
        nodes=np.stack(nodes),
        labels=np.full(t, label_index(label), np.int16),
        classes=list(ACTION_CLASSES),
        fps=source.fps,
        confidence=np.stack(conf),
        meta={
            "source": str(source.path),
            "generator": "teleop extract",
            "detector": detector,
            "perception": json.loads(settings.model_dump_json()),
            "label": label,
            # share of frames with an object node (a video with no sponge says so: issue 24)
            "object_node_share": round(float(found[N_NODES - 1]) / t, 4),
            **({"preview": str(preview)} if written_preview else {}),
        },
    )
    rates = ", ".join(f"{(found[k] / t):.0%}" for k in range(N_NODES))
    log.info("%s: %d frames at %.1f fps; nodes found per frame: %s", source.path, t, source.fps, rates)
    log.info(
        "%s: object node in %d of %d frames (%.1f%%)%s",
        source.path,
        found[N_NODES - 1],
        t,
        100 * found[N_NODES - 1] / t,
        "" if found[N_NODES - 1] else ": no sponge found anywhere",
    )
    return data


class _PreviewWriter:
    """The preview video, opened at the first processed frame's size.

    Frames perception skipped before that one are held (the raw image, or None when unreadable)
    and written first, so the preview stays aligned with the session.
    """

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] = (0, 0)  # width, height
        self._held: list[np.ndarray | None] = []

    def skipped(self, image: np.ndarray | None) -> None:
        if self._writer is None:
            self._held.append(image)
        else:
            self._put(image)

    def write(self, image: np.ndarray) -> None:
        if self._writer is None:
            self._size = (image.shape[1], image.shape[0])
            self._writer = _open_writer(self.path, self.fps, *self._size)
            for held in self._held:
                self._put(held)
            self._held.clear()
        self._put(image)

    def _put(self, image: np.ndarray | None) -> None:
        assert self._writer is not None
        w, h = self._size
        if image is None or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            image = np.zeros((h, w, 3), np.uint8)
        elif image.shape[:2] != (h, w):
            image = cv2.resize(image, (w, h))
        self._writer.write(image)

    def close(self) -> bool:
        """Finish the file; whether one was written (nothing is when no frame was processed)."""
        if self._writer is None:
            return False
        self._writer.release()
        self._writer = None
        return True


def _open_writer(path: Path, fps: float, width: int, height: int) -> cv2.VideoWriter:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise ExtractError(f"{path}: cannot write a video there (OpenCV's mp4v writer failed)")
    return writer


def session_name(source: Path) -> str:
    """The name OUT/<name>.npz of an input: a video's stem, a folder's own name (`.` too, resolved)."""
    source = Path(source)
    name = source.resolve().name if source.is_dir() else source.stem
    if not name:
        raise ExtractError(f"{source}: cannot name a session after it (give the folder by its name)")
    return name


def preview_path(preview: Path, source: Path, many: bool) -> Path:
    """The preview file of `source`: `preview` itself, or `<stem>-<source name><suffix>` for several inputs.

    A preview without a suffix gets `.mp4` in both cases: OpenCV picks the container by suffix.
    """
    suffix = preview.suffix or ".mp4"
    if not many:
        return preview if preview.suffix else preview.with_name(preview.name + suffix)
    return preview.with_name(f"{preview.stem}-{session_name(source)}{suffix}")


def extract(
    inputs: list[Path],
    out: Path,
    settings: PerceptionSettings,
    label: str | None = None,
    fps: float = 20.0,
    preview: Path | None = None,
    progress: bool = True,
) -> list[Path]:
    """Extract every input into OUT/<name>.npz; returns the written paths.

    Every input is checked to exist before any is processed, so a typo in the last of several
    clips fails at once rather than after the others' minutes of work.
    """
    if not inputs:
        raise ExtractError("no inputs given")
    label_index(label)
    sources = [Path(p) for p in inputs]
    missing = [str(p) for p in sources if not p.exists()]
    if missing:
        raise ExtractError(f"{', '.join(missing)}: no such file or folder")
    names = [session_name(p) for p in sources]
    if len(set(names)) != len(names):
        raise ExtractError(f"two inputs share a name and would write the same session: {names}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path, name in zip(sources, names, strict=True):
        source = open_source(path, fps)
        pv = preview_path(Path(preview), path, len(sources) > 1) if preview is not None else None
        data = extract_one(source, settings, label, pv, progress)
        target = out / f"{name}.npz"
        save_session(target, data)
        written.append(target)
        shown = data.meta.get("preview")
        log.info("wrote %s%s", target, f" and preview {shown}" if shown else "")
    return written
