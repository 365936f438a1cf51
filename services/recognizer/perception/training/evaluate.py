"""Score any run-time detector backend on a YOLO-format split: COCO-style mAP50 and mAP50-95.

    teleop detector eval --data runs/detector/synth/data.yaml --split test
    teleop detector eval --backend color --data runs/detector/synth/data.yaml

ultralytics' validator only knows its own models; this evaluator runs the exact code path the
recognizer runs (our letterbox, onnxruntime, our NMS; or the colour threshold) so the committed
ONNX file is scored as it is used. AP is the area under the precision envelope sampled at 101
recall points, averaged over IoU 0.50:0.05:0.95, as COCO and ultralytics do. Besides mAP it
reports what the object node needs: how often the best box lands on the sponge (hit rate: its
centre within 10 px of the true centre at 640x480) and how often an image without a sponge
yields a node anyway (false-node rate).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from services.recognizer.perception.detector.backends import Box, Detector

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)


@dataclass
class EvalResult:
    images: int
    with_object: int
    map50: float
    map50_95: float
    hit_rate: float  # best box centre within 10 px (640x480 scale) of the truth, over images with a sponge
    false_node_rate: float  # images without a sponge that still got an object node
    mean_center_error_px: float
    ms_per_image: float

    def as_dict(self) -> dict[str, float]:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def average_precision(scores: np.ndarray, tp: np.ndarray, n_truth: int) -> float:
    """COCO 101-point AP of detections (`scores`, `tp` flags) against `n_truth` objects."""
    if n_truth == 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tp = tp[order].astype(np.float64)
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    recall = ctp / n_truth
    precision = ctp / np.maximum(ctp + cfp, 1e-12)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    points = np.linspace(0, 1, 101)
    idx = np.searchsorted(recall, points, side="left")
    sampled = np.where(idx < len(envelope), envelope[np.minimum(idx, len(envelope) - 1)], 0.0)
    return float(sampled.mean())


def read_yolo_label(
    path: Path, width: int, height: int, target_class: int = 0
) -> list[tuple[float, float, float, float]]:
    """Boxes (normalised x1, y1, x2, y2) of `target_class` in a YOLO label file; missing file = none."""
    if not path.is_file():
        return []
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 5:
            raise ValueError(f"{path}:{n}: expected 'class cx cy w h', got {line!r}")
        if int(float(parts[0])) != target_class:
            continue
        if len(parts) > 5:  # a polygon (segment) label, x y pairs: its bounding box (how ultralytics
            # turns a segment dataset into boxes; it refuses files mixing the two, this reads them)
            xy = np.asarray(list(map(float, parts[1:])), dtype=float)
            if xy.size % 2:
                raise ValueError(f"{path}:{n}: a polygon label needs x y pairs, got {len(xy)} numbers")
            xs, ys = xy[0::2], xy[1::2]
            out.append((float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())))
            continue
        cx, cy, w, h = map(float, parts[1:5])
        out.append((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2))
    return out


def split_items(data_yaml: Path, split: str) -> list[tuple[Path, Path]]:
    """(image, label) pairs of one split of a YOLO dataset yaml (ultralytics / Roboflow layout).

    Split folders are relative to the yaml's `path` (default: the yaml's folder), and a label lies
    where the image does with the last `images` folder replaced by `labels`, as ultralytics has it.
    """
    import os

    import yaml

    data_yaml = Path(data_yaml)
    if not data_yaml.is_file():
        raise ValueError(f"dataset file {data_yaml} not found")
    cfg = yaml.safe_load(data_yaml.read_text()) or {}
    if split not in cfg or not cfg[split]:
        raise ValueError(f"{data_yaml}: no '{split}' split")
    root = Path(cfg.get("path") or data_yaml.parent)
    if not root.is_absolute():
        root = (data_yaml.parent / root).resolve()
    folder = (root / cfg[split]).resolve()
    if not folder.is_dir() and str(cfg[split]).startswith(
        "../"
    ):  # Roboflow's paths, as ultralytics reads them
        folder = (root / str(cfg[split])[3:]).resolve()
    if not folder.is_dir():
        raise ValueError(f"{data_yaml}: {split} folder {folder} not found")
    images = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".bmp"))
    sa, sb = f"{os.sep}images{os.sep}", f"{os.sep}labels{os.sep}"
    items = []
    for img in images:
        text = str(img)
        label = sb.join(text.rsplit(sa, 1)) if sa in text else text
        items.append((img, Path(label).with_suffix(".txt")))
    return items


def evaluate(
    detector: Detector,
    samples: Iterable[tuple[np.ndarray, list[tuple[float, float, float, float]]]],
    target_class: int = 0,
    hit_px: float = 10.0,
    node_conf: float = 0.25,
) -> EvalResult:
    """Score `detector` over (BGR image, true normalised boxes) samples.

    mAP uses every box the detector returns (run it with a low score floor, as ultralytics'
    validator does); the node figures use only boxes scoring at least `node_conf`, as at run time.
    """
    per_thr_scores: list[float] = []
    per_thr_tp: list[list[bool]] = [[] for _ in IOU_THRESHOLDS]
    n_truth = n_images = n_with = hits = false_nodes = 0
    errors: list[float] = []
    elapsed = 0.0
    for image, truths in samples:
        n_images += 1
        h, w = image.shape[:2]
        t0 = time.perf_counter()
        boxes: list[Box] = [b for b in detector.detect(image) if b.cls == target_class]
        elapsed += time.perf_counter() - t0
        boxes.sort(key=lambda b: -b.score)
        n_truth += len(truths)
        for k, thr in enumerate(IOU_THRESHOLDS):
            used = [False] * len(truths)
            for b in boxes:
                best, best_j = 0.0, -1
                for j, t in enumerate(truths):
                    if not used[j]:
                        v = iou(b.as_tuple(), t)
                        if v > best:
                            best, best_j = v, j
                ok = best_j >= 0 and best >= thr
                if ok:
                    used[best_j] = True
                per_thr_tp[k].append(ok)
        per_thr_scores.extend(b.score for b in boxes)
        node = [b for b in boxes if b.score >= node_conf]
        if truths:
            n_with += 1
            if node:
                bx, by = node[0].center
                tx, ty = (truths[0][0] + truths[0][2]) / 2, (truths[0][1] + truths[0][3]) / 2
                err = float(np.hypot((bx - tx) * 640, (by - ty) * 480))
                errors.append(err)
                hits += err <= hit_px
        elif node:
            false_nodes += 1
    scores = np.asarray(per_thr_scores, np.float64)
    aps = [average_precision(scores, np.asarray(tp, bool), n_truth) for tp in per_thr_tp]
    n_without = n_images - n_with
    return EvalResult(
        images=n_images,
        with_object=n_with,
        map50=float(aps[0]),
        map50_95=float(np.mean(aps)),
        hit_rate=hits / n_with if n_with else float("nan"),
        false_node_rate=false_nodes / n_without if n_without else 0.0,
        mean_center_error_px=float(np.mean(errors)) if errors else float("nan"),
        ms_per_image=1000 * elapsed / max(n_images, 1),
    )


def dataset_samples(data_yaml: Path, split: str, target_class: int = 0):
    """(image, boxes) of every image in one split of a YOLO dataset."""
    for img_path, label_path in split_items(data_yaml, split):
        image = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{img_path}: unreadable image")
        yield image, read_yolo_label(label_path, image.shape[1], image.shape[0], target_class)


def synthetic_samples(count: int, seed: int, split: str = "test", recipe: str = "v1"):
    """The images of one split of `teleop detector synth --count COUNT --seed SEED --recipe RECIPE`,
    made in memory (default v1: the split the shipped detector's figures are on)."""
    from services.recognizer.perception.training.dataset import render, split_plan

    for index, s in enumerate(split_plan(count, seed)):
        if s != split:
            continue
        jpeg, box = render(index, seed, recipe=recipe)
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        h, w = image.shape[:2]
        truths = [] if box is None else [(box[0] / w, box[1] / h, box[2] / w, box[3] / h)]
        yield image, truths
