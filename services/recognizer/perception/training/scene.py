"""Synthetic table-top scenes with one sponge (or none), for training and testing the detector.

There are no photos of the paper's sponge here, so the project makes its own: a textured table
(procedural wood, cloth or a crop of one of scikit-image's bundled photos), optionally clutter
in the upper part of the frame where the operator would be, distractor objects (plates, cups,
phones, cloths, a lemon), a sponge at any rotation and size, a hand (and sometimes a fork)
partly covering it, then lighting, colour, noise, blur and JPEG jitter. The label is the tight
box of the sponge pixels that stay visible. `skimage.data.astronaut()` is deliberately never
used, so the benchmark and the tests that draw a sponge on it see an unseen background.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import cv2
import numpy as np

from services.recognizer.perception.detector.sponge import draw_sponge, mask_box, random_style
from services.recognizer.perception.training.person import (
    crop_photo,
    draw_person,
    paste_real_person,
    real_photo,
    skimage_photo,
)

# scikit-image images that ship inside the wheel (no download); astronaut is held out. Recipe v1
# only (the shipped detector's data): it holds colour photographs of the evaluation set
# (negatives.py), which recipe v2 never uses (person.py lists what it uses instead).
_PHOTOS = (
    "brick",
    "grass",
    "gravel",
    "coffee",
    "chelsea",
    "rocket",
    "hubble_deep_field",
    "immunohistochemistry",
    "retina",
    "horse",
    "coins",
    "camera",
    "moon",
    "page",
    "text",
    "cell",
)


@lru_cache(maxsize=1)
def _photos() -> tuple[np.ndarray, ...]:
    return tuple(cv2.cvtColor(skimage_photo(name), cv2.COLOR_RGB2BGR) for name in _PHOTOS)


@dataclass(frozen=True)
class Recipe:
    """What a dataset's scenes hold besides the sponge (`teleop detector synth --recipe`).

    v1 is the data of the detector shipped until issue 24, reproduced image for image (none of
    the new draws happen, so its random stream is unchanged). v2 adds the operator: a drawn
    person in `p_person` of the scenes (`p_real_person` of those are matplotlib's Grace Hopper
    photograph instead), more scenes without a sponge as negatives, and tables and clutter from
    real photographs that are not in the evaluation set.
    """

    name: Literal["v1", "v2"]
    p_empty: float  # scenes with no sponge
    p_person: float  # scenes with an operator behind the table
    p_real_person: float  # of those, the real photograph of a person
    training_photos: bool  # backgrounds from person.py's list (v2), else the legacy _PHOTOS


RECIPES = {
    "v1": Recipe("v1", p_empty=0.08, p_person=0.0, p_real_person=0.0, training_photos=False),
    "v2": Recipe("v2", p_empty=0.25, p_person=0.6, p_real_person=0.2, training_photos=True),
}


@dataclass(frozen=True)
class Scene:
    image: np.ndarray  # H, W, 3 uint8 BGR
    box: tuple[int, int, int, int] | None  # sponge pixel box x1, y1, x2, y2 (exclusive), None = no sponge
    visible_fraction: float


# --------------------------------------------------------------------------- backgrounds


def _photo_crop(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    photos = _photos()
    return crop_photo(photos[rng.integers(len(photos))], rng, h, w)


def _wood(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = rng.uniform(0, np.pi)
    u = xx * np.cos(t) + yy * np.sin(t)
    v = -xx * np.sin(t) + yy * np.cos(t)
    warp = cv2.resize(rng.normal(0, 1, (8, 8)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    freq = rng.uniform(0.04, 0.2)
    rings = 0.5 + 0.5 * np.sin(freq * v + 6 * warp + 0.002 * u)
    base = np.array(
        [rng.uniform(20, 90), rng.uniform(60, 140), rng.uniform(90, 200)], np.float32
    )  # BGR browns
    if rng.random() < 0.3:  # painted / laminate table of any colour
        base = rng.uniform(30, 230, 3).astype(np.float32)
    img = base * (0.75 + 0.35 * rings[..., None]) + rng.normal(0, 4, (h, w, 1)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _cloth(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    period = int(rng.integers(8, 60))
    a = rng.uniform(20, 235, 3)
    b = rng.uniform(20, 235, 3)
    if rng.random() < 0.5:
        pattern = ((xx // period + yy // period) % 2)[..., None]
    else:
        pattern = ((xx // period) % 2 | (yy // period) % 2)[..., None]
    img = np.where(pattern > 0, a, b).astype(np.float32) + rng.normal(0, 6, (h, w, 3))
    return np.clip(cv2.GaussianBlur(img, (0, 0), 1.0), 0, 255).astype(np.uint8)


def _plain(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    base = rng.uniform(20, 240, 3).astype(np.float32)
    noise = cv2.resize(rng.normal(0, 12, (h // 16, w // 16, 3)).astype(np.float32), (w, h))
    return np.clip(base + noise + rng.normal(0, 3, (h, w, 3)), 0, 255).astype(np.uint8)


def background(rng: np.random.Generator, h: int, w: int, training_photos: bool = False) -> np.ndarray:
    photo = real_photo if training_photos else _photo_crop
    kind = rng.choice(4, p=[0.35, 0.35, 0.15, 0.15])
    table = (_wood, photo, _cloth, _plain)[kind](rng, h, w)
    if rng.random() < 0.45:  # clutter above the table: where the operator sits
        split = int(h * rng.uniform(0.15, 0.55))
        table[:split] = photo(rng, split, w)
    return table


def _operator(rng: np.random.Generator, img: np.ndarray, recipe: Recipe) -> None:
    """The person behind the table, in `p_person` of the scenes (no draw at all when 0: v1)."""
    if recipe.p_person <= 0 or rng.random() >= recipe.p_person:
        return
    if rng.random() < recipe.p_real_person:
        paste_real_person(rng, img)
    else:
        draw_person(rng, img)


# --------------------------------------------------------------------------- objects


def _distractor(rng: np.random.Generator, img: np.ndarray) -> None:
    h, w = img.shape[:2]
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    size = rng.uniform(0.05, 0.3) * w
    kind = rng.integers(5)
    colour = tuple(float(c) for c in rng.uniform(0, 255, 3))
    if kind == 0:  # plate
        axes = (int(size), int(size * rng.uniform(0.6, 1.0)))
        light = tuple(float(c) for c in rng.uniform(180, 255, 3))
        cv2.ellipse(img, (int(cx), int(cy)), axes, rng.uniform(0, 180), 0, 360, light, -1, cv2.LINE_AA)
        cv2.ellipse(
            img,
            (int(cx), int(cy)),
            (axes[0] * 2 // 3, axes[1] * 2 // 3),
            0,
            0,
            360,
            tuple(c * 0.9 for c in light),
            2,
            cv2.LINE_AA,
        )
    elif kind == 1:  # cup seen from above
        r = int(size * 0.4)
        cv2.circle(img, (int(cx), int(cy)), r, colour, -1, cv2.LINE_AA)
        cv2.circle(
            img, (int(cx), int(cy)), max(1, int(r * 0.8)), tuple(c * 0.5 for c in colour), -1, cv2.LINE_AA
        )
    elif kind == 2:  # phone / book / box
        rect = ((cx, cy), (size, size * rng.uniform(0.4, 0.9)), rng.uniform(0, 180))
        pts = cv2.boxPoints(rect).astype(np.int32)
        cv2.fillConvexPoly(img, pts, colour, cv2.LINE_AA)
    elif kind == 3:  # cloth: striped, never yellow
        hue = rng.choice([rng.uniform(0, 12), rng.uniform(45, 179)])
        px = cv2.cvtColor(np.uint8([[[hue, rng.uniform(80, 255), rng.uniform(80, 255)]]]), cv2.COLOR_HSV2BGR)[
            0, 0
        ]
        rect = ((cx, cy), (size, size * rng.uniform(0.5, 1.0)), rng.uniform(0, 180))
        pts = cv2.boxPoints(rect).astype(np.int32)
        cv2.fillConvexPoly(img, pts, tuple(float(c) for c in px), cv2.LINE_AA)
    else:  # lemon / ball: smooth, shaded, sometimes yellow
        r = max(3, int(size * 0.3))
        hue = rng.uniform(15, 40) if rng.random() < 0.6 else rng.uniform(0, 179)
        px = cv2.cvtColor(
            np.uint8([[[hue, rng.uniform(150, 255), rng.uniform(150, 255)]]]), cv2.COLOR_HSV2BGR
        )[0, 0]
        cv2.ellipse(
            img,
            (int(cx), int(cy)),
            (r, int(r * rng.uniform(0.7, 1.0))),
            rng.uniform(0, 180),
            0,
            360,
            tuple(float(c) for c in px),
            -1,
            cv2.LINE_AA,
        )
        cv2.circle(img, (int(cx - r / 3), int(cy - r / 3)), max(1, r // 4), (240, 240, 240), -1, cv2.LINE_AA)


def _skin(rng: np.random.Generator) -> tuple[float, float, float]:
    if rng.random() < 0.15:  # glove
        return tuple(float(c) for c in rng.uniform(40, 230, 3))  # type: ignore[return-value]
    hsv = np.uint8([[[rng.uniform(5, 20), rng.uniform(40, 150), rng.uniform(70, 240)]]])
    return tuple(float(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])  # type: ignore[return-value]


def _hand(
    rng: np.random.Generator, h: int, w: int, near: tuple[float, float], scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """A hand (palm, fingers, forearm to the top edge) as (BGR layer, uint8 mask)."""
    layer = np.zeros((h, w, 3), np.uint8)
    mask = np.zeros((h, w), np.uint8)
    colour = _skin(rng)
    palm = np.array(near) + rng.normal(0, scale * 0.6, 2)
    pr = max(4, int(scale * rng.uniform(0.35, 0.6)))
    direction = rng.uniform(0, 2 * np.pi)
    for target in (layer, mask):
        c = colour if target is layer else 255
        # forearm reaching in from above, as an operator's arm does
        top = (int(palm[0] + rng.normal(0, w * 0.1)), -10)
        cv2.line(target, (int(palm[0]), int(palm[1])), top, c, max(3, int(pr * 1.4)), cv2.LINE_AA)
        cv2.ellipse(
            target,
            (int(palm[0]), int(palm[1])),
            (pr, int(pr * 0.8)),
            np.rad2deg(direction),
            0,
            360,
            c,
            -1,
            cv2.LINE_AA,
        )
        for k in range(4):
            a = direction + (k - 1.5) * 0.35
            length = pr * rng.uniform(1.2, 1.9)
            tip = palm + length * np.array([np.cos(a), np.sin(a)])
            cv2.line(
                target,
                (int(palm[0]), int(palm[1])),
                (int(tip[0]), int(tip[1])),
                c,
                max(2, int(pr * 0.35)),
                cv2.LINE_AA,
            )
    shade = 0.8 + 0.3 * rng.random()
    layer = np.clip(layer.astype(np.float32) * shade, 0, 255).astype(np.uint8)
    return layer, mask


def _fork(rng: np.random.Generator, img: np.ndarray, near: tuple[float, float], scale: float) -> None:
    grey = float(rng.uniform(140, 230))
    a = rng.uniform(0, 2 * np.pi)
    p0 = np.array(near) + rng.normal(0, scale * 0.4, 2)
    p1 = p0 + scale * 2.5 * np.array([np.cos(a), np.sin(a)])
    cv2.line(
        img,
        tuple(int(v) for v in p0),
        tuple(int(v) for v in p1),
        (grey, grey, grey),
        max(2, int(scale * 0.08)),
        cv2.LINE_AA,
    )


def _lighting(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    f = img.astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = rng.uniform(0, 2 * np.pi)
    ramp = (np.cos(t) * xx / w + np.sin(t) * yy / h) - 0.5
    gain = rng.uniform(0.55, 1.35) * (1 + rng.uniform(0, 0.6) * ramp)
    f *= gain[..., None]
    f *= rng.uniform(0.85, 1.15, 3).astype(np.float32)  # white balance
    f = 255 * (np.clip(f, 0, 255) / 255) ** rng.uniform(0.75, 1.3)
    f += rng.normal(0, rng.uniform(0, 8), f.shape).astype(np.float32)
    out = np.clip(f, 0, 255).astype(np.uint8)
    if rng.random() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.5, 1.6))
    elif rng.random() < 0.15:  # motion blur
        k = int(rng.integers(3, 9))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2] = 1.0 / k
        m = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), rng.uniform(0, 180), 1.0)
        out = cv2.filter2D(out, -1, cv2.warpAffine(kernel, m, (k, k)))
    return out


def _shadow(rng: np.random.Generator, img: np.ndarray, at: tuple[float, float], scale: float) -> None:
    h, w = img.shape[:2]
    m = np.zeros((h, w), np.float32)
    c = (int(at[0] + rng.normal(0, scale)), int(at[1] + rng.normal(0, scale)))
    cv2.ellipse(m, c, (int(scale * 1.5), int(scale)), rng.uniform(0, 180), 0, 360, 1.0, -1)
    m = cv2.GaussianBlur(m, (0, 0), scale * 0.4 + 1)
    img[:] = np.clip(img.astype(np.float32) * (1 - rng.uniform(0.2, 0.5) * m[..., None]), 0, 255).astype(
        np.uint8
    )


# --------------------------------------------------------------------------- scene


def make_scene(
    rng: np.random.Generator,
    width: int = 640,
    height: int = 480,
    p_empty: float | None = None,
    p_hand: float = 0.6,
    min_visible: float = 0.45,
    recipe: Recipe | str = "v1",
) -> Scene:
    """One random scene; `box` is None when the scene has no sponge (p_empty of the time,
    the recipe's unless given)."""
    recipe = RECIPES[recipe] if isinstance(recipe, str) else recipe
    p_empty = recipe.p_empty if p_empty is None else p_empty
    h, w = height, width
    img = background(rng, h, w, recipe.training_photos)
    _operator(rng, img, recipe)
    for _ in range(rng.integers(0, 5)):
        _distractor(rng, img)
    if rng.random() < p_empty:
        if rng.random() < p_hand:
            layer, mask = _hand(rng, h, w, (rng.uniform(0, w), rng.uniform(0, h)), 0.12 * w)
            img[mask > 127] = layer[mask > 127]
        return Scene(_lighting(rng, img), None, 0.0)

    length = rng.uniform(0.06, 0.32) * w
    aspect = rng.uniform(1.15, 2.0)
    # mostly inside the frame; one in seven partly cut by the frame's edge
    margin = -0.2 * length if rng.random() < 0.15 else 0.5 * length
    # the length follows the width, so in a wide, low frame (640x100) half a sponge can exceed
    # half the height: clamp each margin to half its side (unchanged for 4:3 frames)
    mx, my = min(margin, w / 2), min(margin, h / 2)
    center = (rng.uniform(mx, w - mx), rng.uniform(my, h - my))
    style = random_style(rng)
    if rng.random() < 0.4:
        _shadow(rng, img, (center[0] + 0.1 * length, center[1] + 0.15 * length), length * 0.5)
    sponge_mask = draw_sponge(img, center, length, aspect, rng.uniform(0, 360), style, rng)
    full_area = float((sponge_mask >= 128).sum())
    visible = sponge_mask >= 128
    if rng.random() < p_hand and full_area > 0:
        for _ in range(6):
            layer, hand_mask = _hand(rng, h, w, center, length * rng.uniform(0.6, 1.1))
            left = visible & (hand_mask < 128)
            if left.sum() >= min_visible * full_area:
                alpha = (hand_mask.astype(np.float32) / 255)[..., None]
                img[:] = np.clip(img * (1 - alpha) + layer * alpha, 0, 255).astype(np.uint8)
                visible = left
                break
        if rng.random() < 0.35:
            _fork(rng, img, center, length)
    img = _lighting(rng, img)
    area = float(visible.sum())
    box = mask_box(visible.astype(np.uint8) * 255)
    if box is not None and (box[2] - box[0] < 4 or box[3] - box[1] < 4):
        box = None  # a sliver at the image edge: neither label nor count it
    frac = area / full_area if full_area else 0.0
    return Scene(img, box, frac)
