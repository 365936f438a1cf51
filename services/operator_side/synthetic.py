"""A synthetic operator: keypoint sessions of the four actions and of idle, as docs/actions.md describes them.

There is no recorded operator data in this project, so the model is trained and tested on
sessions this module writes. It models what varies between real operators and takes: body size
and position in the frame, speed, amplitude and rhythm of each action, camera shift and scale
(the paper moved its camera ~5 cm), landmark jitter, and landmark/object dropouts (single frames
and bursts). Motion is generated in *body units* (shoulder width = 1, x to the image right, y
down), the arm is closed with a 2-link inverse kinematics from the right shoulder to the wrist,
the hand's three finger landmarks are placed around the wrist with a roll angle (the flip turns
it over), and the result is mapped into the normalised image by the operator's profile.

Scripts chain segments (`Segment("cut", 5.0)`, `Segment(None, 2.5)` for idle); the first frames
of each new segment are a smooth transition from where the hand was, labelled -1 like idle.

    data = synthesize(DEMO_SCRIPT, fps=20.0, seed=3)
    for nodes, label in SyntheticOperator(DEMO_SCRIPT, fps=20.0, seed=3).frames(): ...
    teleop synth --out runs/data/train          # the paper's dataset shape, plus idle and scripts
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from services.operator_side.styles import NON_ACTIONS, STYLES, check_generator
from shared.schemas import ACTION_CLASSES, N_NODES
from shared.sessions import SessionData, save_session

log = logging.getLogger(__name__)

# Body-unit geometry (shoulder width = 1).
UPPER_ARM = 0.80
FOREARM = 0.78
HAND = 0.28  # wrist to index fingertip
OBJECT_HOME = np.array([-0.30, 1.35])  # sponge on the table, in front of the right hand
REST_OFFSET = np.array([0.38, 0.10])  # idle hand rests beside the object, towards the body
TRANSITION_S = 0.7


@dataclass(frozen=True)
class Segment:
    """One part of a script: an action name (or None for no action) held for `duration_s` seconds.

    `style` is one of the action's styles (`styles.STYLES`), or for `action=None` one of
    `styles.NON_ACTIONS` ('wave', 'drink', ...); None lets the generator choose (idle for None).
    """

    action: str | None
    duration_s: float
    style: str | None = None

    def __post_init__(self) -> None:
        if self.action is not None and self.action not in ACTION_CLASSES:
            raise ValueError(f"unknown action {self.action!r}; expected one of {ACTION_CLASSES} or None")
        if self.duration_s <= 0:
            raise ValueError(f"segment duration must be positive, got {self.duration_s}")
        valid = STYLES[self.action] if self.action is not None else NON_ACTIONS
        if self.style is not None and self.style not in valid:
            what = f"action {self.action!r}" if self.action is not None else "a non-action"
            raise ValueError(f"unknown style {self.style!r} for {what}; valid: {', '.join(valid)}")


DEMO_SCRIPT: tuple[Segment, ...] = (
    Segment(None, 3.0),
    Segment("stab", 5.5),
    Segment(None, 2.5),
    Segment("cut", 5.5),
    Segment(None, 2.5),
    Segment("push", 6.0),
    Segment(None, 2.5),
    Segment("flip", 6.0),
    Segment(None, 2.5),
)


@dataclass(frozen=True)
class OperatorProfile:
    """Everything that differs between operators, takes and camera set-ups."""

    scale: float = 0.24  # shoulder width in normalised image units
    center_x: float = 0.50  # midpoint of the shoulders in the image
    center_y: float = 0.33
    speed: float = 1.0  # tempo multiplier of every action
    amplitude: float = 1.0  # size multiplier of every action's motion
    rhythm: float = 0.10  # relative irregularity of the tempo
    object_dx: float = 0.0  # where the sponge lies, body units from OBJECT_HOME
    object_dy: float = 0.0
    camera_dx: float = 0.0  # camera shift, image units
    camera_dy: float = 0.0
    camera_scale: float = 1.0  # about the image centre; 0.95 ~ camera moved back
    jitter: float = 0.002  # landmark noise std, image units
    object_jitter: float = 0.003
    dropout: float = 0.01  # per landmark and frame
    burst_rate: float = 0.05  # landmark dropout bursts per second
    object_dropout: float = 0.01
    object_burst_rate: float = 0.03

    @classmethod
    def random(cls, rng: np.random.Generator) -> OperatorProfile:
        return cls(
            scale=float(rng.uniform(0.18, 0.30)),
            center_x=float(rng.uniform(0.42, 0.58)),
            center_y=float(rng.uniform(0.26, 0.40)),
            speed=float(rng.uniform(0.75, 1.35)),
            amplitude=float(rng.uniform(0.75, 1.3)),
            rhythm=float(rng.uniform(0.03, 0.2)),
            object_dx=float(rng.uniform(-0.15, 0.15)),
            object_dy=float(rng.uniform(-0.10, 0.10)),
            camera_dx=float(rng.uniform(-0.03, 0.03)),
            camera_dy=float(rng.uniform(-0.03, 0.03)),
            camera_scale=float(rng.uniform(0.93, 1.07)),
            jitter=float(rng.uniform(0.0008, 0.004)),
            object_jitter=float(rng.uniform(0.001, 0.005)),
            dropout=float(rng.uniform(0.0, 0.03)),
            burst_rate=float(rng.uniform(0.0, 0.12)),
            object_dropout=float(rng.uniform(0.0, 0.03)),
            object_burst_rate=float(rng.uniform(0.0, 0.08)),
        )


@dataclass
class _Motion:
    """Per-frame body-unit motion of one segment: index fingertip, hand direction, roll, object."""

    tip: np.ndarray  # [n, 2]
    theta: np.ndarray  # [n] hand direction (wrist -> fingertip), radians
    roll: np.ndarray  # [n] 0 = palm down, pi = turned over
    obj: np.ndarray  # [n, 2]


def _smooth_noise(n: int, fps: float, rng: np.random.Generator, corr_s: float) -> np.ndarray:
    """Zero-mean, unit-std noise correlated over about `corr_s` seconds."""
    sigma = max(corr_s * fps, 1.0)
    half = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    x = np.convolve(rng.standard_normal(n + 2 * half), k / k.sum(), mode="valid")[:n]
    return (x - x.mean()) / (x.std() + 1e-9) if n > 1 else np.zeros(n)


class Tempo(Protocol):
    """What `_phase` reads of an operator: both generators' profiles have it."""

    speed: float
    rhythm: float


