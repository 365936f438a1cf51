"""Detector pieces without trained weights: the sponge drawing, the dataset, the colour backend, YOLO decoding, mAP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.recognizer.perception.detector.backends import (
    Box,
    ColorDetector,
    decode_yolo,
    letterbox,
    make_detector,
    run_shape,
)
from services.recognizer.perception.detector.sponge import draw_sponge, mask_box
from services.recognizer.perception.photo_stream import operator_frame
from services.recognizer.perception.training.dataset import render, split_counts, split_plan, synthesize
from services.recognizer.perception.training.evaluate import average_precision, evaluate, read_yolo_label


def test_drawn_sponge_mask_and_box() -> None:
    img = np.full((480, 640, 3), 60, np.uint8)
    mask = draw_sponge(img, (320, 240), 100, aspect=2.0, angle_deg=0)
    x1, y1, x2, y2 = mask_box(mask)
    assert abs((x2 - x1) - 100) <= 4 and abs((y2 - y1) - 50) <= 12  # 50 tall + the side face
    assert img[240, 320, 1] > 150  # yellow: strong green and red, little blue
    assert img[240, 320, 0] < img[240, 320, 2]
    rotated = draw_sponge(img.copy(), (320, 240), 100, aspect=2.0, angle_deg=90)
    rx1, ry1, rx2, ry2 = mask_box(rotated)
    assert ry2 - ry1 > rx2 - rx1  # turned on end
    with pytest.raises(ValueError, match="uint8"):
        draw_sponge(np.zeros((10, 10), np.uint8), (5, 5), 5)


def test_dataset_layout_split_and_reproducibility(tmp_path: Path) -> None:
    yaml_path = synthesize(tmp_path / "ds", 10, seed=3, progress=False)
    text = yaml_path.read_text()
    assert "train: images/train" in text and "test: images/test" in text and "0: sponge" in text
    counts = {s: len(list((tmp_path / "ds" / "images" / s).glob("*.jpg"))) for s in ("train", "val", "test")}
    assert counts == {"train": 7, "val": 2, "test": 1}
    plan = split_plan(10, 3)
    for index, split in enumerate(plan):
        jpeg, box = render(index, 3)
        assert (tmp_path / "ds" / "images" / split / f"{index:05d}.jpg").read_bytes() == jpeg
        labels = read_yolo_label(tmp_path / "ds" / "labels" / split / f"{index:05d}.txt", 640, 480)
        if box is None:
            assert labels == []
        else:
            ((x1, y1, x2, y2),) = labels
            assert np.allclose([x1 * 640, y1 * 480, x2 * 640, y2 * 480], box, atol=0.01)
    assert (split_counts(230).train, split_counts(230).val, split_counts(230).test) == (
        161,
        46,
        23,
    )  # the paper's
    with pytest.raises(ValueError, match="at least 3"):
        split_counts(2)
    # a second run into the same folder would leave the first run's images in other splits
    with pytest.raises(FileExistsError, match="already holds a dataset"):
        synthesize(tmp_path / "ds", 20, seed=3, progress=False)


def test_data_yaml_quotes_its_path(tmp_path: Path) -> None:
    import yaml

    from services.recognizer.perception.training.dataset import write_data_yaml

    root = tmp_path / "my sponges #2: kitchen"
    root.mkdir()
    assert yaml.safe_load(write_data_yaml(root).read_text())["path"] == str(root.resolve())


def test_polygon_labels_are_read_as_their_bounding_box(tmp_path: Path) -> None:
    label = tmp_path / "a.txt"
    label.write_text("0 0.1 0.2 0.5 0.2 0.5 0.6 0.1 0.6\n0 0.5 0.5 0.2 0.2\n")
    boxes = read_yolo_label(label, 640, 480)
    assert np.allclose(boxes, [(0.1, 0.2, 0.5, 0.6), (0.4, 0.4, 0.6, 0.6)])


def test_the_onnx_export_follows_imgsz(tmp_path: Path) -> None:
    """It was a fixed 256x320 whatever --imgsz the model was trained at."""
    import json

    from services.recognizer.perception.training.train import export_shape

    data = tmp_path / "data.yaml"
    assert export_shape(data, 320) == (256, 320)  # no manifest: a 640x480 camera
    assert export_shape(data, 640) == (480, 640)
    (tmp_path / "manifest.json").write_text(json.dumps({"size": [1280, 720]}))
    assert export_shape(data, 640) == (384, 640)


def test_color_backend_finds_drawn_sponge() -> None:
    frame = operator_frame(sponge=(0.3, 0.8), sponge_angle=35)
    boxes = ColorDetector().detect(frame.image)
    assert boxes
    cx, cy = boxes[0].center
    tx, ty = (frame.sponge_box[0] + frame.sponge_box[2]) / 2, (frame.sponge_box[1] + frame.sponge_box[3]) / 2
    assert abs(cx - tx) * 640 < 6 and abs(cy - ty) * 480 < 6
    assert (
        ColorDetector().detect(operator_frame(sponge=None).image) == []
    )  # her hair and the flag are not sponges


def test_color_backend_rejects_bad_bounds() -> None:
    with pytest.raises(ValueError, match="low <= high"):
        ColorDetector((40, 0, 0), (20, 255, 255))
    # 256 wrapped to 0 in uint8 and the backend silently found nothing
    with pytest.raises(ValueError, match="outside H 0-179"):
        ColorDetector((20, 110, 120), (36, 256, 256))
    from services.recognizer.perception.settings import PerceptionSettings

    with pytest.raises(ValueError, match="color_high"):
        PerceptionSettings(color_high=[36, 256, 256])
    with pytest.raises(ValueError, match="color_low"):
        PerceptionSettings(color_low=[20, 110])


def test_letterbox_of_an_extreme_aspect_ratio_keeps_a_pixel() -> None:
    """16x8192 passes the frame checks; its scaled width rounded to 0 and cv2.resize asserted."""
    padded, _, _ = letterbox(np.zeros((8192, 16, 3), np.uint8), (256, 320))
    assert padded.shape == (256, 320, 3)


def test_letterbox_matches_run_shape() -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    assert run_shape(640, 480, 320) == (256, 320)
    padded, scale, pad = letterbox(img, (256, 320))
    assert padded.shape == (256, 320, 3) and scale == 0.5 and pad == (0, 8)
    assert padded[0, 0, 0] == 114 and padded[100, 100, 0] == 0


def test_decode_yolo_maps_boxes_back_and_suppresses_duplicates() -> None:
    # two overlapping candidates for one object and one weak elsewhere, in 320x256 input pixels
    pred = np.array(
        [
            [160.0, 162.0, 40.0],  # cx
            [128.0, 130.0, 40.0],  # cy
            [40.0, 40.0, 10.0],  # w
            [20.0, 20.0, 10.0],  # h
            [0.9, 0.6, 0.1],
        ],  # score of class 0
        np.float32,
    )
    boxes = decode_yolo(pred, scale=0.5, pad=(0, 8), size=(640, 480), conf=0.25)
    assert len(boxes) == 1  # NMS merged the two, the weak one is below conf
    b = boxes[0]
    assert b.score == pytest.approx(0.9)
    assert np.allclose(
        b.as_tuple(),
        ((160 - 20) / 320, (128 - 10 - 8) / 240, (160 + 20) / 320, (128 + 10 - 8) / 240),
        atol=1e-6,
    )
    assert decode_yolo(pred, 0.5, (0, 8), (640, 480), conf=0.95) == []


def test_average_precision_known_cases() -> None:
    assert average_precision(np.array([0.9]), np.array([True]), 1) == pytest.approx(1.0)
    assert average_precision(np.array([]), np.array([], bool), 3) == 0.0
    # one hit ranked below one false positive, one object: precision 0.5 at full recall
    assert average_precision(np.array([0.9, 0.8]), np.array([False, True]), 1) == pytest.approx(0.5)


class _Fixed:
    name = "fixed"

    def __init__(self, boxes: list[Box]) -> None:
        self.boxes = boxes

    def detect(self, image: np.ndarray) -> list[Box]:
        return list(self.boxes)


def test_evaluate_perfect_shifted_and_empty() -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    truth = (0.2, 0.2, 0.4, 0.4)
    perfect = evaluate(_Fixed([Box(*truth, 0.9)]), [(img, [truth])] * 3)
    assert perfect.map50 == pytest.approx(1.0) and perfect.map50_95 == pytest.approx(1.0)
    assert perfect.hit_rate == 1.0 and perfect.mean_center_error_px == pytest.approx(0.0)
    # shifted by 10% of the box: IoU 0.82, counted at 0.50..0.80 only
    shifted = evaluate(_Fixed([Box(0.22, 0.2, 0.42, 0.4, 0.9)]), [(img, [truth])])
    assert shifted.map50 == pytest.approx(1.0) and shifted.map50_95 == pytest.approx(0.7)
    empty = evaluate(_Fixed([Box(*truth, 0.9)]), [(img, [])])
    assert empty.false_node_rate == 1.0


def test_auto_backend_without_weights_is_color(tmp_path: Path) -> None:
    assert make_detector("auto", tmp_path / "missing.onnx").name == "color"
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        make_detector("yolo", tmp_path / "missing.onnx")
    with pytest.raises(ValueError, match="unknown detector backend"):
        make_detector("sift", tmp_path / "missing.onnx")


def test_evaluator_reads_a_roboflow_export(tmp_path: Path) -> None:
    """Roboflow's "YOLOv11" export: train/valid/test folders beside data.yaml, paths given as ../x/images."""
    import shutil

    src = tmp_path / "synth"
    synthesize(src, 10, seed=4, progress=False)
    export = tmp_path / "roboflow"
    for ours, theirs in (("train", "train"), ("val", "valid"), ("test", "test")):
        for kind in ("images", "labels"):
            shutil.copytree(src / kind / ours, export / theirs / kind)
    (export / "data.yaml").write_text(
        "train: ../train/images\nval: ../valid/images\ntest: ../test/images\nnc: 1\nnames: ['sponge']\n"
    )
    from services.recognizer.perception.training.evaluate import dataset_samples, split_items

    items = split_items(export / "data.yaml", "val")
    assert len(items) == 2 and all(label.parent == export / "valid" / "labels" for _, label in items)
    truth = [boxes for _, boxes in dataset_samples(export / "data.yaml", "test")]
    assert len(truth) == 1
    with pytest.raises(ValueError, match="no 'extra' split"):
        split_items(export / "data.yaml", "extra")


