"""Bad frames give a clear outcome: a FrameError naming the reason, counted by the perceiver, never a crash."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from services.recognizer.perception.frames import FrameError, check_image, decode_frame
from services.recognizer.perception.perceiver import Perceiver, to_observation
from services.recognizer.perception.photo_stream import PhotoFrame
from shared.schemas import Frame


def jpeg_frame(image: np.ndarray, seq: int = 0, **over: object) -> Frame:
    ok, buf = cv2.imencode(".jpg", image)
    assert ok
    fields = dict(
        session="t",
        seq=seq,
        capture_time=time.time(),
        width=image.shape[1],
        height=image.shape[0],
        encoding="jpeg",
        data=buf.tobytes(),
    )
    fields.update(over)
    return Frame(**fields)


def test_decodes_jpeg_png_and_bgr8(photo: PhotoFrame) -> None:
    img = photo.image
    assert np.abs(decode_frame(jpeg_frame(img)).astype(int) - img).mean() < 3
    ok, png = cv2.imencode(".png", img)
    assert np.array_equal(decode_frame(jpeg_frame(img, encoding="png", data=png.tobytes())), img)
    raw = Frame(
        session="t", seq=1, capture_time=0.0, width=640, height=480, encoding="bgr8", data=img.tobytes()
    )
    assert np.array_equal(decode_frame(raw, expect_size=(640, 480)), img)


@pytest.mark.parametrize(
    ("over", "reason", "words"),
    [
        ({"data": b""}, "empty", "empty"),
        ({"data": b"\xff\xd8\xff\xe0 not really a jpeg"}, "corrupt", "corrupt jpeg"),
        ({"width": 320}, "size_mismatch", "header says 320x480"),
        ({"encoding": "bgr8", "data": b"\x00" * 100}, "size_mismatch", "bgr8 data is 100 bytes"),
    ],
)
def test_bad_frames_are_named(photo: PhotoFrame, over: dict, reason: str, words: str) -> None:
    with pytest.raises(FrameError, match=words) as info:
        decode_frame(jpeg_frame(photo.image, seq=9, **over))
    assert info.value.reason == reason
    assert "frame 9" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_truncated_jpeg_is_corrupt_or_decodes(photo: PhotoFrame) -> None:
    frame = jpeg_frame(photo.image)
    cut = frame.model_copy(update={"data": frame.data[:200]})
    with pytest.raises(FrameError, match="corrupt"):
        decode_frame(cut)


def test_wrong_size_for_this_camera(photo: PhotoFrame) -> None:
    small = cv2.resize(photo.image, (320, 240))
    with pytest.raises(FrameError, match="this camera sends 640x480") as info:
        decode_frame(jpeg_frame(small), expect_size=(640, 480))
    assert info.value.reason == "wrong_size"


def _huge_header_jpeg(image: np.ndarray) -> bytes:
    """A valid JPEG whose SOF0 header claims 60000x60000 px (cv2.imdecode raises, not returns None)."""
    data = bytearray(cv2.imencode(".jpg", image)[1].tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = (60000).to_bytes(2, "big") * 2
    return bytes(data)


def test_a_jpeg_claiming_a_huge_size_is_refused(photo: PhotoFrame) -> None:
    frame = jpeg_frame(photo.image, seq=5, data=_huge_header_jpeg(photo.image))
    with pytest.raises(FrameError, match="declares") as info:
        decode_frame(frame)
    assert info.value.reason == "size_mismatch"  # read off the header, before imdecode (was "corrupt")


def _png_declaring(width: int, height: int) -> bytes:
    """A PNG signature and IHDR declaring width x height, then a few bytes of pixel data."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        return struct.pack(">I", len(body)) + kind + body + crc

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" * (1 + 3 * min(width, 64)))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


