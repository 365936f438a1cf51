"""Recorded videos (or folders of images) -> keypoint sessions, to build a dataset of real operators.

    teleop extract clips/cut_01.mp4 clips/stab_01.mp4 --out runs/data/mine --label cut
    teleop extract frames_dir/ --out runs/data/mine --fps 20 --preview graph.mp4

Each input becomes OUT/<input name>.npz in the actions.md format (nodes [T, 8, 2] with NaN where
nothing was found, per-frame labels: the `--label` class or -1, classes, fps, confidence and a
JSON `meta` with the source and the perception settings). Every frame is processed, in order,
with a fresh MediaPipe tracker per input; none is dropped. An unreadable image in a folder gives
an all-NaN frame and a logged warning, so frame indices stay aligned with the source.
`--preview` writes the input with the 8-node graph drawn on it.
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
from shared.schemas import ACTION_CLASSES, N_NODES
from shared.sessions import SessionData, save_session

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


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
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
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
    """Run perception over every frame of `source`; the session, and the preview video if asked."""
    from tqdm import tqdm

    nodes: list[np.ndarray] = []
    conf: list[np.ndarray] = []
    writer = None
    found = np.zeros(N_NODES, np.int64)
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
                continue
            nodes.append(result.nodes)
            conf.append(result.confidence)
            found += np.isfinite(result.nodes[:, 0])
            if preview is not None:
                if writer is None:
                    writer = _open_writer(preview, source.fps, image.shape[1], image.shape[0])
                drawn = draw_graph(image, result.nodes, result.object_box, f"{source.path.name} #{i}")
                if drawn.shape[:2] != (writer[1][1], writer[1][0]):
                    drawn = cv2.resize(drawn, writer[1])
                writer[0].write(drawn)
        detector = getattr(perceiver.detector, "name", type(perceiver.detector).__name__)
    if writer is not None:
        writer[0].release()
    t = len(nodes)
    if t == 0:
        raise ExtractError(f"{source.path}: no frames could be read")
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
        },
    )
    rates = ", ".join(f"{(found[k] / t):.0%}" for k in range(N_NODES))
    log.info("%s: %d frames at %.1f fps; nodes found per frame: %s", source.path, t, source.fps, rates)
    return data


def _open_writer(path: Path, fps: float, width: int, height: int) -> tuple[cv2.VideoWriter, tuple[int, int]]:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise ExtractError(f"{path}: cannot write a video there (OpenCV's mp4v writer failed)")
    return writer, (width, height)


def preview_path(preview: Path, source: Path, many: bool) -> Path:
    """The preview file of `source`: `preview` itself, or `<stem>-<source name><suffix>` for several inputs."""
    if not many:
        return preview
    return preview.with_name(f"{preview.stem}-{source.stem}{preview.suffix or '.mp4'}")


def extract(
    inputs: list[Path],
    out: Path,
    settings: PerceptionSettings,
    label: str | None = None,
    fps: float = 20.0,
    preview: Path | None = None,
    progress: bool = True,
) -> list[Path]:
    """Extract every input into OUT/<name>.npz; returns the written paths."""
    if not inputs:
        raise ExtractError("no inputs given")
    label_index(label)
    sources = [Path(p) for p in inputs]
    stems = [s.stem for s in sources]
    if len(set(stems)) != len(stems):
        raise ExtractError(f"two inputs share a name and would write the same session: {stems}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in sources:
        source = open_source(path, fps)
        pv = preview_path(Path(preview), path, len(sources) > 1) if preview is not None else None
        data = extract_one(source, settings, label, pv, progress)
        target = out / f"{path.stem}.npz"
        save_session(target, data)
        written.append(target)
        log.info("wrote %s%s", target, f" and preview {pv}" if pv else "")
    return written