def test_color_score_ranks_the_boxes_as_the_backend_orders_them() -> None:
    """A large sponge a hand partly covers against a small filled yellow patch: both used to score
    1.0 (fill and size saturate), so the perceiver's max-score pick was the patch."""
    import cv2

    img = np.full((480, 640, 3), (70, 105, 140), np.uint8)
    cv2.rectangle(img, (400, 300), (520, 380), (0, 220, 240), -1)  # the sponge, 120x80 px
    cv2.rectangle(img, (400, 300), (460, 330), (60, 80, 120), -1)  # a hand over one corner
    cv2.rectangle(img, (100, 100), (124, 124), (0, 220, 240), -1)  # a sticky note
    boxes = ColorDetector().detect(img)
    assert len(boxes) == 2
    assert [b.score for b in boxes] == sorted((b.score for b in boxes), reverse=True)
    best = max(boxes, key=lambda b: b.score)
    assert best is boxes[0]
    assert abs(best.center[0] * 640 - 460) < 4 and abs(best.center[1] * 480 - 340) < 4
    assert 0.25 <= best.score <= 1.0 and boxes[1].score < 0.25


def test_scenes_of_a_wide_low_frame() -> None:
    """640x100: the sponge's length follows the width, and half of it exceeded half the height
    (rng.uniform(high < low) raised ValueError from `teleop detector synth --height 100`)."""
    from services.recognizer.perception.training.scene import make_scene

    for seed in range(12):
        scene = make_scene(np.random.default_rng(seed), 640, 100)
        assert scene.image.shape == (100, 640, 3)
        if scene.box is not None:
            x1, y1, x2, y2 = scene.box
            assert 0 <= x1 < x2 <= 640 and 0 <= y1 < y2 <= 100