@pytest.mark.parametrize(("width", "height"), [(30000, 30000), (12000, 12000), (8193, 480), (1280, 480)])
def test_the_encoded_size_is_checked_before_decoding(
    width: int, height: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A ~3 MB PNG of zeros can declare 30000x30000: imdecode allocated 2.7 GB before noticing."""
    import services.recognizer.perception.frames as frames

    def never(*args: object) -> None:
        raise AssertionError("imdecode ran on a frame its header already rules out")

    monkeypatch.setattr(frames.cv2, "imdecode", never)
    frame = Frame(
        session="t",
        seq=7,
        capture_time=0.0,
        width=640,
        height=480,
        encoding="png",
        data=_png_declaring(width, height),
    )
    with pytest.raises(FrameError, match="frame 7: the png data declares") as info:
        decode_frame(frame)
    assert info.value.reason == "size_mismatch"


@pytest.mark.parametrize("shape", [(1, 640, 3), (2000, 1, 3), (8, 8, 3)])
def test_slivers_of_images_are_too_small(shape: tuple[int, int, int], color_perceiver: Perceiver) -> None:
    img = np.full(shape, 128, np.uint8)
    with pytest.raises(FrameError) as info:
        check_image(img)
    assert info.value.reason == "too_small"
    frame = jpeg_frame(img, seq=6, encoding="png", data=cv2.imencode(".png", img)[1].tobytes())
    assert color_perceiver.process_frame(frame) is None  # counted, not raised


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((0, 640, 3), np.uint8),
        np.zeros((480, 640), np.uint8),
        np.zeros((480, 640, 3), np.float32),
        "x",
    ],
)
def test_check_image_rejects_non_images(image: object) -> None:
    with pytest.raises(FrameError):
        check_image(image)  # type: ignore[arg-type]


def test_perceiver_counts_rejections_and_survives(color_perceiver: Perceiver, photo: PhotoFrame) -> None:
    good = jpeg_frame(photo.image, seq=1)
    bad = [
        jpeg_frame(photo.image, seq=2, data=b""),
        jpeg_frame(photo.image, seq=3, data=b"garbage"),
        jpeg_frame(cv2.resize(photo.image, (320, 240)), seq=4),
    ]
    for frame in bad:
        assert color_perceiver.process_frame(frame, expect_size=(640, 480)) is None
    assert dict(color_perceiver.rejections.by_reason) == {"empty": 1, "corrupt": 1, "wrong_size": 1}
    result = color_perceiver.process_frame(good, expect_size=(640, 480))
    assert result is not None and result.seq == 1
    assert color_perceiver.rejections.total == 3


def test_no_person_and_empty_frames_give_all_nan_pose(color_perceiver: Perceiver) -> None:
    for image in (
        np.zeros((480, 640, 3), np.uint8),
        np.full((480, 640, 3), 255, np.uint8),
        np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8),
    ):
        result = color_perceiver.process(image, 5, 12.5)
        assert np.isnan(result.nodes[:7]).all()
        assert not result.person
        obs = to_observation(result, "default", dropped=3)
        assert obs.seq == 5 and obs.frame_time == 12.5 and obs.dropped_frames == 3
        assert np.isnan(obs.nodes[:7]).all()


def test_a_jpeg_with_an_exif_rotation_decodes_at_its_stored_size() -> None:
    """imdecode applied the EXIF rotation while the header check read the stored size: a
    rotated phone JPEG was refused whatever size its Frame declared."""
    import io

    from PIL import Image

    img = Image.fromarray(np.random.default_rng(0).integers(0, 255, (120, 200, 3), dtype=np.uint8))
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 degrees on display"
    buf = io.BytesIO()
    img.save(buf, "JPEG", exif=exif.tobytes())
    frame = Frame(
        session="s", seq=0, capture_time=0.0, width=200, height=120, encoding="jpeg", data=buf.getvalue()
    )
    assert decode_frame(frame).shape == (120, 200, 3)


def test_a_garbage_frame_is_refused_after_ultralytics_patched_pil() -> None:
    """Importing ultralytics swaps PIL's Image.open for one that tries to pip-install pi-heif on an
    unidentified image and raises ModuleNotFoundError offline; the header check must not use it.
    In a child process: importing ultralytics here, before the detector tests' prepare_offline(),
    would leave it configured online for the rest of the suite."""
    import subprocess
    import sys

    from tests.helpers import ROOT

    code = """
from services.recognizer.perception.detector.offline import prepare_offline
prepare_offline()
import numpy as np
import ultralytics.utils.patches
from PIL import Image
assert Image.open is not ultralytics.utils.patches._image_open, "the patch is not in place"
from services.recognizer.perception.frames import FrameError, decode_frame
from shared.schemas import Frame
frame = Frame(session="s", seq=1, capture_time=0.0, width=64, height=48, data=b"garbage")
try:
    decode_frame(frame)
except FrameError as e:
    print("refused:", e.reason)
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "refused:" in out.stdout, (out.stdout, out.stderr[-2000:])
