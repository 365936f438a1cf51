"""A 640x480 "operator at a table" frame built from a real photograph, with a sponge drawn in.

There is no camera here, so the tests, the benchmark and `teleop extract`'s self-check use the
one real photo of a person that ships with scikit-image (`skimage.data.astronaut()`), scaled
into the upper part of a 640x480 frame above a plain table, plus a synthetic sponge (the same
drawing as the detector's training set). Shifting and scaling the photo frame by frame gives a
video whose node positions are known to follow those shifts.

The photo ends at the astronaut's chest: her right hand lies below its edge, so MediaPipe's
wrist and finger landmarks are its extrapolation into the table area, with visibility ~0.2.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from services.recognizer.perception.detector.sponge import SpongeStyle, draw_sponge, mask_box

WIDTH, HEIGHT = 640, 480
TABLE_BGR = (70, 105, 140)


@lru_cache(maxsize=1)
def astronaut_bgr() -> np.ndarray:
    import skimage.data

    return cv2.cvtColor(np.asarray(skimage.data.astronaut()), cv2.COLOR_RGB2BGR)


@dataclass(frozen=True)
class PhotoFrame:
    image: np.ndarray
    sponge_box: tuple[float, float, float, float] | None  # normalised x1, y1, x2, y2
    photo_origin: tuple[float, float]  # top-left of the photo in the frame, px
    photo_scale: float  # photo px -> frame px


def operator_frame(
    dx: float = 0.0,
    dy: float = 0.0,
    scale: float = 0.9,
    sponge: tuple[float, float] | None = (0.68, 0.85),
    sponge_length: float = 90.0,
    sponge_angle: float = 20.0,
    width: int = WIDTH,
    height: int = HEIGHT,
) -> PhotoFrame:
    """The photo scaled by `scale` (of its 512 px), centred horizontally, shifted by (dx, dy) px.

    `sponge` is the sponge's centre as a fraction of the frame, None for no sponge.
    """
    photo = astronaut_bgr()
    frame = np.empty((height, width, 3), np.uint8)
    frame[:] = TABLE_BGR
    size = int(round(photo.shape[0] * scale))
    scaled = cv2.resize(photo, (size, size), interpolation=cv2.INTER_AREA)
    x0 = int(round((width - size) / 2 + dx))
    y0 = int(round(dy))
    # paste the part of the photo that lies inside the frame
    fx0, fy0 = max(0, x0), max(0, y0)
    fx1, fy1 = min(width, x0 + size), min(height, y0 + size)
    if fx1 > fx0 and fy1 > fy0:
        frame[fy0:fy1, fx0:fx1] = scaled[fy0 - y0 : fy1 - y0, fx0 - x0 : fx1 - x0]
    box = None
    if sponge is not None:
        mask = draw_sponge(
            frame,
            (sponge[0] * width, sponge[1] * height),
            sponge_length,
            1.6,
            sponge_angle,
            SpongeStyle(),
            np.random.default_rng(0),
        )
        px = mask_box(mask)
        if px is not None:
            box = (px[0] / width, px[1] / height, px[2] / width, px[3] / height)
    return PhotoFrame(frame, box, (float(x0), float(y0)), size / photo.shape[0])
