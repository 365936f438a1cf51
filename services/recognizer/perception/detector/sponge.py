"""Draw a kitchen sponge into a BGR image: the one object the detector is trained to find.

The same drawing serves the synthetic training set, the tests and the benchmark, so every
sponge the project makes looks alike: a rounded, porous, yellow block (sometimes with a green
scouring layer), seen from above at any rotation and size, with a darker side face for depth.
`draw_sponge` returns the sponge's pixel mask so callers can occlude it and take the box of what
stays visible.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SpongeStyle:
    """Looks of one sponge; `random_style` draws one."""

    hsv: tuple[float, float, float] = (27.0, 190.0, 235.0)  # OpenCV HSV (H in 0..180)
    scour: bool = False  # green scouring layer along one long side
    scour_frac: float = 0.3
    corner_frac: float = 0.18  # corner radius / short side
    pore_density: float = 0.25
    thickness_frac: float = 0.18  # visible side face / short side
    light_angle: float = 0.0  # direction the shading gradient comes from, rad


def random_style(rng: np.random.Generator) -> SpongeStyle:
    return SpongeStyle(
        hsv=(float(rng.uniform(20, 34)), float(rng.uniform(130, 240)), float(rng.uniform(170, 255))),
        scour=bool(rng.random() < 0.35),
        scour_frac=float(rng.uniform(0.2, 0.35)),
        corner_frac=float(rng.uniform(0.05, 0.35)),
        pore_density=float(rng.uniform(0.1, 0.45)),
        thickness_frac=float(rng.uniform(0.0, 0.3)),
        light_angle=float(rng.uniform(0, 2 * np.pi)),
    )


def rounded_rect(
    center: tuple[float, float], length: float, width: float, angle_deg: float, corner: float
) -> np.ndarray:
    """Polygon (N, 2) float of a rounded rectangle, long side `length`, rotated by `angle_deg`."""
    hl, hw = length / 2, width / 2
    r = float(np.clip(corner, 0.0, min(hl, hw) - 1e-3))
    pts = []
    for cx, cy, start in (
        (hl - r, hw - r, 0),
        (-hl + r, hw - r, 90),
        (-hl + r, -hw + r, 180),
        (hl - r, -hw + r, 270),
    ):
        for a in np.deg2rad(np.linspace(start, start + 90, 7)):
            pts.append((cx + r * np.cos(a), cy + r * np.sin(a)))
    p = np.asarray(pts, dtype=np.float64)
    t = np.deg2rad(angle_deg)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return p @ rot.T + np.asarray(center, dtype=np.float64)


def _fill(mask: np.ndarray, poly: np.ndarray) -> None:
    cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 255, lineType=cv2.LINE_AA, shift=4)


def _hsv_to_bgr(h: float, s: float, v: float) -> np.ndarray:
    px = np.uint8([[[np.clip(h, 0, 179), np.clip(s, 0, 255), np.clip(v, 0, 255)]]])
    return cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def draw_sponge(
    image: np.ndarray,
    center: tuple[float, float],
    length: float,
    aspect: float = 1.6,
    angle_deg: float = 0.0,
    style: SpongeStyle | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Draw a sponge in place into `image` (H, W, 3 uint8 BGR); returns its uint8 mask (0/255).

    `center` and `length` are in pixels; `aspect` is long side over short side.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"draw_sponge needs an HxWx3 uint8 image, got {image.shape} {image.dtype}")
    if length <= 2 or aspect < 1.0:
        raise ValueError(f"sponge length must be > 2 px and aspect >= 1 (got {length}, {aspect})")
    style = style or SpongeStyle()
    rng = rng or np.random.default_rng(0)
    h, w = image.shape[:2]
    width = length / aspect
    top = rounded_rect(center, length, width, angle_deg, style.corner_frac * width)
    # the side face: the top face shifted "down" in the image (camera looks from the operator side)
    depth = style.thickness_frac * width
    side = top + np.array([0.0, depth])
    top_mask = np.zeros((h, w), np.uint8)
    full_mask = np.zeros((h, w), np.uint8)
    _fill(top_mask, top)
    _fill(full_mask, top)
    _fill(full_mask, side)
    if depth > 0.5:  # join the two faces
        hull = cv2.convexHull(np.round(np.vstack([top, side]) * 16).astype(np.int32))
        cv2.fillConvexPoly(full_mask, hull, 255, lineType=cv2.LINE_AA, shift=4)
    ys, xs = np.nonzero(full_mask)
    if len(xs) == 0:
        return full_mask
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    roi = (slice(y0, y1), slice(x0, x1))
    rh, rw = y1 - y0, x1 - x0

    base = _hsv_to_bgr(*style.hsv)
    colour = np.empty((rh, rw, 3), np.float32)
    colour[:] = base
    if style.scour:
        # the scouring layer: pixels of the top face beyond a line parallel to the long side
        t = np.deg2rad(angle_deg)
        normal = np.array([-np.sin(t), np.cos(t)])
        yy, xx = np.mgrid[y0:y1, x0:x1]
        off = (xx - center[0]) * normal[0] + (yy - center[1]) * normal[1]
        green = off > width / 2 - style.scour_frac * width
        gcol = _hsv_to_bgr(rng.uniform(55, 75), rng.uniform(120, 220), rng.uniform(60, 140))
        colour[green] = gcol
    # shading across the sponge, darker side face
    yy, xx = np.mgrid[0:rh, 0:rw].astype(np.float32)
    ramp = (
        np.cos(style.light_angle) * (xx / max(rw, 1)) + np.sin(style.light_angle) * (yy / max(rh, 1))
    ) - 0.5
    shade = 1.0 + 0.18 * ramp
    side_only = (full_mask[roi] > 0) & (top_mask[roi] == 0)
    shade[side_only] *= 0.72
    # pores: dark specks of a few pixels
    cell = max(2, int(round(width / 18)))
    small = rng.random((rh // cell + 2, rw // cell + 2)).astype(np.float32)
    pores = cv2.resize(small, (rw + 2 * cell, rh + 2 * cell), interpolation=cv2.INTER_NEAREST)[:rh, :rw]
    pores = cv2.GaussianBlur(pores, (0, 0), max(0.6, cell / 3))
    speck = pores < np.quantile(pores, style.pore_density * 0.5)
    shade[speck] *= 0.78
    grain = rng.normal(1.0, 0.04, (rh, rw)).astype(np.float32)
    colour *= (shade * grain)[..., None]
    alpha = (full_mask[roi].astype(np.float32) / 255.0)[..., None]
    patch = image[roi].astype(np.float32)
    image[roi] = np.clip(patch * (1 - alpha) + colour * alpha, 0, 255).astype(np.uint8)
    return full_mask


def mask_box(mask: np.ndarray, min_level: int = 128) -> tuple[int, int, int, int] | None:
    """Tight pixel box (x1, y1, x2, y2), x2/y2 exclusive, of the mask pixels >= `min_level`."""
    ys, xs = np.nonzero(mask >= min_level)
    if len(xs) == 0:
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
