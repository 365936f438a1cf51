"""The object detector at run time: YOLO through onnxruntime or torch, or a colour threshold.

Every backend answers `detect(image_bgr) -> list[Box]` (boxes normalised to the image, best
first, after NMS) so that the perceiver and the evaluator treat them alike. The object node is
the centre of the first (most confident) box of the target class.

- `OnnxYolo`: the shipped detector. A static-shape ONNX export of YOLO11n run by onnxruntime on
  one thread; pre-processing is ultralytics' letterbox (resize keeping aspect, pad with grey 114,
  centred) so it sees what it saw in training. About twice as fast as the torch path on CPU.
- `TorchYolo`: the ultralytics `.pt` path (what training produces), for checking an export or
  running a model that has not been exported.
- `ColorDetector`: HSV threshold + largest box-filling blob (its score ranks as its order). Needs no weights and costs ~2 ms, but fails on
  yellowish tables and when a hand splits the sponge (measured when the environment was set up).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Box:
    x1: float
    y1: float
    x2: float
    y2: float
    score: float
    cls: int = 0

    @property
    def center(self) -> tuple[float, float]:
        return (self.x1 + self.x2) / 2, (self.y1 + self.y2) / 2

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x1, self.y1, self.x2, self.y2)


class Detector(Protocol):
    name: str

    def detect(self, image_bgr: np.ndarray) -> list[Box]: ...


# --------------------------------------------------------------------------- YOLO


def letterbox(image: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, float, tuple[float, float]]:
    """ultralytics' LetterBox(auto=False, center=True): (padded image, scale, (pad_x, pad_y))."""
    h, w = image.shape[:2]
    th, tw = shape
    r = min(th / h, tw / w)
    nw, nh = max(1, int(round(w * r))), max(1, int(round(h * r)))  # a 16x8192 frame: not 0 px
    dw, dh = (tw - nw) / 2, (th - nh) / 2
    if (w, h) != (nw, nh):
        image = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    out = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return out, r, (left, top)


def run_shape(width: int, height: int, imgsz: int, stride: int = 32) -> tuple[int, int]:
    """Input (h, w) of a width x height frame at long side `imgsz`, padded to the stride (640x480 -> 256x320)."""
    r = imgsz / max(width, height)
    h, w = round(height * r), round(width * r)
    return int(np.ceil(h / stride) * stride), int(np.ceil(w / stride) * stride)


def decode_yolo(
    pred: np.ndarray,
    scale: float,
    pad: tuple[float, float],
    size: tuple[int, int],
    conf: float,
    iou: float = 0.7,
    max_det: int = 100,
) -> list[Box]:
    """YOLO head output [4 + nc, N] (cx, cy, w, h in input pixels, class scores) -> boxes, best first."""
    scores_all = pred[4:]
    cls = scores_all.argmax(0)
    scores = scores_all[cls, np.arange(pred.shape[1])]
    keep = scores >= conf
    if not keep.any():
        return []
    cxcywh = pred[:4, keep].T
    scores, cls = scores[keep], cls[keep]
    w, h = size
    x1 = (cxcywh[:, 0] - cxcywh[:, 2] / 2 - pad[0]) / scale
    y1 = (cxcywh[:, 1] - cxcywh[:, 3] / 2 - pad[1]) / scale
    x2 = (cxcywh[:, 0] + cxcywh[:, 2] / 2 - pad[0]) / scale
    y2 = (cxcywh[:, 1] + cxcywh[:, 3] / 2 - pad[1]) / scale
    xyxy = np.stack([np.clip(x1, 0, w), np.clip(y1, 0, h), np.clip(x2, 0, w), np.clip(y2, 0, h)], 1)
    order = np.argsort(-scores)
    if len(order) > 1:
        rects = [(float(a), float(b), float(c - a), float(d - b)) for a, b, c, d in xyxy]
        # class-aware NMS by offsetting boxes of different classes apart, as ultralytics does
        offset = cls.astype(np.float32) * 4096
        rects = [(r[0] + o, r[1] + o, r[2], r[3]) for r, o in zip(rects, offset, strict=True)]
        order = np.asarray(cv2.dnn.NMSBoxes(rects, scores.tolist(), conf, iou), dtype=np.int64).reshape(-1)
        order = order[np.argsort(-scores[order])][:max_det]
    return _boxes(xyxy, scores, cls, order, w, h)


