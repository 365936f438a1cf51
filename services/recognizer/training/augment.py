"""Training-time augmentation of keypoint sessions: tempo.

The synthetic operator's tempo (0.75-1.35x, `services.operator_side.synthetic`) is what an
operator does at an ordinary pace; a careful or tired caregiver is slower. The robustness table's
0.7x row showed what the model then does: a cut at half a stroke a second reads as flip or push.
Resampling time on the training sessions shows the model those tempi without changing the
generator that every other figure rests on. The robustness table's tempo rows use the same
resampling (`resample_tempo`), on held-out sessions the training never sees.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from services.recognizer.training.dataset import Session
from shared.sessions import SessionData


def resample_tempo(d: SessionData, speed: float) -> SessionData:
    """The session as a `speed`-times-as-fast operator would have made it (speed < 1: slower).

    Nodes are interpolated linearly between neighbouring frames (NaN between a lost frame and its
    neighbours: a lost landmark stays lost), labels and confidences come from the nearest frame.
    """
    if not speed > 0:
        raise ValueError(f"tempo speed must be > 0, got {speed}")
    t = d.n_frames
    # source times 0, speed, 2 speed, ... up to and including the last frame (t - 1): at speed 1
    # the session itself (arange's open end used to drop the last frame, and a 1-frame session)
    src = np.arange(int(np.floor((t - 1) / speed + 1e-9)) + 1) * speed
    i = np.floor(src).astype(int)
    w = (src - i)[:, None, None]
    # On a source frame (w == 0) take it alone, so a lost next frame does not take it down too.
    nodes = np.where(w > 0, d.nodes[i] * (1 - w) + d.nodes[np.minimum(i + 1, t - 1)] * w, d.nodes[i])
    nearest = np.rint(src).astype(int)
    conf = None if d.confidence is None else d.confidence[nearest]
    return SessionData(
        nodes=nodes.astype(np.float32),
        labels=d.labels[nearest],
        classes=d.classes,
        fps=d.fps,
        confidence=conf,
        meta=d.meta,
    )


def tempo_copies(sessions: list[Session], low: float, high: float, rng: np.random.Generator) -> list[Session]:
    """One resampled copy of each session at a tempo drawn uniformly from [low, high]."""
    if not 0 < low <= high:
        raise ValueError(f"tempo range must satisfy 0 < low <= high, got {low}, {high}")
    speeds = rng.uniform(low, high, len(sessions))
    return [
        Session(f"{s.name}@tempo{v:.2f}", resample_tempo(s.data, float(v)), s.kind)
        for s, v in zip(sessions, speeds, strict=True)
    ]


# --- window augmentation -------------------------------------------------------------------------
# What skeleton toolkits apply when they draw a training sample (PYSKL's and CTR-GCN's pipelines:
# random rotation, scale, shear, joint dropout), applied here to the raw node windows before the
# shared preprocessing, so a window still goes through the one code path live inference uses.
# Features are taken relative to the left shoulder and divided by the shoulder width, which
# removes position and size but not viewpoint: a camera to the side squeezes x, one above
# squeezes y, a tilted one rotates. A random affine map of each window stands for those views.

#: Every augmentation `teleop train --augment` accepts, and what each does to a window.
WINDOW_AUGMENTS: dict[str, str] = {
    "rotate": "in-plane rotation, uniform in +-15 degrees",
    "scale": "x and y scaled independently, each by 0.7-1.3 (a camera to the side or above)",
    "shear": "shear of up to +-0.25",
    "dropout": "each landmark lost in 4 % of frames and, in 15 % of windows, the object or one "
    "finger landmark lost for a burst of 5-20 frames",
    "hand_tilt": "in half the windows, the hand's points (pinky, index, thumb) turned out of the "
    "image plane about the wrist by up to 80 degrees (a 3D rotation, then dropped depth)",
    "amplitude": "the arm's, the hand's and the object's motion about their window means scaled, "
    "x and y apart, each by 0.5-1.5 (the same motion seen foreshortened or from closer)",
    "offset": "the object moved by one offset per window, up to +-0.2 shoulder widths in x and "
    "+-0.3 in y (another grip, hover height or camera elevation)",
    "free_offset": "offset, only in windows whose class leaves the hand's place at the item free "
    "(cut: the hover height; idle and non-actions), not where it is defined by contact (stab, flip, push)",
}

#: The classes whose windows `free_offset` moves: their definitions do not fix where the hand is
#: relative to the item (a cut's knife hovers at the grip's height; an idle hand rests anywhere).
#: A stab goes into the item, a flip under it, a push against its side.
FREE_OFFSET_CLASSES = frozenset({"cut", "idle"})

#: Nodes of the hand that `hand_tilt` turns about the wrist (shared.layout: wrist 3, pinky 4,
#: index 5, thumb 6).
_WRIST, _HAND = 3, (4, 5, 6)
#: Nodes whose motion `amplitude` scales: elbow, wrist, the three fingers and the object (the
#: shoulders stay: they set the features' origin and unit).
_MOVING = (2, 3, 4, 5, 6, 7)
#: `offset`'s largest shift of the object, x and y, in shoulder widths. Half of it raised the
#: cross-generator figures less (docs/model.md, *Augmentation*).
OFFSET_RANGE = (0.2, 0.3)


def parse_augments(text: str | None) -> tuple[str, ...]:
    """'rotate,scale' -> ('rotate', 'scale'); 'all' -> every one; '' / 'none' -> ()."""
    if text is None or text.strip() in ("", "none"):
        return ()
    if text.strip() == "all":
        return tuple(WINDOW_AUGMENTS)
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    for name in names:
        if name not in WINDOW_AUGMENTS:
            raise ValueError(f"unknown augmentation {name!r}; valid: all, none, {', '.join(WINDOW_AUGMENTS)}")
    return names


def augment_windows(
    raw: np.ndarray,
    names: tuple[str, ...],
    rng: np.random.Generator,
    labels: Sequence[str] | None = None,
) -> np.ndarray:
    """Raw node windows [B, N_w, V, 2] (NaN = lost) transformed by the named augmentations.

    One affine map per window (not per frame: a camera does not move within 2 s), about the
    window's mean left shoulder; NaN stays NaN. `labels` (each window's class name) is needed by
    `free_offset` only."""
    if not names:
        return raw
    b = raw.shape[0]
    out = raw.astype(np.float32, copy=True)
    a = np.repeat(np.eye(2, dtype=np.float32)[None], b, 0)
    if "scale" in names:
        a = a * rng.uniform(0.7, 1.3, (b, 1, 2)).astype(np.float32)  # column scale: x and y apart
    if "shear" in names:
        sh = np.repeat(np.eye(2, dtype=np.float32)[None], b, 0)
        which = rng.integers(0, 2, b)
        k = rng.uniform(-0.25, 0.25, b).astype(np.float32)
        sh[np.arange(b), which, 1 - which] = k
        a = sh @ a
    if "rotate" in names:
        th = np.radians(rng.uniform(-15.0, 15.0, b)).astype(np.float32)
        c, s = np.cos(th), np.sin(th)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        a = rot @ a
    if any(n in names for n in ("scale", "shear", "rotate")):
        with np.errstate(invalid="ignore"):
            centre = np.nanmean(out[:, :, 0, :], axis=1)  # [B, 2]
        centre = np.where(np.isnan(centre), 0.5, centre)[:, None, None, :]
        out = np.einsum("bij,btvj->btvi", a, out - centre) + centre
    if "hand_tilt" in names:
        out = _hand_tilt(out, rng)
    if "amplitude" in names:
        out = _amplitude(out, rng)
    if "offset" in names:
        out = _offset(out, rng)
    if "free_offset" in names:
        if labels is None or len(labels) != b:
            raise ValueError("free_offset needs each window's class label")
        free = np.array([lab in FREE_OFFSET_CLASSES for lab in labels], dtype=bool)
        if free.any():
            out[free] = _offset(out[free], rng)
    if "dropout" in names:
        t, v = out.shape[1], out.shape[2]
        lost = rng.uniform(size=(b, t, v)) < 0.04
        burst = np.nonzero(rng.uniform(size=b) < 0.15)[0]
        for i in burst:
            node = int(rng.choice([7, 4, 5, 6]))
            length = int(rng.integers(5, 21))
            start = int(rng.integers(0, max(1, t - length + 1)))
            lost[i, start : start + length, node] = True
        lost[:, :, 0] &= rng.uniform(size=(b, t)) < 0.25  # the centre node rarely: it anchors the window
        out[lost] = np.nan
    return out.astype(np.float32)


def _hand_tilt(out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The hand seen from another angle: its points relative to the wrist, lifted to 3D at depth 0,
    turned by one rotation per window about an axis in the image plane, the depth dropped.

    Why: the planar operator draws a flip as the hand turning *in* the image (the thumb-pinky
    vector sweeps ~140 degrees); a camera watching a real wrist turn sees it mostly
    *foreshortened* (the 3D operator: ~30 degrees of sweep, the hand's length changing). A model
    that learnt the first read 8 % of the second as flip (docs/model.md). Tilting the plane the
    hand turns in shows both. Body-level views are the affine augmentations' job."""
    b = out.shape[0]
    chosen = np.nonzero(rng.uniform(size=b) < 0.5)[0]
    if not len(chosen):
        return out
    alpha = np.radians(rng.uniform(0.0, 80.0, len(chosen)))
    phi = rng.uniform(0.0, np.pi, len(chosen))
    ux, uy = np.cos(phi), np.sin(phi)
    c, k = np.cos(alpha), 1.0 - np.cos(alpha)  # (the sin term of Rodrigues only makes depth)
    # the x, y rows of Rodrigues' rotation about u = (ux, uy, 0), applied to (dx, dy, 0)
    rot = np.stack(
        [np.stack([c + ux * ux * k, ux * uy * k], -1), np.stack([ux * uy * k, c + uy * uy * k], -1)], -2
    ).astype(np.float32)  # [n, 2, 2]
    hand = list(_HAND)
    wrist = out[chosen][:, :, _WRIST : _WRIST + 1, :]  # [n, T, 1, 2]
    rel = out[chosen][:, :, hand, :] - wrist  # NaN stays NaN
    out[np.ix_(chosen, np.arange(out.shape[1]), hand)] = np.einsum("nij,ntvj->ntvi", rot, rel) + wrist
    return out


