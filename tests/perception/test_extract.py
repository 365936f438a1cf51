"""`teleop extract` on a video made from the real photo, moved and scaled frame by frame: the nodes follow."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.recognizer.perception.photo_stream import operator_frame
from services.recognizer.perception.training.cli import main as perception_main
from shared.sessions import load_session

N_FRAMES = 14


def moves(i: int) -> dict:
    return {"dx": -30 + 5.0 * i, "dy": -1.0 * i, "scale": 0.9 - 0.004 * i, "sponge": (0.62 + 0.006 * i, 0.84)}


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    folder = tmp_path_factory.mktemp("clip")
    path = folder / "astronaut_moves.mp4"
    frames = [operator_frame(**moves(i)) for i in range(N_FRAMES)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, (640, 480))
    assert writer.isOpened()
    for f in frames:
        writer.write(f.image)
    writer.release()
    return path, frames


def test_extract_follows_known_shifts(clip: tuple[Path, list], tmp_path: Path) -> None:
    path, frames = clip
    preview = tmp_path / "preview.mp4"
    rc = perception_main(
        [
            "extract",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "--label",
            "push",
            "--preview",
            str(preview),
            "--no-progress",
        ]
    )
    assert rc == 0
    data = load_session(tmp_path / "out" / "astronaut_moves.npz")
    assert data.nodes.shape == (N_FRAMES, 8, 2) and data.fps == pytest.approx(20.0)
    assert (data.labels == 3).all() and data.classes == ["cut", "stab", "flip", "push"]
    assert data.meta["source"].endswith("astronaut_moves.mp4")
    # shoulders: where frame 0 puts them in photo coordinates, carried through each frame's shift and scale.
    # MediaPipe smooths over frames (a frame or two of lag at 100 px/s) and its shoulder height is not rigid
    # on this spacesuit (seen: ~15 px of drift as the photo rises and shrinks), hence the tolerances.
    f0, f_last = frames[0], frames[-1]
    for node in (0, 1):
        u = (data.nodes[0, node] * (640, 480) - f0.photo_origin) / f0.photo_scale
        for i, f in enumerate(frames):
            expect = (np.asarray(f.photo_origin) + f.photo_scale * u) / (640, 480)
            err_px = np.abs(data.nodes[i, node] - expect) * (640, 480)
            assert err_px[0] < 14 and err_px[1] < 22, f"frame {i} node {node}: off by {err_px} px"
        expect_dx = (f_last.photo_origin[0] + f_last.photo_scale * u[0]) - (
            f0.photo_origin[0] + f0.photo_scale * u[0]
        )
        seen_dx = (data.nodes[-1, node, 0] - data.nodes[0, node, 0]) * 640
        assert abs(seen_dx - expect_dx) < 0.2 * abs(expect_dx), (
            f"node {node} moved {seen_dx} px, expected {expect_dx}"
        )
    # the object node is the drawn sponge's centre in every frame
    for i, f in enumerate(frames):
        box = f.sponge_box
        centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        err = np.abs(data.nodes[i, 7] - centre) * (640, 480)
        assert (err < 8).all(), f"frame {i}: object node {data.nodes[i, 7]} vs sponge {centre}"
    # the preview is the same clip with the graph drawn on it
    cap = cv2.VideoCapture(str(preview))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES
    ok, first = cap.read()
    cap.release()
    assert ok and first.shape == (480, 640, 3)
    x, y = (data.nodes[0, 0] * (640, 480)).astype(int)
    patch = first[y - 2 : y + 3, x - 2 : x + 3].reshape(-1, 3).mean(0)
    assert patch[0] > 180 and patch[1] > 150 and patch[2] < 120  # the node's cyan dot is drawn there


def test_extract_image_folder_with_a_corrupt_image(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:03d}.jpg"), operator_frame(dx=4.0 * i).image)
    (folder / "003.jpg").write_bytes(b"\xff\xd8 this is not a jpeg")
    cv2.imwrite(str(folder / "004.png"), np.zeros((480, 640, 3), np.uint8))  # nobody there
    cv2.imwrite(str(folder / "005.png"), np.zeros((10, 10, 3), np.uint8))  # readable, too small
    rc = perception_main(
        ["extract", str(folder), "--out", str(tmp_path / "out"), "--fps", "15", "--no-progress"]
    )
    assert rc == 0
    data = load_session(tmp_path / "out" / "frames.npz")
    assert data.nodes.shape == (6, 8, 2) and data.fps == 15.0
    assert np.isnan(data.nodes[5]).all()  # the 10x10 image: not detected (was a FrameError traceback)
    assert (data.labels == -1).all()
    assert np.isfinite(data.nodes[:3, :2]).all()
    assert np.isnan(data.nodes[3]).all()  # the corrupt image: a frame of NaN, indices stay aligned
    assert np.isnan(data.nodes[4, :7]).all()
    assert json.loads(json.dumps(data.meta))["perception"]["visibility_floor"] == pytest.approx(0.05)


def test_extract_errors_are_clear(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert perception_main(["extract", str(tmp_path / "missing.mp4"), "--out", str(tmp_path)]) == 2
    assert "missing.mp4: no such file" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert perception_main(["extract", str(tmp_path / "empty"), "--out", str(tmp_path)]) == 2
    assert "holds no images" in capsys.readouterr().err
    assert (
        perception_main(["extract", str(tmp_path / "empty"), "--out", str(tmp_path), "--label", "wave"]) == 2
    )
    assert "unknown label 'wave'" in capsys.readouterr().err
    (tmp_path / "notavideo.mp4").write_bytes(b"nothing")
    assert perception_main(["extract", str(tmp_path / "notavideo.mp4"), "--out", str(tmp_path)]) == 2
    assert "not a video" in capsys.readouterr().err
    assert perception_main(["extract", str(tmp_path / "empty"), "--out", str(tmp_path), "--fps", "0"]) == 2
    assert (
        "fps (flag --fps): Input should be greater than 0" in capsys.readouterr().err
    )  # was a ZeroDivisionError


def _preview_frames(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return n


def test_image_folder_in_natural_order_with_an_aligned_preview(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """frame_2 before frame_10 (a text sort played 0, 1, 10, 2), and a preview frame for every
    session frame, an unreadable first image included (the preview skipped it, so it ran one short)."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "frame_0.jpg").write_bytes(b"not an image")
    for i in (1, 2, 10):
        cv2.imwrite(str(folder / f"frame_{i}.png"), operator_frame(sponge=(0.2 + 0.04 * i, 0.85)).image)
    capsys.readouterr()  # the command's log goes to stderr (its setup_logging replaces caplog's handler)
    rc = perception_main(
        ["extract", str(folder), "--out", str(tmp_path / "out"), "--preview", str(tmp_path / "pv")]
        # the drawn sponge jumps 0.3 of the width between frame_2 and frame_10, faster than the
        # box selection's jump gate lets a node move: by score, each frame stands alone
        + ["--backend", "color", "--no-progress", "--box-select", "score"]
    )
    assert rc == 0
    data = load_session(tmp_path / "out" / "imgs.npz")
    assert data.nodes.shape[0] == 4 and np.isnan(data.nodes[0]).all()
    np.testing.assert_allclose(data.nodes[1:, 7, 0], [0.24, 0.28, 0.6], atol=0.01)
    preview = tmp_path / "pv.mp4"  # no suffix given: .mp4, as with several inputs
    assert data.meta["preview"] == str(preview)
    assert _preview_frames(preview) == 4
    assert f"and preview {preview}" in capsys.readouterr().err