def _phase(n: int, fps: float, freq: float, prof: Tempo, rng: np.random.Generator) -> np.ndarray:
    """Cycle count over time for a tempo `freq` (Hz) with the operator's speed and rhythm noise."""
    inst = freq * prof.speed * (1.0 + prof.rhythm * _smooth_noise(n, fps, rng, 0.8))
    return rng.uniform(0, 1) + np.cumsum(np.clip(inst, 0.05 * freq, None)) / fps


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _keyframed(n: int, fps: float, keys: Sequence[tuple[float, np.ndarray]]) -> np.ndarray:
    """[n, D] path through (time_s, point) keys, smoothstep between neighbours, held after the last."""
    times = np.asarray([k[0] for k in keys], dtype=float)
    pts = np.stack([np.asarray(k[1], dtype=float) for k in keys])
    t = np.arange(n) / fps
    j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    j1 = np.minimum(j + 1, len(times) - 1)
    span = np.maximum(times[j1] - times[j], 1e-9)
    w = _smoothstep(np.where(j1 > j, (t - times[j]) / span, 0.0))[:, None]
    return pts[j] * (1 - w) + pts[j1] * w


def _cut(
    n: int,
    fps: float,
    prof: OperatorProfile,
    rng: np.random.Generator,
    obj0: np.ndarray,
    style: str = "across",
) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.75, 1.4), prof, rng)
    amp = 0.11 * prof.amplitude * rng.uniform(0.8, 1.2)
    hover = rng.uniform(0.04, 0.08)
    stroke = amp * np.sin(2 * np.pi * ph)
    if style == "across":  # along the body's left-right axis: image x
        x, y_s = stroke, 0.0
    elif style == "depth":  # toward and away from the body: foreshortened into image y
        x, y_s = 0.15 * stroke, rng.uniform(0.3, 0.55) * stroke
    else:  # diagonal: at a slant in the table plane
        ang = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)
        x, y_s = np.cos(ang) * stroke, 0.45 * np.sin(ang) * stroke
    y = -hover + y_s + 0.015 * np.sin(4 * np.pi * ph) + 0.01 * _smooth_noise(n, fps, rng, 0.5)
    tip = obj0 + np.stack([x, y], 1)
    theta = np.full(n, np.pi / 2 + rng.uniform(0.2, 0.5)) + 0.08 * np.sin(2 * np.pi * ph)
    roll = np.full(n, rng.uniform(0.1, 0.4))
    if style != "across":  # the hand held any way the stroke allows
        theta = theta + rng.uniform(-0.5, 0.4)
        roll = roll + rng.uniform(-0.3, 0.6)
    return _Motion(tip, theta, roll, np.repeat(obj0[None], n, 0))