def _amplitude(out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The arm's, hand's and object's motion about each node's own window mean, scaled by one
    factor per axis and window (the same for every moving node), the shoulders left as they are.

    Why: the features are divided by the shoulder width, so the affine `scale` changes nothing a
    model sees but the aspect; how far the hand moves *relative to the body* it leaves alone. A
    camera does not: a cut seen at an angle, or along the stroke, moves a fraction of the planar
    operator's stroke in the image, and a planar-trained model read 43 % of the 3D operator's cut
    windows as idle (docs/model.md). One factor for all moving nodes keeps a pushing hand on the
    sponge it pushes, and each node's mean keeps the pose (hand over, beside or on the object)."""
    b = out.shape[0]
    f = rng.uniform(0.5, 1.5, (b, 1, 1, 2)).astype(np.float32)
    moving = list(_MOVING)
    part = out[:, :, moving, :]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a node lost in the whole window: mean NaN
        mean = np.nanmean(part, axis=1, keepdims=True)  # [B, 1, V', 2]
    out[:, :, moving, :] = mean + f * (part - mean)  # NaN stays NaN
    return out


def _offset(out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The object moved by one offset per window, in units of the window's shoulder width.

    Why: where the hand sits relative to the object is partly left free by an action's definition
    (how the knife is held, how high the hand hovers; not a push's contact, see `free_offset`) and
    changed by a camera (its elevation lifts the hand above the object in the image). On the two generators' test windows the
    fingertip's median height above the sponge is 0.07 shoulder widths for the planar operator's
    cut and 0.18 for the 3D operator's, whose idle hand rests 0.23 above it: a planar-trained
    model read 43 % of the 3D cuts as idle. Offsets this size make the object-relative features
    say "near the object" rather than "exactly here", so the motion has to tell the action (a
    planar-trained model then read 86 % of the 3D cuts as cut)."""
    b = out.shape[0]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a shoulder lost in the whole window
        width = np.nanmedian(np.linalg.norm(out[:, :, 1] - out[:, :, 0], axis=-1), axis=1)  # [B]
    width = np.where(np.isfinite(width), width, 0.0).astype(np.float32)
    shift = rng.uniform(-1.0, 1.0, (b, 2)).astype(np.float32) * np.array(OFFSET_RANGE, np.float32)
    out[:, :, 7, :] += (shift * width[:, None])[:, None, :]  # NaN stays NaN
    return out
