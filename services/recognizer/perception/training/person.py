"""A drawn operator (head, torso, arms, hands) and real training photographs, for the detector's hard negatives.

In use the operator is always in the frame, and a detector trained on table tops alone took
faces, hands and clothes for a sponge (issue 24: a sponge in all three evaluation photographs
that show people). `draw_person` paints a person behind the table: a head with hair and a face,
a neck, a torso in clothing (plain, striped, checked, noisy or a photo texture, sometimes
yellow: a yellow shirt is not a sponge), two arms reaching down to the table with hands in skin
tones from pale to dark. `real_photo` returns a crop of a real photograph that ships inside an
installed package and is *not* one of the evaluation photographs (`negatives.py`), for
backgrounds and for the real person (matplotlib's Grace Hopper) pasted in as the operator.

Training photographs (all bundled in installed wheels, no download):
- matplotlib `sample_data`: grace_hopper.jpg (a person), Minduka_Present_Blue_Pack.png;
- pybullet_data textures and photos: table/table.png (wood), tray/tray.jpg, domino/domino.jpg,
  jenga/jenga.png (yellowish wood), stadium_grass.jpg, quadruped/t-motor.jpg,
  racecar/meshes/wheel.jpg, heightmaps/gimp_overlay_out.png;
- scikit-image's *grey* images (brick, grass, gravel, camera, moon, page, text, cell, coins,
  clock), which are not colour photographs and so not in the evaluation set.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

#: (package, path inside it) of every real colour photograph used for training.
TRAINING_PHOTOS: tuple[tuple[str, str], ...] = (
    ("matplotlib", "mpl-data/sample_data/grace_hopper.jpg"),
    ("matplotlib", "mpl-data/sample_data/Minduka_Present_Blue_Pack.png"),
    ("pybullet_data", "table/table.png"),
    ("pybullet_data", "tray/tray.jpg"),
    ("pybullet_data", "domino/domino.jpg"),
    ("pybullet_data", "jenga/jenga.png"),
    ("pybullet_data", "roboschool/models_outdoor/stadium/stadium_grass.jpg"),
    ("pybullet_data", "quadruped/t-motor.jpg"),
    ("pybullet_data", "racecar/meshes/wheel.jpg"),
    ("pybullet_data", "heightmaps/gimp_overlay_out.png"),
)
#: scikit-image's grey images (loaders that need no download); its colour ones are held out.
TRAINING_GREY_SKIMAGE: tuple[str, ...] = (
    "brick",
    "grass",
    "gravel",
    "camera",
    "moon",
    "page",
    "text",
    "cell",
    "coins",
    "clock",
)
PERSON_PHOTO = 0  # index of grace_hopper.jpg in TRAINING_PHOTOS


def _package_dir(name: str) -> Path:
    import importlib.util

    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise FileNotFoundError(f"package {name} is not installed: its bundled photographs are needed")
    if name == "pybullet_data":
        return Path(spec.origin).parent
    return Path(spec.origin).parent


@lru_cache(maxsize=1)
def training_photos() -> tuple[np.ndarray, ...]:
    """The real training photographs as BGR uint8 (colour files first, then skimage's grey ones)."""
    out = []
    for package, rel in TRAINING_PHOTOS:
        path = _package_dir(package) / rel
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"training photograph {path} is missing or unreadable")
        out.append(img)
    out += [np.ascontiguousarray(skimage_photo(name)) for name in TRAINING_GREY_SKIMAGE]
    return tuple(out)


def skimage_photo(name: str) -> np.ndarray:
    """One of scikit-image's bundled images (in the wheel: no download) as 3-channel uint8, in its
    own channel order (RGB; a grey one repeated)."""
    import skimage.data as data

    img = np.asarray(getattr(data, name)())
    if img.dtype != np.uint8:
        img = (255 * (img.astype(np.float32) / max(float(img.max()), 1e-6))).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3]


def real_photo(rng: np.random.Generator, h: int, w: int, index: int | None = None) -> np.ndarray:
    """A random crop of a training photograph resized to h x w (mirrored half the time)."""
    photos = training_photos()
    return crop_photo(photos[rng.integers(len(photos)) if index is None else index], rng, h, w)