def _boxes(
    xyxy: np.ndarray, scores: np.ndarray, cls: np.ndarray, order: np.ndarray, w: float, h: float
) -> list[Box]:
    """Pixel boxes (in `order`) as Boxes normalised to the image size."""
    return [
        Box(
            float(xyxy[i, 0] / w),
            float(xyxy[i, 1] / h),
            float(xyxy[i, 2] / w),
            float(xyxy[i, 3] / h),
            float(scores[i]),
            int(cls[i]),
        )
        for i in order
    ]


class WeightsError(ValueError):
    """A detector file that is not a YOLO detector of one class (ONNX export or ultralytics .pt)."""


def _onnx_classes(path: Path) -> int:
    """Classes of a YOLO ONNX export (head output [1, 4 + nc, anchors]); WeightsError if it is none."""
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file raises several kinds
        raise WeightsError(f"detector file {path}: not an ONNX model ({type(exc).__name__})") from None
    outs = list(model.graph.output)
    ins = list(model.graph.input)
    dims = (
        [d.dim_value if d.HasField("dim_value") else None for d in outs[0].type.tensor_type.shape.dim]
        if outs
        else []
    )
    in_dims = (
        [d.dim_value if d.HasField("dim_value") else None for d in ins[0].type.tensor_type.shape.dim]
        if ins
        else []
    )
    if (
        len(outs) != 1
        or len(dims) != 3
        or dims[1] is None
        or dims[1] < 5
        or len(in_dims) != 4
        or in_dims[1] != 3
    ):
        raise WeightsError(
            f"detector file {path}: not a YOLO detection export (input {in_dims}, outputs "
            f"{[o.name for o in outs]} of shape {dims}; expected images [1, 3, H, W] -> [1, 4 + classes, N])"
        )
    return int(dims[1]) - 4


@functools.lru_cache(maxsize=8)
def _checked(path: str, mtime_ns: int, size: int) -> int:
    return _onnx_classes(Path(path))