def _stab(
    n: int,
    fps: float,
    prof: OperatorProfile,
    rng: np.random.Generator,
    obj0: np.ndarray,
    style: str = "straight",
) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.8, 1.25), prof, rng)
    frac = ph % 1.0
    height = 0.28 * prof.amplitude * rng.uniform(0.8, 1.2)
    if style == "double":  # two quick plunges, then a rest on the object
        ph = ph * 0.6  # the pair takes longer than one plunge
        frac = ph % 1.0
        up1 = _smoothstep(frac / 0.25)
        down1 = 1.0 - _smoothstep((frac - 0.28) / 0.08)
        up2 = _smoothstep((frac - 0.40) / 0.15) * 0.8
        down2 = 0.8 * (1.0 - _smoothstep((frac - 0.58) / 0.08))
        h = (
            np.select([frac < 0.28, frac < 0.40, frac < 0.58, frac < 0.70], [up1, down1, up2, down2], 0.0)
            * height
        )
    else:
        rise = _smoothstep(frac / 0.6)
        plunge = 1.0 - _smoothstep((frac - 0.72) / 0.12)
        h = np.where(frac < 0.6, rise, np.where(frac < 0.72, 1.0, plunge)) * height
    x = 0.02 * _smooth_noise(n, fps, rng, 1.0)
    theta = np.full(n, np.pi / 2 + rng.uniform(-0.1, 0.2))
    if style == "angled":  # plunging along a slanted line
        slant = rng.choice([-1.0, 1.0]) * rng.uniform(0.35, 0.75)
        x = x + np.tan(slant) * h
        theta = theta - 0.6 * slant
    tip = obj0 + np.stack([x, -h - 0.01], 1)
    roll = np.full(n, rng.uniform(0.1, 0.4))
    return _Motion(tip, theta, roll, np.repeat(obj0[None], n, 0))


def _flip(
    n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray, style: str = "side"
) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.33, 0.48), prof, rng)
    lift = 0.12 * prof.amplitude * rng.uniform(0.8, 1.2)
    turn = np.pi
    approach = np.array([-0.16, -0.02])
    if style == "front":  # from the side nearer the body: above the sponge in the image
        approach = np.array([rng.uniform(-0.06, 0.04), -0.15])
    elif style == "partial":  # a partial turn, lifted higher
        turn = rng.uniform(0.5, 0.7) * np.pi
        lift *= rng.uniform(1.4, 1.9)
        approach = np.array([rng.choice([-0.16, 0.14]), -0.02])
    tip, theta, roll, obj = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros((n, 2))
    o = obj0.astype(float).copy()
    cycle_prev = int(ph[0])
    land_dx = 0.0
    for i in range(n):
        cyc, p = int(ph[i]), ph[i] % 1.0
        if cyc != cycle_prev:  # the sponge lands near, not exactly at, where it was
            o = o + np.array([land_dx, 0.0])
            land_dx = rng.uniform(-0.03, 0.03)
            cycle_prev = cyc
        side = o + approach
        under = o + np.array([0.0, 0.035])
        if p < 0.25:  # slide under
            w = _smoothstep(np.array(p / 0.25))
            tip[i], roll[i], obj[i] = side + w * (under - side), 0.2, o
        elif p < 0.6:  # lift and turn the wrist over
            q = (p - 0.25) / 0.35
            up = lift * np.sin(np.pi * q)
            obj[i] = o + np.array([land_dx * q, -up])
            tip[i], roll[i] = obj[i] + np.array([0.0, 0.035]), 0.2 + (turn - 0.2) * _smoothstep(np.array(q))
        else:  # turn back and withdraw to the side
            q = (p - 0.6) / 0.4
            w = _smoothstep(np.array(q))
            oo = o + np.array([land_dx, 0.0])
            tip[i], roll[i], obj[i] = (
                (oo + np.array([0.0, 0.035])) * (1 - w) + side * w,
                turn - (turn - 0.2) * w,
                oo,
            )
        theta[i] = np.pi / 2 + 0.6 - 0.4 * np.sin(roll[i])
    return _Motion(tip, theta, roll, obj)