def crop_photo(photo: np.ndarray, rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A random crop of `photo` (30 to 100 % of each side) resized to h x w, mirrored half the time."""
    ph, pw = photo.shape[:2]
    scale = rng.uniform(0.3, 1.0)
    ch, cw = max(8, int(ph * scale)), max(8, int(pw * scale))
    y, x = rng.integers(0, ph - ch + 1), rng.integers(0, pw - cw + 1)
    crop = cv2.resize(photo[y : y + ch, x : x + cw], (w, h), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    return np.ascontiguousarray(crop)


# --------------------------------------------------------------------------- colours


def skin_tone(rng: np.random.Generator) -> np.ndarray:
    """A skin colour, BGR float, from pale to dark."""
    hsv = np.uint8([[[rng.uniform(4, 22), rng.uniform(35, 170), rng.uniform(45, 245)]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def clothing_colour(rng: np.random.Generator) -> np.ndarray:
    """Any colour; a fifth of the time a sponge-like yellow (the hard case)."""
    if rng.random() < 0.2:
        return _hsv(rng.uniform(18, 36), rng.uniform(110, 255), rng.uniform(120, 255))
    return rng.uniform(10, 245, 3).astype(np.float32)


def clothing_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """An h x w BGR clothing texture: plain, stripes, checks, noise or a photograph."""
    kind = rng.choice(5, p=[0.3, 0.2, 0.15, 0.15, 0.2])
    a = clothing_colour(rng)
    if kind == 4:
        return real_photo(rng, h, w).astype(np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = a
    yy, xx = np.mgrid[0:h, 0:w]
    b = clothing_colour(rng)
    period = int(rng.integers(4, 30))
    if kind == 1:  # stripes at any angle
        t = rng.uniform(0, np.pi)
        u = (xx * np.cos(t) + yy * np.sin(t)) // period
        img[(u % 2) == 1] = b
    elif kind == 2:  # checks
        img[((xx // period + yy // period) % 2) == 1] = b
    elif kind == 3:  # heather / knit noise
        n = cv2.resize(rng.normal(0, 1, (max(1, h // 4), max(1, w // 4))).astype(np.float32), (w, h))
        img = img * (1 + 0.15 * n[..., None])
    folds = cv2.resize(rng.normal(0, 1, (4, 4)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(img * (1 + 0.12 * folds[..., None]), 0, 255)


# --------------------------------------------------------------------------- the person


def _limb(mask: np.ndarray, p0: np.ndarray, p1: np.ndarray, width: float) -> None:
    cv2.line(mask, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 255, max(2, int(width)), cv2.LINE_AA)


def draw_person(
    rng: np.random.Generator,
    img: np.ndarray,
    hand_near: tuple[float, float] | None = None,
) -> np.ndarray:
    """Paint an operator into `img` (in place) and return the person's uint8 mask.

    The person sits behind the table, facing the camera: the head in the upper part of the frame,
    shoulders lower, the torso reaching down out of the frame, both arms bending down to the table
    with a hand at `hand_near` (one of them; the other anywhere in the lower half) when given.
    Pixel sizes follow the frame's width, as a camera on the table sees a seated operator.
    """
    h, w = img.shape[:2]
    shoulder_w = w * rng.uniform(0.25, 0.6)
    cx = rng.uniform(0.2 * w, 0.8 * w)
    sh_y = h * rng.uniform(0.3, 0.6)
    head_r = shoulder_w * rng.uniform(0.2, 0.3)
    head_c = np.array([cx + rng.normal(0, head_r * 0.2), sh_y - head_r * rng.uniform(1.5, 2.1)])
    skin = skin_tone(rng)
    left = np.array([cx - shoulder_w / 2, sh_y])
    right = np.array([cx + shoulder_w / 2, sh_y])

    # torso: a trapezoid from the shoulders down past the frame's bottom (behind the table)
    torso = np.zeros((h, w), np.uint8)
    waist = shoulder_w * rng.uniform(0.75, 1.0)
    pts = np.array(
        [
            left + [0, -shoulder_w * 0.05],
            right + [0, -shoulder_w * 0.05],
            [cx + waist / 2, h + 10],
            [cx - waist / 2, h + 10],
        ],
        np.int32,
    )
    cv2.fillConvexPoly(torso, pts, 255, cv2.LINE_AA)
    cv2.circle(torso, tuple(int(v) for v in left), int(shoulder_w * 0.12), 255, -1, cv2.LINE_AA)
    cv2.circle(torso, tuple(int(v) for v in right), int(shoulder_w * 0.12), 255, -1, cv2.LINE_AA)

    # arms: shoulder -> elbow -> hand; sleeves (clothing) on the upper arm, skin below when short
    sleeves = np.zeros((h, w), np.uint8)
    skin_mask = np.zeros((h, w), np.uint8)
    arm_w = shoulder_w * rng.uniform(0.1, 0.16)
    short = rng.random() < 0.4
    hands = []
    for k, shoulder in enumerate((left, right)):
        if hand_near is not None and k == int(rng.integers(2)):
            hand = np.array(hand_near, np.float64) + rng.normal(0, arm_w, 2)
        else:
            hand = np.array([rng.uniform(0, w), rng.uniform(max(sh_y, 0.5 * h), h)])
        elbow = (shoulder + hand) / 2 + np.array([(-1 if k == 0 else 1) * arm_w * rng.uniform(0.5, 2.5), 0])
        _limb(sleeves, shoulder, elbow, arm_w * 1.1)
        _limb(skin_mask if short else sleeves, elbow, hand, arm_w * 0.9)
        hands.append(hand)
    for hand in hands:  # palm and fingers
        pr = arm_w * rng.uniform(0.6, 0.9)
        cv2.ellipse(
            skin_mask,
            tuple(int(v) for v in hand),
            (int(pr), int(pr * 0.8)),
            rng.uniform(0, 180),
            0,
            360,
            255,
            -1,
        )
        a0 = rng.uniform(0, 2 * np.pi)
        for f in range(4):
            a = a0 + (f - 1.5) * 0.35
            _limb(
                skin_mask,
                hand,
                hand + pr * rng.uniform(1.1, 1.8) * np.array([np.cos(a), np.sin(a)]),
                pr * 0.35,
            )

    # neck and head (skin), hair on top, a face
    head = np.zeros((h, w), np.uint8)
    _limb(head, head_c, np.array([cx, sh_y]), head_r * 0.8)
    cv2.ellipse(
        head,
        tuple(int(v) for v in head_c),
        (int(head_r), int(head_r * 1.25)),
        rng.normal(0, 8),
        0,
        360,
        255,
        -1,
    )

    cloth = clothing_texture(rng, h, w)
    sleeve_cloth = cloth if rng.random() < 0.8 else clothing_texture(rng, h, w)
    out = img.astype(np.float32)
    shade = np.clip(1 + 0.25 * cv2.resize(rng.normal(0, 1, (3, 3)).astype(np.float32), (w, h)), 0.5, 1.5)
    for mask, colour in ((torso, cloth), (sleeves, sleeve_cloth), (head, skin), (skin_mask, skin)):
        alpha = (cv2.GaussianBlur(mask, (3, 3), 0).astype(np.float32) / 255)[..., None]
        layer = np.broadcast_to(colour, out.shape) * shade[..., None]
        out = out * (1 - alpha) + layer * alpha
    hair = _hsv(rng.uniform(5, 30), rng.uniform(20, 200), rng.uniform(15, 220))  # black to blond
    hair_mask = np.zeros((h, w), np.uint8)
    if rng.random() < 0.85:
        cv2.ellipse(
            hair_mask,
            tuple(int(v) for v in head_c - [0, head_r * 0.35]),
            (int(head_r * 1.05), int(head_r * 1.0)),
            0,
            180,
            360,
            255,
            -1,
            cv2.LINE_AA,
        )
        a = (hair_mask.astype(np.float32) / 255)[..., None]
        out = out * (1 - a) + hair * a
    dark = skin * 0.35
    for dx in (-0.4, 0.4):  # eyes, then the mouth
        cv2.circle(
            out, (int(head_c[0] + dx * head_r), int(head_c[1])), max(1, int(head_r * 0.1)), dark.tolist(), -1
        )
    cv2.ellipse(
        out,
        (int(head_c[0]), int(head_c[1] + head_r * 0.55)),
        (max(1, int(head_r * 0.3)), max(1, int(head_r * 0.08))),
        0,
        0,
        360,
        (skin * 0.55).tolist(),
        -1,
    )
    img[:] = np.clip(out, 0, 255).astype(np.uint8)
    return np.maximum.reduce([torso, sleeves, skin_mask, head, hair_mask])


def paste_real_person(rng: np.random.Generator, img: np.ndarray) -> None:
    """Grace Hopper's portrait (matplotlib's sample photo) as the operator, behind the table."""
    h, w = img.shape[:2]
    photo = training_photos()[PERSON_PHOTO]
    ph, pw = photo.shape[:2]
    # the person's part of the portrait: the lower 85 % (no flag border at the top), a random width
    crop = photo[
        int(ph * rng.uniform(0.0, 0.15)) :, int(pw * rng.uniform(0, 0.15)) : int(pw * rng.uniform(0.85, 1.0))
    ]
    scale = w * rng.uniform(0.3, 0.75) / crop.shape[1]
    nw, nh = max(8, int(crop.shape[1] * scale)), max(8, int(crop.shape[0] * scale))
    crop = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    x0 = int(rng.uniform(-0.2 * nw, w - 0.8 * nw))
    y0 = int(rng.uniform(-0.1 * nh, 0.6 * h))
    xa, ya, xb, yb = max(0, x0), max(0, y0), min(w, x0 + nw), min(h, y0 + nh)
    if xb > xa and yb > ya:
        img[ya:yb, xa:xb] = crop[ya - y0 : yb - y0, xa - x0 : xb - x0]