def test_perception_settings_refuse_what_the_detector_would_crash_on(tmp_path: Path) -> None:
    from services.recognizer.perception.settings import PerceptionSettings

    with pytest.raises(ValueError, match="color_high .* is below color_low"):
        PerceptionSettings(color_low=[30, 110, 120], color_high=[20, 255, 255])
    with pytest.raises(ValueError, match=r"must be a \.onnx or \.pt file"):
        PerceptionSettings(weights=tmp_path / "notes.txt")
    with pytest.raises(ValueError, match="backend 'yolo' needs detector weights"):
        PerceptionSettings(backend="yolo", weights=tmp_path / "none.onnx")
    assert PerceptionSettings(weights=tmp_path / "none.onnx").backend == "auto"  # auto falls back


def test_prepare_offline_provides_the_unicode_font(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A class name that is not ASCII makes ultralytics' plotting ask for Arial.Unicode.ttf (a download)."""
    from services.recognizer.perception.detector.offline import prepare_offline

    for var in ("YOLO_OFFLINE", "YOLO_VERBOSE"):  # prepare_offline sets them: restore after
        monkeypatch.setenv(var, "1" if var == "YOLO_OFFLINE" else "False")
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "cfg"))
    cfg = prepare_offline()
    fonts = cfg / "Ultralytics"
    assert (fonts / "Arial.ttf").stat().st_size > 100_000
    assert (fonts / "Arial.Unicode.ttf").read_bytes() == (fonts / "Arial.ttf").read_bytes()