def check_weights(path: Path) -> None:
    """Refuse, naming the file, a detector file that is not a one-class YOLO (ONNX checked fully,
    a .pt by its container; its classes are checked when ultralytics loads it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"detector weights {path} not found")
    if path.suffix.lower() == ".onnx":
        st = path.stat()
        nc = _checked(str(path.resolve()), st.st_mtime_ns, st.st_size)
        if nc != 1:
            raise WeightsError(
                f"detector file {path}: a YOLO detector of {nc} classes, expected one (the sponge)"
            )
    elif path.suffix.lower() == ".pt":
        import zipfile

        if not zipfile.is_zipfile(path):
            raise WeightsError(f"detector file {path}: not a PyTorch checkpoint (no zip container)")
    else:
        raise WeightsError(f"detector file {path}: expected a .onnx or .pt YOLO detector")


class OnnxYolo:
    """YOLO11 from a static-shape ONNX file, on onnxruntime's CPU provider."""

    name = "yolo-onnx"

    def __init__(self, path: Path, conf: float = 0.25, threads: int = 1) -> None:
        import onnxruntime as ort

        path = Path(path)
        check_weights(path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        self._session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        inp = self._session.get_inputs()[0]
        self._input = inp.name
        if not all(isinstance(d, int) for d in inp.shape[2:]):
            raise ValueError(f"{path}: expected a static-shape export, input shape is {inp.shape}")
        self.shape: tuple[int, int] = (int(inp.shape[2]), int(inp.shape[3]))
        self.conf = conf

    def detect(self, image_bgr: np.ndarray) -> list[Box]:
        h, w = image_bgr.shape[:2]
        padded, scale, pad = letterbox(image_bgr, self.shape)
        blob = cv2.dnn.blobFromImage(padded, 1 / 255.0, swapRB=True)  # NCHW float32 RGB
        pred = self._session.run(None, {self._input: blob})[0][0]
        return decode_yolo(pred, scale, pad, (w, h), self.conf)


class TorchYolo:
    """YOLO11 through ultralytics (a .pt file from training)."""

    name = "yolo-torch"

    def __init__(self, path: Path, conf: float = 0.25, imgsz: int = 320, threads: int = 1) -> None:
        from services.recognizer.perception.detector.offline import prepare_offline

        prepare_offline()
        import torch
        from ultralytics import YOLO

        torch.set_num_threads(threads)
        path = Path(path)
        check_weights(path)
        try:
            self._model = YOLO(str(path))
        except Exception as exc:  # noqa: BLE001 - torch / ultralytics raise many kinds for a foreign file
            raise WeightsError(f"detector file {path}: not an ultralytics YOLO checkpoint ({exc})") from None
        names = getattr(self._model, "names", None) or {}
        if getattr(self._model, "task", "detect") != "detect" or len(names) != 1:
            raise WeightsError(
                f"detector file {path}: a YOLO {getattr(self._model, 'task', '?')} model of {len(names)} "
                "classes, expected a detector of one (the sponge)"
            )
        self.conf, self.imgsz = conf, imgsz

    def detect(self, image_bgr: np.ndarray) -> list[Box]:
        h, w = image_bgr.shape[:2]
        result = self._model.predict(
            image_bgr, imgsz=self.imgsz, conf=self.conf, device="cpu", verbose=False
        )[0]
        b = result.boxes
        xyxy, scores, cls = b.xyxy.numpy(), b.conf.numpy(), b.cls.numpy().astype(int)
        order = np.argsort(-scores)
        return _boxes(xyxy, scores, cls, order, w, h)


# --------------------------------------------------------------------------- colour


class ColorDetector:
    """The sponge as the largest box-filling blob inside an HSV range.

    score = fill (blob pixels / box pixels) x min(1, area / 0.2 % of the image) x the blob's area
    relative to the largest blob's. The last factor is what makes the score rank the boxes as the
    backend means them: the first two saturate at 1 for any small filled patch, and the perceiver
    and the evaluator take the highest score, so without it a sticky note beat a large sponge a
    hand partly covers. The largest blob keeps its own fill x size score, so a large but sparse
    blob (a yellow stripe) still falls under `conf`.
    """

    name = "color"

    def __init__(
        self,
        low: list[int] | tuple[int, ...] = (20, 110, 120),
        high: list[int] | tuple[int, ...] = (36, 255, 255),
        min_area: float = 0.0006,
    ) -> None:
        if len(low) != 3 or len(high) != 3 or any(a > b for a, b in zip(low, high, strict=True)):
            raise ValueError(f"colour bounds must be three HSV values with low <= high, got {low} and {high}")
        if any(not 0 <= v <= m for b in (low, high) for v, m in zip(b, (179, 255, 255), strict=True)):
            raise ValueError(f"colour bounds {low} and {high} outside H 0-179, S 0-255, V 0-255")
        self.low = np.array(low, np.uint8)
        self.high = np.array(high, np.uint8)
        self.min_area = min_area
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))

    def detect(self, image_bgr: np.ndarray) -> list[Box]:
        h, w = image_bgr.shape[:2]
        small = (
            cv2.resize(image_bgr, (w // 2, h // 2), interpolation=cv2.INTER_AREA) if w >= 320 else image_bgr
        )
        sh, sw = small.shape[:2]
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, self.low, self.high)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        blobs = [stats[i] for i in range(1, n) if stats[i][4] >= self.min_area * sh * sw]
        if not blobs:
            return []
        largest = float(max(b[4] for b in blobs))
        boxes = []
        for x, y, bw, bh, area in blobs:
            fill = min(1.0, area / float(bw * bh))
            size = min(1.0, area / (0.002 * sh * sw))
            score = fill * size * (area / largest)
            boxes.append(Box(x / sw, y / sh, (x + bw) / sw, (y + bh) / sh, float(score)))
        boxes.sort(key=lambda b: -b.score)  # best first, by the score itself
        return boxes


# --------------------------------------------------------------------------- selection


def make_detector(
    backend: str,
    weights: Path,
    conf: float = 0.25,
    imgsz: int = 320,
    threads: int = 1,
    color_low: list[int] | None = None,
    color_high: list[int] | None = None,
    color_min_area: float = 0.0006,
) -> Detector:
    """The detector a setting asks for; "auto" is YOLO when `weights` exists, else the colour backend."""
    weights = Path(weights)
    if backend == "auto":
        backend = "yolo" if weights.is_file() else "color"
        if backend == "color":
            log.warning("no detector weights at %s: using the colour-threshold backend", weights)
    if backend == "color":
        return ColorDetector(color_low or (20, 110, 120), color_high or (36, 255, 255), color_min_area)
    if backend != "yolo":
        raise ValueError(f"unknown detector backend {backend!r} (auto, yolo or color)")
    if not weights.is_file():
        raise FileNotFoundError(f"detector backend 'yolo' needs weights, and {weights} does not exist")
    if weights.suffix == ".onnx":
        return OnnxYolo(weights, conf, threads)
    if weights.suffix == ".pt":
        return TorchYolo(weights, conf, imgsz, threads)
    raise ValueError(f"detector weights must be .onnx or .pt, got {weights}")