def _push(
    n: int,
    fps: float,
    prof: OperatorProfile,
    rng: np.random.Generator,
    obj0: np.ndarray,
    style: str = "sideways",
) -> _Motion:
    if style == "back_forth":
        return _push_back_forth(n, fps, prof, rng, obj0)
    ph = _phase(n, fps, rng.uniform(0.3, 0.42), prof, rng)
    dist = 0.35 * prof.amplitude * rng.uniform(0.8, 1.2)
    half_w = 0.07  # fingertip to sponge centre while pushing
    axis = np.array([1.0, 0.0])
    theta_for = {1.0: np.pi / 2 + 0.9, -1.0: np.pi / 2 - 0.3}
    roll_val = 0.3
    if style == "depth":  # away from and toward the body: image y, foreshortened
        axis = np.array([rng.uniform(-0.25, 0.25), rng.uniform(0.45, 0.7)])
        theta_for = {1.0: np.pi / 2 + rng.uniform(-0.3, 0.3), -1.0: -np.pi / 2 + rng.uniform(-0.3, 0.3)}
    elif style == "edge":  # the side of the hand leads: rolled a quarter turn, shorter strokes
        dist *= rng.uniform(0.55, 0.8)
        roll_val = rng.uniform(1.2, 1.7)
        theta_for = {1.0: np.pi / 2 + rng.uniform(-0.2, 0.3), -1.0: np.pi / 2 + rng.uniform(-0.2, 0.3)}
    tip, theta, roll, obj = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros((n, 2))
    o = obj0.astype(float).copy()
    # Alternate the push direction so the sponge stays on the table over a long take.
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    cycle_prev = int(ph[0])
    start = o.copy()
    lift = np.array([0.0, -0.08])
    came_from = start - direction * (half_w + 0.12) * axis + lift
    for i in range(n):
        cyc, p = int(ph[i]), ph[i] % 1.0
        if cyc != cycle_prev:  # the hand goes round to the other side from wherever it is
            direction, start, cycle_prev, came_from = -direction, o.copy(), cyc, tip[i - 1].copy()
        contact = start - direction * half_w * axis + np.array([0.0, -0.01])
        retreat = start - direction * (half_w + 0.12) * axis + lift
        if p < 0.2:  # come to the side of the sponge (lifting the hand over it when changing sides)
            w = _smoothstep(np.array(p / 0.2))
            arc = np.array([0.0, -0.10 * np.sin(np.pi * w)]) if cyc != int(ph[0]) else 0.0
            tip[i], o = came_from + w * (contact - came_from) + arc, start.copy()
        elif p < 0.65:  # push: sponge and hand travel together
            w = _smoothstep(np.array((p - 0.2) / 0.45))
            tip[i] = contact + direction * dist * w * axis
            # the sponge rides level with the hand's contact point (0.01 above it) either way:
            # `direction * [half_w, 0.01]` lifted it 0.02 on every leftward stroke, and a long
            # scripted take carried the lift on until the object left the training distribution
            o = tip[i] + direction * half_w * axis + np.array([0.0, 0.01])
        else:  # hand comes back, sponge stays
            w = _smoothstep(np.array((p - 0.65) / 0.35))
            end = contact + direction * dist * axis
            tip[i] = end + w * (retreat - end)
        obj[i] = o
        theta[i] = theta_for[direction]
        roll[i] = roll_val
    return _Motion(tip, theta, roll, obj)


def _push_back_forth(
    n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray
) -> _Motion:
    """Fingers on the sponge, moving it back and forth without letting go."""
    ph = _phase(n, fps, rng.uniform(0.35, 0.6), prof, rng)
    dist = 0.30 * prof.amplitude * rng.uniform(0.7, 1.2)
    ang = rng.uniform(-0.4, 0.4)
    axis = np.array([np.cos(ang), 0.5 * np.sin(ang)])
    on_top = np.array([rng.uniform(-0.03, 0.03), -0.04])
    k0 = min(n - 1, max(1, int(0.6 * fps)))  # the hand reaches the sponge in the first 0.6 s
    reach = _smoothstep(np.arange(n) / k0)
    # from where it lies, out and back, once the hand is on it
    along = np.where(np.arange(n) >= k0, 0.5 * dist * (1 - np.cos(2 * np.pi * (ph - ph[k0]))), 0.0)
    obj = obj0 + along[:, None] * axis
    approach = obj0 + np.array([-0.2, -0.1])
    tip = approach + reach[:, None] * (obj + on_top - approach)
    theta = np.full(n, np.pi / 2 + rng.uniform(0.0, 0.8)) + 0.05 * _smooth_noise(n, fps, rng, 1.0)
    roll = np.full(n, rng.uniform(0.1, 0.6))
    return _Motion(tip, theta, roll, obj)


def _idle(
    n: int,
    fps: float,
    prof: OperatorProfile,
    rng: np.random.Generator,
    obj0: np.ndarray,
    style: str | None = None,
) -> _Motion:
    rest = obj0 + REST_OFFSET + rng.uniform(-0.08, 0.08, 2)
    spots = np.repeat(rest[None], n, 0)
    # now and then the operator shifts the resting hand a little
    # every step at least one frame: below 1.25 fps int() made them 0 and the loop never ended
    i = max(1, int(rng.uniform(1.0, 3.0) * fps))
    while i < n:
        j = min(n, i + max(1, int(0.8 * fps)))
        new = rest + rng.uniform(-0.12, 0.12, 2)
        w = _smoothstep(np.linspace(0, 1, j - i))[:, None]
        spots[i:j] = spots[i - 1] + w * (new - spots[i - 1])
        spots[j:] = new
        i = j + max(1, int(rng.uniform(1.5, 4.0) * fps))
    drift = 0.015 * np.stack([_smooth_noise(n, fps, rng, 1.0), _smooth_noise(n, fps, rng, 1.0)], 1)
    tip = spots + drift
    theta = np.pi / 2 + rng.uniform(0.4, 0.9) + 0.05 * _smooth_noise(n, fps, rng, 1.5)
    roll = rng.uniform(0.2, 0.8) + 0.05 * _smooth_noise(n, fps, rng, 1.5)
    return _Motion(tip, theta, roll, np.repeat(obj0[None], n, 0))


