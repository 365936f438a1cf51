"""Issue 24: the sponge-free evaluation photographs, the v2 scenes that never use them, and bad detector files."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.recognizer.perception.settings import PerceptionSettings
from services.recognizer.perception.training import scene
from services.recognizer.perception.training.cli import main as perception_main
from services.recognizer.perception.training.negatives import (
    EVALUATION_STEMS,
    WITH_PEOPLE,
    evaluate_negatives,
    evaluation_photos,
    fit_frame,
)
from services.recognizer.perception.training.person import TRAINING_PHOTOS, training_photos
from shared.sessions import load_session


def test_the_evaluation_set_is_the_installed_colour_photographs() -> None:
    photos = evaluation_photos()
    assert tuple(name for name, _ in photos) == EVALUATION_STEMS
    assert WITH_PEOPLE <= set(EVALUATION_STEMS)
    for name, image in photos:
        assert image.ndim == 3 and image.shape[2] == 3, name
        frame = fit_frame(image)
        assert frame.shape == (480, 640, 3)


def test_training_never_sees_an_evaluation_photograph(monkeypatch: pytest.MonkeyPatch) -> None:
    """Recipe v2 draws its photographs from person.py's list only (the legacy list holds
    coffee, chelsea, rocket, ...), and none of those files is one of the evaluation set's."""
    assert not {Path(rel).stem for _, rel in TRAINING_PHOTOS} & set(EVALUATION_STEMS)
    eval_pixels = {hash(cv2.resize(img, (16, 16)).tobytes()) for _, img in evaluation_photos()}
    assert not {hash(cv2.resize(img, (16, 16)).tobytes()) for img in training_photos()} & eval_pixels

    def legacy(*_a, **_k):
        raise AssertionError("recipe v2 used the legacy photo list")

    monkeypatch.setattr(scene, "_photos", legacy)
    rng = np.random.default_rng(5)
    for _ in range(12):  # any of v2's draws reaching the legacy photographs raises
        scene.make_scene(rng, 320, 240, recipe="v2")
    # a person is drawn with skin and clothing on a plain frame
    img = np.full((240, 320, 3), 128, np.uint8)
    from services.recognizer.perception.training.person import draw_person

    mask = draw_person(np.random.default_rng(1), img)
    assert mask.any() and (img[mask > 0] != 128).any(axis=-1).mean() > 0.9


def test_recipe_v1_is_the_shipped_detectors_data_unchanged() -> None:
    """v1 makes no draw of v2's (no person, the legacy photos): the committed test split's images
    stay those the shipped figures were measured on (test_committed_detector re-measures them)."""
    a = scene.make_scene(np.random.default_rng(123), 320, 240, recipe="v1")
    b = scene.make_scene(np.random.default_rng(123), 320, 240)  # v1 is make_scene's default
    assert np.array_equal(a.image, b.image) and a.box == b.box


def _tiny_onnx(path: Path, outputs: int) -> Path:
    """A valid ONNX graph images [1, 3, 32, 32] -> [1, outputs, 10] (a YOLO head's layout)."""
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 32, 32])
    y = helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, outputs, 10])
    shape = helper.make_tensor("shape", TensorProto.INT64, [3], [1, outputs, -1])
    node = helper.make_node("Reshape", ["images", "shape"], ["output0"])
    graph = helper.make_graph([node], "g", [x], [y], initializer=[shape])
    onnx.save(helper.make_model(graph), str(path))
    return path


def test_a_detector_file_that_is_not_a_one_class_yolo_is_refused_naming_it(tmp_path: Path) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a model")
    with pytest.raises(ValueError, match=r"junk\.onnx: not an ONNX model"):
        PerceptionSettings(weights=junk)
    many = _tiny_onnx(tmp_path / "coco.onnx", 84)  # 80 classes
    with pytest.raises(ValueError, match=r"coco\.onnx: a YOLO detector of 80 classes, expected one"):
        PerceptionSettings(weights=many, backend="yolo")
    other = _tiny_onnx(tmp_path / "other.onnx", 3)  # not a detection head
    with pytest.raises(ValueError, match=r"other\.onnx: not a YOLO detection export"):
        PerceptionSettings(weights=other)
    pt = tmp_path / "fake.pt"
    pt.write_bytes(b"pickle? no")
    with pytest.raises(ValueError, match=r"fake\.pt: not a PyTorch checkpoint"):
        PerceptionSettings(weights=pt)
    assert PerceptionSettings(weights=_tiny_onnx(tmp_path / "one.onnx", 5)).weights.name == "one.onnx"
    # the command line says so with rc 2 before any work
    rc = perception_main(["detector", "eval", "--weights", str(many), "--negatives", str(tmp_path)])
    assert rc == 2


def test_negatives_evaluation_counts_images_and_frames(tmp_path: Path) -> None:
    photos = dict(evaluation_photos())
    images = [("astronaut", fit_frame(photos["astronaut"])), ("coffee", fit_frame(photos["coffee"]))]
    s = PerceptionSettings(backend="color", detect_every=1)
    r = evaluate_negatives(images, s, frames=2)
    assert r.images == 2 and r.frames == 4 and r.with_people == 1
    assert [x.name for x in r.per_image] == ["astronaut", "coffee"]
    assert 0 <= r.frames_with_node <= 4 and r.box_select == "track"
    d = r.as_dict()
    assert d["frame_false_positive_rate"] == pytest.approx(r.frames_with_node / 4, abs=1e-4)
    assert "of 2 images report a sponge" in r.summary()


def test_extract_of_a_folder_with_no_sponge_runs_to_the_end_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "empty"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"f{i}.png"), np.full((480, 640, 3), 90 + 10 * i, np.uint8))
    rc = perception_main(
        ["extract", str(folder), "--out", str(tmp_path / "out"), "--backend", "color", "--no-progress"]
    )
    assert rc == 0
    data = load_session(tmp_path / "out" / "empty.npz")
    assert data.nodes.shape[0] == 3 and data.meta["object_node_share"] == 0.0
    assert "object node in 0 of 3 frames (0.0%): no sponge found anywhere" in capsys.readouterr().err
    json.dumps(data.meta)  # the meta stays JSON
