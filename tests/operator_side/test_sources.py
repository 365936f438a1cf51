"""Operator sources: scripts, keypoint sessions, image folders and videos, and their errors."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from services.operator_side.settings import OperatorSettings
from services.operator_side.sources import (
    ImageItem,
    KeypointItem,
    SourceError,
    open_source,
    parse_script,
)
from shared.sessions import SessionData, SessionFileError, save_session


def test_parse_script() -> None:
    segs = parse_script("idle:3,stab:5.5,idle:2")
    assert [(s.action, s.duration_s) for s in segs] == [(None, 3.0), ("stab", 5.5), (None, 2.0)]
    assert len(parse_script("demo")) >= 5
    for bad, needle in (("stab", "ACTION:SECONDS"), ("dance:3", "unknown action"), ("", "empty")):
        with pytest.raises(SourceError, match=needle):
            parse_script(bad)
    with pytest.raises(SourceError) as err:  # the idle word users type, not Segment's None
        parse_script("idle:3,stob:5")
    assert "expected one of idle, cut, stab, flip, push" in str(err.value) and "None" not in str(err.value)


def test_synthetic_source_yields_labelled_keypoints() -> None:
    src = open_source(OperatorSettings(source="synthetic", script="idle:1,cut:1"), False)
    items = list(src.items())
    assert len(items) == 40 and all(isinstance(i, KeypointItem) for i in items)
    assert items[0].nodes.shape == (8, 2) and items[0].nodes.dtype == np.float32
    assert items[0].label == -1 and items[-1].label == 0


def test_session_source_replays_file(tmp_path) -> None:
    nodes = np.random.default_rng(0).random((30, 8, 2)).astype(np.float32)
    labels = np.array([-1] * 10 + [2] * 20, np.int16)
    path = save_session(tmp_path / "s.npz", SessionData(nodes=nodes, labels=labels, fps=15.0))
    src = open_source(OperatorSettings(source="session", input=str(path)), False)
    assert src.fps == 15.0
    items = list(src.items())
    assert len(items) == 30 and items[-1].label == 2
    np.testing.assert_array_equal(items[5].nodes, nodes[5])


def test_session_source_errors_name_the_file(tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    np.savez(bad, nodes=np.zeros((5, 7, 2), np.float32))
    with pytest.raises(SessionFileError, match="bad.npz"):
        open_source(OperatorSettings(source="session", input=str(bad)), False)
    with pytest.raises(SourceError, match="--input"):
        open_source(OperatorSettings(source="session"), False)
    # an image folder needs one too (Path("") was the current directory)
    with pytest.raises(SourceError, match="--source images needs --input FOLDER"):
        open_source(OperatorSettings(source="images"), False)
    with pytest.raises(ValueError, match="seed"):  # failed only at the first frame, unnamed
        OperatorSettings(seed=-1)


def test_session_sources_that_cannot_be_replayed_are_refused(tmp_path) -> None:
    empty = save_session(
        tmp_path / "empty.npz",
        SessionData(nodes=np.zeros((0, 8, 2), np.float32), labels=np.zeros(0, np.int16)),
    )
    with pytest.raises(SourceError, match="empty.npz holds no frames"):  # with --loop it would spin
        open_source(OperatorSettings(source="session", input=str(empty), loop=True), False)
    other = save_session(
        tmp_path / "other.npz",
        SessionData(
            nodes=np.zeros((4, 8, 2), np.float32),
            labels=np.zeros(4, np.int16),
            classes=["push", "flip", "stab", "cut"],
        ),
    )
    with pytest.raises(SourceError, match="other.npz: classes"):  # its labels would be misread
        open_source(OperatorSettings(source="session", input=str(other)), False)


def test_image_folder_and_video(tmp_path) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((48, 64, 3), i * 40, np.uint8))
    src = open_source(OperatorSettings(source="images", input=str(folder)), False)
    items = list(src.items())
    assert len(items) == 3 and isinstance(items[0], ImageItem) and items[2].image[0, 0, 0] == 80
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for i in range(5):
        w.write(np.full((48, 64, 3), i * 50, np.uint8))
    w.release()
    src = open_source(OperatorSettings(source="video", input=str(video)), False)
    assert src.fps == 10.0 and len(list(src.items())) == 5
    src.close()


def test_missing_inputs_are_clear(tmp_path) -> None:
    with pytest.raises(SourceError, match="does not exist"):
        open_source(OperatorSettings(source="video", input=str(tmp_path / "nope.mp4")), False)
    with pytest.raises(SourceError, match="does not exist"):
        open_source(OperatorSettings(source="images", input=str(tmp_path / "nope")), False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="holds no"):
        open_source(OperatorSettings(source="images", input=str(tmp_path / "empty")), False)
    with pytest.raises(SourceError, match="camera index"):
        open_source(OperatorSettings(source="camera", input="front"), False)


def _undecodable_video(path) -> None:
    """An .avi that opens but whose every read fails (each frame's payload blanked)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for _ in range(5):
        writer.write(np.full((48, 64, 3), 128, np.uint8))
    writer.release()
    data = bytearray(path.read_bytes())
    k = data.find(b"movi")
    while (k := data.find(b"00dc", k)) >= 0:  # blank every frame's payload, keep the chunk headers
        n = int.from_bytes(data[k + 4 : k + 8], "little")
        data[k + 8 : k + 8 + n] = bytes(n)
        k += 8 + n
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("loop", [True, False])
def test_a_video_with_no_decodable_frame_is_refused_at_open(tmp_path, loop: bool) -> None:
    """It opens, but every read fails: with --loop rewinding for ever hung the operator; without
    it the operator exited 0 with "source ended after 0 frames", after the peer wait. Now the
    first frame is decoded when the source is opened, and the error names the file."""
    path = tmp_path / "v.avi"
    _undecodable_video(path)
    outcome: list[BaseException | object] = []

    def open_it() -> None:
        try:
            outcome.append(open_source(OperatorSettings(source="video", input=str(path), loop=loop), False))
        except BaseException as exc:  # noqa: BLE001 - handed to the assertion below
            outcome.append(exc)

    opener = threading.Thread(target=open_it, daemon=True)
    opener.start()
    opener.join(10.0)
    assert outcome, "opening the video source hung"
    assert isinstance(outcome[0], SourceError), outcome[0]
    assert "no decodable frames" in str(outcome[0]) and "v.avi" in str(outcome[0])


def _raw_mjpeg(path, n: int) -> None:
    """Concatenated JPEGs, no container: ffmpeg reads it, but cannot seek in it."""
    with path.open("wb") as f:
        for i in range(n):
            ok, buf = cv2.imencode(".jpg", np.full((48, 64, 3), 40 * i, np.uint8))
            assert ok
            f.write(buf.tobytes())


def test_a_looped_video_that_cannot_seek_plays_again(tmp_path) -> None:
    """A raw .mjpeg "seeks" to frame 0 and then reads nothing: --loop ended after the first pass
    with a false "no decodable frames". The capture is reopened instead."""
    path = tmp_path / "raw.mjpeg"
    _raw_mjpeg(path, 3)
    src = open_source(OperatorSettings(source="video", input=str(path), loop=True), False)
    try:
        it = src.items()
        values = [round(int(next(it).image[0, 0, 0]) / 40) for _ in range(8)]
    finally:
        src.close()
    assert values == [0, 1, 2, 0, 1, 2, 0, 1]
    src = open_source(OperatorSettings(source="video", input=str(path)), False)
    assert len(list(src.items())) == 3  # without --loop it ends after one pass
    src.close()


def test_a_video_source_closed_during_a_read_ends(tmp_path) -> None:
    """close() comes from the event loop while the reader thread may be in a read: no release
    inside the read, and the next item is the end."""
    path = tmp_path / "raw.mjpeg"
    _raw_mjpeg(path, 3)
    src = open_source(OperatorSettings(source="video", input=str(path), loop=True), False)
    it = src.items()
    next(it)
    src.close()
    src.close()  # the CLI closes it again after the service: harmless
    assert list(it) == []


def test_an_image_folder_whose_first_image_is_junk_is_refused_at_open(tmp_path) -> None:
    """Reported when the source is opened (before the 60 s peer wait), naming the file."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "a1.png").write_text("not a png")
    with pytest.raises(SourceError, match=r"a1\.png cannot be read"):
        open_source(OperatorSettings(source="images", input=str(folder)), False)


def test_a_video_folder_mixup_says_what_the_input_is(tmp_path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    with pytest.raises(SourceError, match="frames is a folder, not a video file"):
        open_source(OperatorSettings(source="video", input=str(folder)), False)
    video = tmp_path / "clip.mjpeg"
    _raw_mjpeg(video, 2)
    with pytest.raises(SourceError, match="clip.mjpeg is not a folder"):
        open_source(OperatorSettings(source="images", input=str(video)), False)


@pytest.mark.parametrize("fps", [1e6, 1e-3])
def test_a_session_with_an_implausible_frame_rate_plays_at_the_default(
    tmp_path, caplog: pytest.LogCaptureFixture, fps: float
) -> None:
    """fps=1e6 streamed at 18 kHz, fps=1e-3 would send a frame every 1000 s: the video rule."""
    path = save_session(
        tmp_path / "odd.npz",
        SessionData(nodes=np.zeros((4, 8, 2), np.float32), labels=np.zeros(4, np.int16), fps=fps),
    )
    with caplog.at_level("WARNING", logger="services.operator_side.sources"):
        src = open_source(OperatorSettings(source="session", input=str(path)), False)
    assert src.fps == 20.0
    assert any("odd.npz" in r.getMessage() and "'fps'" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="services.operator_side.sources"):
        src = open_source(OperatorSettings(source="session", input=str(path), fps=12.0), True)
    assert src.fps == 12.0 and not caplog.records  # an explicit --fps says it was chosen


def test_image_folder_plays_extracts_suffixes_in_natural_order(tmp_path) -> None:
    """frame_2 before frame_10 (a text sort put 10 second), and .tif / .webp as `teleop extract` reads them."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, suffix in ((1, ".png"), (2, ".tif"), (10, ".webp"), (3, ".jpg")):
        assert cv2.imwrite(str(folder / f"frame_{i}{suffix}"), np.full((48, 64, 3), i * 20, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    src = open_source(OperatorSettings(source="images", input=str(folder)), False)
    assert [p.name for p in src.paths] == ["frame_1.png", "frame_2.tif", "frame_3.jpg", "frame_10.webp"]
    values = [int(item.image[0, 0, 0]) for item in src.items()]
    assert [round(v / 20) for v in values] == [1, 2, 3, 10]


def test_a_video_with_an_implausible_frame_rate_is_named_in_a_warning(
    tmp_path, caplog: pytest.LogCaptureFixture
) -> None:
    video = tmp_path / "fast.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 500.0, (64, 48))
    for i in range(3):
        w.write(np.full((48, 64, 3), i * 50, np.uint8))
    w.release()
    with caplog.at_level("WARNING", logger="services.operator_side.sources"):
        src = open_source(OperatorSettings(source="video", input=str(video)), False)
    src.close()
    assert src.fps == 20.0  # the clamp stays
    assert any("fast.avi" in r.getMessage() and "500 fps" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="services.operator_side.sources"):
        src = open_source(OperatorSettings(source="video", input=str(video), fps=12.0), True)
    src.close()
    assert src.fps == 12.0 and not caplog.records  # an explicit --fps says it was chosen