# Body-unit places a non-action goes to (shoulders at y = 0, the right one at x = -0.5; y down).
FACE = np.array([-0.05, -0.55])  # chin and mouth
ABOVE_SHOULDER = np.array([-0.85, -0.70])


def _non_action(
    n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray, style: str
) -> _Motion:
    """A motion that is none of the four actions: keyframed hand paths, the sponge left alone
    (straightening nudges it a little). Labelled -1 like idle."""
    dur = n / fps
    rest = obj0 + REST_OFFSET + rng.uniform(-0.08, 0.08, 2)
    sp = prof.speed
    keys: list[tuple[float, np.ndarray]] = [(0.0, rest)]
    t = rng.uniform(0.2, 1.0)
    obj = np.repeat(obj0[None], n, 0)
    theta_base = np.pi / 2 + rng.uniform(0.2, 0.9)
    theta_mod = np.zeros(n)
    if style == "wave":
        spot = ABOVE_SHOULDER + rng.uniform(-0.2, 0.2, 2)
        keys.append((t + 0.7 / sp, spot))
        t += 0.7 / sp
        f = rng.uniform(1.5, 2.6) * sp
        amp = rng.uniform(0.12, 0.25)
        while t < dur - 1.0:
            keys.append((t + 0.5 / f, spot + np.array([amp, rng.uniform(-0.03, 0.03)])))
            keys.append((t + 1.0 / f, spot + np.array([-amp, rng.uniform(-0.03, 0.03)])))
            t += 1.0 / f
        theta_base = -np.pi / 2 + rng.uniform(-0.4, 0.4)
    elif style == "reach":
        while t < dur - 1.0:
            target = np.array([rng.uniform(-1.5, 0.7), rng.uniform(0.3, 1.7)])
            if np.linalg.norm(target - obj0) < 0.35:  # somewhere else than the sponge
                target = target + 0.5 * np.sign(target - obj0 + 1e-6)
            keys.append((t + rng.uniform(0.6, 1.1) / sp, target))
            t = keys[-1][0] + rng.uniform(0.2, 0.8)
            keys.append((t, target + rng.uniform(-0.03, 0.03, 2)))
            t += rng.uniform(0.6, 1.1) / sp
            keys.append((t, rest + rng.uniform(-0.05, 0.05, 2)))
            t += rng.uniform(0.3, 1.5)
    elif style == "face":
        while t < dur - 1.0:
            spot = FACE + rng.uniform(-0.12, 0.12, 2)
            keys.append((t + rng.uniform(0.6, 1.0) / sp, spot))
            t = keys[-1][0]
            for _ in range(int(rng.integers(1, 5))):  # rub, scratch, rest the chin
                t += rng.uniform(0.2, 0.5)
                keys.append((t, spot + rng.uniform(-0.05, 0.05, 2)))
            t += rng.uniform(0.6, 1.0) / sp
            keys.append((t, rest + rng.uniform(-0.05, 0.05, 2)))
            t += rng.uniform(0.5, 2.0)
        theta_base = -np.pi / 2 + rng.uniform(-0.6, 0.6)
    elif style == "drink":
        cup = obj0 + np.array([rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 0.7), rng.uniform(-0.15, 0.15)])
        while t < dur - 1.5:
            keys.append((t + 0.8 / sp, cup))
            t += 0.8 / sp + 0.3
            keys.append((t, cup))
            t += 0.9 / sp
            keys.append((t, FACE + np.array([rng.uniform(-0.1, 0.05), 0.1])))
            t += rng.uniform(0.8, 1.8)
            keys.append((t, FACE + np.array([rng.uniform(-0.1, 0.05), 0.05])))
            t += 0.9 / sp
            keys.append((t, cup))
            t += 0.3
            keys.append((t, cup))
            t += 0.7 / sp
            keys.append((t, rest))
            t += rng.uniform(0.5, 2.0)
        theta_mod = 0.6 * _smooth_noise(n, fps, rng, 0.8)
    elif style == "straighten":
        o = obj0.copy()
        obj_keys: list[tuple[float, np.ndarray]] = [(0.0, o)]
        while t < dur - 1.5:
            side = o + np.array([rng.choice([-0.09, 0.09]), rng.uniform(-0.04, 0.0)])
            keys.append((t + 0.8 / sp, side))
            t += 0.8 / sp
            obj_keys.append((t, o))
            nudge = rng.uniform(-0.04, 0.04, 2) * np.array([1.0, 0.5])
            t += rng.uniform(0.3, 0.6)
            keys.append((t, side + nudge))
            o = o + nudge
            obj_keys.append((t, o))
            t += 0.7 / sp
            keys.append((t, rest + rng.uniform(-0.05, 0.05, 2)))
            t += rng.uniform(0.8, 2.5)
        obj = _keyframed(n, fps, obj_keys)
    elif style == "talk":
        centre = np.array([rng.uniform(-0.8, -0.1), rng.uniform(0.2, 0.9)])
        keys.append((t + 0.6 / sp, centre))
        t += 0.6 / sp
        while t < dur - 0.8:
            t += rng.uniform(0.25, 0.7) / sp
            keys.append((t, centre + rng.uniform(-0.2, 0.2, 2)))
        theta_mod = 0.8 * _smooth_noise(n, fps, rng, 0.6)
        theta_base = rng.uniform(-np.pi, np.pi)
    else:
        raise ValueError(f"unknown non-action {style!r}; valid: {', '.join(NON_ACTIONS)}")
    keys.append((max(t, dur - 0.8) + 0.8 / sp, rest))  # back to rest if time allows
    tip = _keyframed(n, fps, keys) + 0.01 * np.stack([_smooth_noise(n, fps, rng, 0.7) for _ in range(2)], 1)
    theta = theta_base + theta_mod + 0.05 * _smooth_noise(n, fps, rng, 1.5)
    roll = rng.uniform(0.0, 1.2) + 0.4 * _smooth_noise(n, fps, rng, 1.2)
    return _Motion(tip, theta, roll, obj)


