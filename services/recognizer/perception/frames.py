"""Turn a `shared.schemas.Frame` into a BGR image, or say exactly why it cannot be used.

Perception must never crash on a bad frame: an empty payload, a corrupt JPEG, a buffer that does
not match its header's size or one of the wrong size for this camera is a `FrameError` (a
ValueError) whose message names the frame and the reason, and `RejectionCounter` counts and logs
them (rate-limited) so a service can report them in its heartbeat.
"""

from __future__ import annotations

import io
import logging
import sys
import warnings
from collections import Counter
from typing import Any

import cv2
import numpy as np

from shared.logs import RateLimitedLog
from shared.schemas import Frame

log = logging.getLogger(__name__)


class FrameError(ValueError):
    """A frame that cannot be turned into an image; `reason` is a short key for counting."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


#: Largest image side accepted: the wire schema's limit for Frame.width / height.
MAX_SIDE = 8192

#: Smallest image side accepted: a camera frame is far larger, and the letterbox to the detector's
#: input (and the colour backend's downscale) would round a thinner image to 0 px.
MIN_SIDE = 16


def check_image(image: np.ndarray, what: str = "image") -> np.ndarray:
    """An HxWx3 uint8 BGR image, or FrameError."""
    if not isinstance(image, np.ndarray):
        raise FrameError(f"{what} is a {type(image).__name__}, not a numpy array", "not_array")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        raise FrameError(f"{what} has shape {image.shape}, expected (H, W, 3)", "bad_shape")
    if image.dtype != np.uint8:
        raise FrameError(f"{what} has dtype {image.dtype}, expected uint8", "bad_dtype")
    if min(image.shape[:2]) < MIN_SIDE:  # the resizes to the models' inputs would reach 0 px
        raise FrameError(
            f"{what} is {image.shape[1]}x{image.shape[0]}, under {MIN_SIDE} px a side", "too_small"
        )
    return image


def decode_frame(frame: Frame, expect_size: tuple[int, int] | None = None) -> np.ndarray:
    """The frame's image as HxWx3 uint8 BGR; `expect_size` is (width, height) if the camera's is known."""
    name = f"frame {frame.seq}"
    if not frame.data:
        raise FrameError(f"{name}: empty image data", "empty")
    if frame.encoding == "bgr8":
        need = frame.width * frame.height * 3
        if len(frame.data) != need:
            raise FrameError(
                f"{name}: bgr8 data is {len(frame.data)} bytes, {frame.width}x{frame.height} needs {need}",
                "size_mismatch",
            )
        image = np.frombuffer(frame.data, np.uint8).reshape(frame.height, frame.width, 3)
    else:
        declared = _encoded_size(frame.data)
        if declared is None:
            raise FrameError(
                f"{name}: corrupt {frame.encoding} ({len(frame.data)} bytes have no readable image header)",
                "corrupt",
            )
        # checked before decoding: a small payload can declare a huge image (a PNG of
        # 30000x30000 zeros is ~3 MB) and imdecode would allocate all of it first
        if declared == _TOO_LARGE or max(declared) > MAX_SIDE:
            what = "more pixels than PIL reads" if declared == _TOO_LARGE else f"{declared[0]}x{declared[1]}"
            raise FrameError(
                f"{name}: the {frame.encoding} data declares {what}, over {MAX_SIDE} px a side "
                f"(the header says {frame.width}x{frame.height})",
                "size_mismatch",
            )
        if declared != (frame.width, frame.height):
            raise FrameError(
                f"{name}: the {frame.encoding} data declares {declared[0]}x{declared[1]} "
                f"but the header says {frame.width}x{frame.height}",
                "size_mismatch",
            )
        try:
            image = cv2.imdecode(
                np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
            )
        except cv2.error:  # e.g. a header that declares an image too large to allocate
            image = None
        if image is None:
            raise FrameError(
                f"{name}: corrupt {frame.encoding} ({len(frame.data)} bytes do not decode)", "corrupt"
            )
        if image.shape[1] != frame.width or image.shape[0] != frame.height:
            raise FrameError(
                f"{name}: decoded {image.shape[1]}x{image.shape[0]} but the header says {frame.width}x{frame.height}",
                "size_mismatch",
            )
    check_image(image, name)
    if expect_size is not None and (image.shape[1], image.shape[0]) != tuple(expect_size):
        raise FrameError(
            f"{name}: {image.shape[1]}x{image.shape[0]} image, this camera sends {expect_size[0]}x{expect_size[1]}",
            "wrong_size",
        )
    return image


_TOO_LARGE = (-1, -1)  # the header declares more pixels than PIL will even describe


def _encoded_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) an encoded image's header declares, read without decoding it; None if unreadable.

    PIL's `Image.open` parses the header only. Its own decompression-bomb check raises for a
    header over ~179 M pixels: that is `_TOO_LARGE`, for the caller to reject.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with _pil_open()(io.BytesIO(data), formats=("JPEG", "PNG")) as im:
                return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError:
        return _TOO_LARGE
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError):
        return None


def _pil_open() -> Any:
    """PIL's own `Image.open`. Importing ultralytics replaces it with a wrapper that, on an image
    PIL cannot identify (a corrupt frame), tries to pip-install pi-heif and raises
    ModuleNotFoundError offline: a download at run time, and a traceback for a frame that should
    be counted and dropped. The wrapper keeps the original as `_image_open`."""
    from PIL import Image

    patches = sys.modules.get("ultralytics.utils.patches")
    return getattr(patches, "_image_open", Image.open)


class RejectionCounter:
    """Counts rejected frames by reason and logs them, at most once per `interval_s`."""

    def __init__(self, logger: logging.Logger | None = None, interval_s: float = 5.0) -> None:
        self.by_reason: Counter[str] = Counter()
        self._log = RateLimitedLog(logger or log, interval_s)

    def reject(self, error: FrameError) -> None:
        self.by_reason[error.reason] += 1
        self._log.warning("rejected %s", error)

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())