def test_a_preview_with_no_processed_frame_is_not_announced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "broken"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"not an image")
    capsys.readouterr()  # the command's log goes to stderr (its setup_logging replaces caplog's handler)
    preview = tmp_path / "pv.mp4"
    rc = perception_main(
        ["extract", str(folder), "--out", str(tmp_path / "out"), "--preview", str(preview)]
        + ["--backend", "color", "--no-progress"]
    )
    assert rc == 0
    assert "preview" not in load_session(tmp_path / "out" / "broken.npz").meta
    assert not preview.exists()
    log = capsys.readouterr().err
    assert "and preview" not in log and "no preview was written" in log


def test_dot_names_its_session_after_the_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "clipdir"
    folder.mkdir()
    cv2.imwrite(str(folder / "000.jpg"), operator_frame().image)
    monkeypatch.chdir(folder)
    out = tmp_path / "out"
    assert perception_main(["extract", ".", "--out", str(out), "--backend", "color", "--no-progress"]) == 0
    assert [p.name for p in out.iterdir()] == ["clipdir.npz"]  # was out/.npz


def test_every_input_is_checked_before_any_is_processed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "good"
    folder.mkdir()
    cv2.imwrite(str(folder / "000.jpg"), operator_frame().image)
    out = tmp_path / "out"
    rc = perception_main(
        ["extract", str(folder), str(tmp_path / "typo.mp4"), "--out", str(out), "--backend", "color"]
    )
    assert rc == 2 and "typo.mp4: no such file" in capsys.readouterr().err
    assert not (out / "good.npz").exists()  # was written, minutes before the typo failed


def test_extract_refuses_bad_detector_settings_up_front(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "good"
    folder.mkdir()
    cv2.imwrite(str(folder / "000.jpg"), operator_frame().image)
    for flags, words in (
        (["--backend", "yolo", "--weights", str(tmp_path / "none.onnx")], "none.onnx does not exist"),
        (["--weights", str(tmp_path / "notes.txt")], "must be a .onnx or .pt file"),
        (["--color-low", "40,110,120", "--color-high", "20,255,255"], "is below color_low"),
    ):
        assert perception_main(["extract", str(folder), "--out", str(tmp_path / "out"), *flags]) == 2
        err = capsys.readouterr().err
        assert err.startswith("teleop extract: ") and words in err and "Traceback" not in err