_GENERATORS = {"cut": _cut, "stab": _stab, "flip": _flip, "push": _push, None: _idle}


def _arm(shoulder: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    """Elbow positions from a 2-link IK, elbow bent outward (towards the image left)."""
    d_vec = wrist - shoulder
    d = np.linalg.norm(d_vec, axis=1, keepdims=True).clip(1e-6)
    u = d_vec / d
    d_c = np.clip(d, abs(UPPER_ARM - FOREARM) + 1e-3, UPPER_ARM + FOREARM - 1e-3)
    a = (UPPER_ARM**2 - FOREARM**2 + d_c**2) / (2 * d_c)
    h = np.sqrt(np.clip(UPPER_ARM**2 - a**2, 0.0, None))
    perp = np.stack([-u[:, 1], u[:, 0]], 1)
    return shoulder + a * u + h * perp


def _render(motion: _Motion, prof: OperatorProfile, fps: float, rng: np.random.Generator) -> np.ndarray:
    """Body-unit motion -> normalised image nodes [T, 8, 2] (no noise yet)."""
    n = motion.tip.shape[0]
    sway = 0.02 * np.stack([_smooth_noise(n, fps, rng, 2.0), _smooth_noise(n, fps, rng, 2.0)], 1)
    lean = 0.06 * (motion.tip - motion.tip.mean(0))
    l_sh = np.array([0.5, 0.0]) + sway + 0.3 * lean
    r_sh = np.array([-0.5, 0.0]) + sway + lean
    d = np.stack([np.cos(motion.theta), np.sin(motion.theta)], 1)
    nrm = np.stack([-d[:, 1], d[:, 0]], 1)
    c = np.cos(motion.roll)[:, None]
    s = np.sin(motion.roll)[:, None]
    wrist = motion.tip - HAND * d
    pinky = wrist + 0.78 * HAND * d + 0.10 * c * nrm + 0.02 * s * d
    index = motion.tip + 0.015 * c * nrm
    thumb = wrist + 0.50 * HAND * d - 0.11 * c * nrm - 0.03 * s * d
    elbow = _arm(r_sh, wrist)
    body = np.stack([l_sh, r_sh, elbow, wrist, pinky, index, thumb, motion.obj], 1)  # [T, 8, 2]
    img = np.array([prof.center_x, prof.center_y]) + prof.scale * body
    centre = np.array([0.5, 0.5])
    img = centre + prof.camera_scale * (img - centre) + np.array([prof.camera_dx, prof.camera_dy])
    return img


def _corrupt(nodes: np.ndarray, prof: OperatorProfile, fps: float, rng: np.random.Generator) -> np.ndarray:
    """Add detector jitter and dropouts (single frames and bursts) as NaN."""
    t = nodes.shape[0]
    out = nodes.copy()
    out[:, :7] += rng.normal(0.0, prof.jitter, (t, 7, 2))
    out[:, 7] += rng.normal(0.0, prof.object_jitter, (t, 2))
    drop = np.zeros((t, N_NODES), dtype=bool)
    drop[:, 1:7] = rng.uniform(size=(t, 6)) < prof.dropout
    drop[:, 0] = rng.uniform(size=t) < prof.dropout * 0.3
    drop[:, 7] = rng.uniform(size=t) < prof.object_dropout
    groups = ([3, 4, 5, 6], [4, 5, 6], [5], [2, 3, 4, 5, 6])
    for _ in range(rng.poisson(prof.burst_rate * t / fps)):
        start, length = int(rng.integers(0, t)), int(rng.integers(3, 16))
        drop[start : start + length, groups[int(rng.integers(len(groups)))]] = True
    for _ in range(rng.poisson(prof.object_burst_rate * t / fps)):
        start, length = int(rng.integers(0, t)), int(rng.integers(3, 20))
        drop[start : start + length, 7] = True
    out[drop] = np.nan
    out[(out < -0.05) | (out > 1.05)] = np.nan  # out of frame: not detected
    out[np.isnan(out).any(-1)] = np.nan
    return out.astype(np.float32)


def _blend(prev_end: tuple[np.ndarray, float, float], m: _Motion, k: int) -> None:
    """Make the first k frames of `m` a smooth move from the previous segment's last hand state."""
    if k <= 0:
        return
    tip0, theta0, roll0 = prev_end
    w = _smoothstep(np.linspace(0, 1, k + 1)[1:])
    m.tip[:k] = tip0 + w[:, None] * (m.tip[:k] - tip0)
    m.theta[:k] = theta0 + w * (m.theta[:k] - theta0)
    m.roll[:k] = roll0 + w * (m.roll[:k] - roll0)


def synthesize(
    script: Sequence[Segment],
    fps: float = 20.0,
    seed: int = 0,
    operator: OperatorProfile | None = None,
    clean: bool = False,
    styles: Mapping[str, Sequence[str]] | None = None,
) -> SessionData:
    """Generate one session following `script`; labels are the action index, -1 on idle, non-actions
    and transitions.

    `operator` defaults to a random profile drawn from `seed`; `clean=True` skips jitter and dropouts.
    A one-segment script is a single-action clip (the paper's 7.5 s takes): no transition, every frame
    labelled with the action. A segment without a style takes, with `styles` (action -> allowed
    styles), one drawn from those; without, each action's first style (how this generator did every
    action before it had styles, so the demo's and the tests' streams are unchanged).
    """
    if not script:
        raise ValueError("script is empty")
    rng = np.random.default_rng(seed)
    style_rng = np.random.default_rng([seed, 11])  # apart from rng: a style choice moves no other draw
    prof = operator if operator is not None else OperatorProfile.random(rng)
    obj = OBJECT_HOME + np.array([prof.object_dx, prof.object_dy])
    motions: list[_Motion] = []
    labels: list[np.ndarray] = []
    used: list[str | None] = []
    for idx, seg in enumerate(script):
        n = max(1, int(round(seg.duration_s * fps)))
        style = resolve_style(seg, styles, style_rng)
        used.append(style)
        if seg.action is None and style is not None:
            m = _non_action(n, fps, prof, rng, obj.copy(), style)
        elif seg.action is None:
            m = _idle(n, fps, prof, rng, obj.copy())
        else:
            m = _GENERATORS[seg.action](n, fps, prof, rng, obj.copy(), style)
        k = 0
        if idx > 0:
            k = min(int(TRANSITION_S * fps / max(prof.speed, 0.5)), n // 3)
            prev = motions[-1]
            _blend((prev.tip[-1], float(prev.theta[-1]), float(prev.roll[-1])), m, k)
        lab = np.full(n, -1 if seg.action is None else ACTION_CLASSES.index(seg.action), dtype=np.int16)
        lab[:k] = -1
        motions.append(m)
        labels.append(lab)
        obj = m.obj[-1].copy()
    motion = _Motion(
        np.concatenate([m.tip for m in motions]),
        np.concatenate([m.theta for m in motions]),
        np.concatenate([m.roll for m in motions]),
        np.concatenate([m.obj for m in motions]),
    )
    nodes = _render(motion, prof, fps, rng)
    if not clean:
        nodes = _corrupt(nodes, prof, fps, rng)
    conf = np.where(np.isnan(nodes[..., 0]), 0.0, rng.uniform(0.6, 1.0, nodes.shape[:2])).astype(np.float32)
    meta = {
        "generator": "planar",
        "seed": seed,
        "operator": asdict(prof),
        "script": [[s.action, s.duration_s, st] for s, st in zip(script, used, strict=True)],
        "styles": sorted({f"{s.action or 'none'}:{st}" for s, st in zip(script, used, strict=True) if st}),
        "kind": _kind(script),
    }
    return SessionData(nodes=nodes, labels=np.concatenate(labels), fps=fps, confidence=conf, meta=meta)


def _kind(script: Sequence[Segment]) -> str:
    if len(script) == 1:
        if script[0].action is None:
            return "non_action" if script[0].style else "idle"
        return script[0].action
    return "script"


def resolve_style(
    seg: Segment, styles: Mapping[str, Sequence[str]] | None, rng: np.random.Generator
) -> str | None:
    """The style a segment is generated in (None: idle). Shared by both generators."""
    if seg.style is not None or seg.action is None:
        return seg.style
    if styles is None:
        return STYLES[seg.action][0]
    allowed = list(styles.get(seg.action, STYLES[seg.action]))
    if not allowed:
        raise ValueError(f"no style left for action {seg.action!r}")
    return str(allowed[int(rng.integers(len(allowed)))])


def random_script(
    rng: np.random.Generator, n_actions: int | None = None, non_action_share: float = 0.0
) -> list[Segment]:
    """Idle, then 3-5 actions with idle stretches between and after (for FSM and end-to-end tests).

    With `non_action_share` > 0 that share of the stretches between actions is a non-action
    (waving, drinking, ...) instead of rest, drawn after the script so the same `rng` gives the
    same actions and durations either way.
    """
    n_actions = n_actions or int(rng.integers(3, 6))
    script = [Segment(None, float(rng.uniform(2.0, 3.5)))]
    for _ in range(n_actions):
        script.append(Segment(str(rng.choice(ACTION_CLASSES)), float(rng.uniform(4.0, 7.0))))
        script.append(Segment(None, float(rng.uniform(2.0, 4.0))))
    if non_action_share > 0:
        for i, seg in enumerate(script):
            if seg.action is None and rng.uniform() < non_action_share:
                style = str(NON_ACTIONS[int(rng.integers(len(NON_ACTIONS)))])
                script[i] = Segment(None, max(seg.duration_s, 3.0), style)
    return script


def non_action_script(rng: np.random.Generator, minutes: float = 1.0) -> list[Segment]:
    """Only non-actions and rest, `minutes` long: what must never move the robot."""
    script: list[Segment] = [Segment(None, float(rng.uniform(1.0, 2.0)))]
    total = script[0].duration_s
    while total < minutes * 60:
        style = str(NON_ACTIONS[int(rng.integers(len(NON_ACTIONS)))])
        script.append(Segment(None, float(rng.uniform(4.0, 9.0)), style))
        script.append(Segment(None, float(rng.uniform(1.0, 3.0))))
        total += script[-2].duration_s + script[-1].duration_s
    return script


class SyntheticOperator:
    """Realtime-friendly source: yields (nodes[8, 2] float32 with NaN, label) one frame at a time."""

    def __init__(
        self, script: Sequence[Segment] = DEMO_SCRIPT, fps: float = 20.0, seed: int = 0, loop: bool = False
    ) -> None:
        self.script = list(script)
        self.fps = fps
        self.seed = seed
        self.loop = loop

    def frames(self) -> Iterator[tuple[np.ndarray, int]]:
        seed = self.seed
        while True:
            data = synthesize(self.script, fps=self.fps, seed=seed)
            for t in range(data.n_frames):
                yield data.nodes[t], int(data.labels[t])
            if not self.loop:
                return
            seed += 1


def generate_dataset(
    out_dir: str | Path,
    sessions: int = 280,
    frames: int = 150,
    fps: float = 20.0,
    idle_sessions: int = 0,
    scripted_sessions: int = 0,
    seed: int = 0,
    progress: bool = True,
    generator: str = "planar",
    styles: Mapping[str, Sequence[str]] | None = None,
    non_action_sessions: int = 0,
    non_action_share: float = 0.0,
) -> list[Path]:
    """Write `sessions` single-action clips (classes balanced), idle clips, non-action clips and
    scripted sessions (`non_action_share` of their rests made non-actions) with `generator`.

    `styles` (action -> allowed styles) draws each action segment's style from those; None keeps
    each action's first style (the dataset this command wrote before styles existed).
    """
    from tqdm import tqdm

    synth = synthesizer(generator)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, list[Segment]]] = []
    for i in range(sessions):
        action = ACTION_CLASSES[i % len(ACTION_CLASSES)]
        jobs.append((f"{action}_{i:04d}", [Segment(action, frames / fps)]))
    for i in range(idle_sessions):
        jobs.append((f"idle_{i:04d}", [Segment(None, frames / fps)]))
    script_rng = np.random.default_rng([seed, 7])
    for i in range(scripted_sessions):
        jobs.append((f"script_{i:04d}", random_script(script_rng, non_action_share=non_action_share)))
    for i in range(non_action_sessions):
        jobs.append((f"nonaction_{i:04d}", [Segment(None, frames / fps, NON_ACTIONS[i % len(NON_ACTIONS)])]))
    paths: list[Path] = []
    try:  # the bar is closed on Ctrl-C too, so the line below starts on a line of its own
        with tqdm(jobs, desc=f"synth {generator}", unit="session", disable=not progress) as bar:
            for k, (name, script) in enumerate(bar):
                state = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
                data = synth(script, fps=fps, seed=state, styles=styles)
                paths.append(save_session(out / f"{name}.npz", data))  # whole file or none
    except KeyboardInterrupt:
        log.warning("interrupted: %d of %d sessions written to %s", len(paths), len(jobs), out)
        raise
    log.info("wrote %d %s sessions to %s", len(paths), generator, out)
    return paths


def synthesizer(generator: str):  # noqa: ANN201 - one of two functions of the same signature
    """`synthesize` of the named generator ('planar' here, '3d' in synthetic3d)."""
    check_generator(generator)
    if generator == "3d":
        from services.operator_side.synthetic3d import synthesize as synth3d

        return synth3d
    return synthesize


def nominal_operator(**changes: float) -> OperatorProfile:
    """The default profile with some fields changed (tests, docs plots)."""
    return replace(OperatorProfile(), **changes)
