"""A second synthetic operator, built on another principle: a 3D body in a 3D scene, seen by a camera.

The planar operator (`synthetic.py`) draws the actions straight into the image plane, so every
session it writes is one frontal, orthographic view. A real camera adds perspective and viewpoint:
a push away from the body climbs the image and shrinks, a cut along the table's depth is a small
vertical wobble, a camera 30 degrees to the side squeezes the shoulders. This module writes the
same `.npz` sessions from a different model, so a recognizer trained on one generator can be
measured on the other:

- **Body**: shoulders, a right arm of upper arm and forearm (lengths scaled with the shoulder
  width), a rigid hand carrying the pinky, index and thumb points. The wrist is placed by the
  hand's path; the elbow closes a 3D two-link chain with a swivel angle that keeps it below and
  outside the arm, the elbow's flexion limited to [15, 150] degrees (a target out of reach pulls
  the shoulder forward, then stops the wrist at the reach limit).
- **Scene**: metres, z up, the table top at z = 0, the operator facing +y; the sponge lies on the
  table in front of the right hand. Motions are 3D paths of the index fingertip *relative to the
  sponge*, with the hand's pointing direction and roll (palm down = 0, turned over = pi).
- **Camera**: a pinhole whose pose is drawn per session -- distance (from the framing), height and
  pitch, yaw within +-35 degrees of frontal, a few degrees of roll, focal length (field of view
  ~35-65 degrees) and principal point -- projecting onto the normalised 640x480 image.
- **Styles and non-actions**: the families of `styles.py`, each with its own 3D path.

The sensor model (jitter, single-frame and burst dropouts, out-of-frame) is the planar
generator's, applied in image space, because it models the detector, not the operator.

    data = synthesize([Segment("push", 7.5, "depth")], seed=3)
    teleop synth --generator 3d --out runs/data/train3d --styles all --non-action-sessions 60
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from services.operator_side.styles import NON_ACTIONS, STYLES
from services.operator_side.synthetic import (
    TRANSITION_S,
    OperatorProfile,
    Segment,
    _corrupt,
    _keyframed,
    _kind,
    _phase,
    _smooth_noise,
    _smoothstep,
    resolve_style,
)
from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData

IMAGE_W, IMAGE_H = 640, 480
SPONGE_HALF_H = 0.015  # the sponge's centre above the table (m)


@dataclass(frozen=True)
class Body3D:
    """One operator's body and tempo (metres)."""

    shoulder_w: float = 0.38
    shoulder_h: float = 0.35  # shoulders above the table top
    upper_arm: float = 0.30
    forearm: float = 0.27
    hand: float = 0.17  # wrist to index fingertip
    object_x: float = 0.14  # sponge centre, right of the body's midline (+x = operator's right)
    object_y: float = 0.28  # in front of the shoulders
    speed: float = 1.0
    amplitude: float = 1.0
    rhythm: float = 0.1
    swivel: float = 0.5  # elbow: 0 = straight down, 1 = out to the side
    rest_dx: float = -0.10  # where the idle hand rests, from the sponge
    rest_dy: float = -0.06

    @classmethod
    def random(cls, rng: np.random.Generator) -> Body3D:
        w = float(rng.uniform(0.32, 0.44))
        k = w / 0.38
        return cls(
            shoulder_w=w,
            shoulder_h=float(rng.uniform(0.28, 0.42)),
            upper_arm=0.30 * k * float(rng.uniform(0.93, 1.07)),
            forearm=0.27 * k * float(rng.uniform(0.93, 1.07)),
            hand=0.17 * k * float(rng.uniform(0.92, 1.08)),
            object_x=float(rng.uniform(-0.02, 0.22)),
            object_y=float(rng.uniform(0.20, 0.36)),
            speed=float(rng.uniform(0.7, 1.4)),
            amplitude=float(rng.uniform(0.7, 1.35)),
            rhythm=float(rng.uniform(0.03, 0.22)),
            swivel=float(rng.uniform(0.2, 0.8)),
            rest_dx=float(rng.uniform(-0.18, 0.0)),
            rest_dy=float(rng.uniform(-0.12, 0.02)),
        )


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at the operator; angles in degrees, focal length in image widths."""

    yaw: float = 0.0  # about the vertical through the target; 0 = straight in front of the operator
    elevation: float = 15.0  # camera above the target, looking down
    roll: float = 0.0
    focal: float = 1.0
    framing: float = 0.24  # shoulder width / image width at the target's distance
    cx: float = 0.5
    cy: float = 0.5
    target_dz: float = 0.0  # aim point above or below the halfway point of shoulders and table

    @classmethod
    def random(cls, rng: np.random.Generator) -> Camera:
        return cls(
            yaw=float(rng.uniform(-35.0, 35.0)),
            elevation=float(rng.uniform(-5.0, 35.0)),
            roll=float(rng.uniform(-5.0, 5.0)),
            focal=float(rng.uniform(0.75, 1.45)),
            framing=float(rng.uniform(0.16, 0.32)),
            cx=float(rng.uniform(0.44, 0.56)),
            cy=float(rng.uniform(0.42, 0.58)),
            target_dz=float(rng.uniform(-0.08, 0.08)),
        )

    def project(self, points: np.ndarray, body: Body3D) -> np.ndarray:
        """World points [..., 3] -> normalised image (x right, y down) [..., 2]."""
        target = np.array(
            [body.object_x * 0.4, body.object_y * 0.35, body.shoulder_h * 0.55 + self.target_dz]
        )
        yaw, el, roll = (math.radians(v) for v in (self.yaw, self.elevation, self.roll))
        dist = self.focal * body.shoulder_w / self.framing
        away = np.array([math.sin(yaw) * math.cos(el), math.cos(yaw) * math.cos(el), math.sin(el)])
        centre = target + dist * away
        fwd = -away
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        c, s = math.cos(roll), math.sin(roll)
        right, down = c * right + s * down, -s * right + c * down
        rel = points - centre
        z = np.maximum(rel @ fwd, 0.05)
        u = self.cx + self.focal * (rel @ right) / z
        v = self.cy + self.focal * (IMAGE_W / IMAGE_H) * (rel @ down) / z
        return np.stack([u, v], -1)


@dataclass
class _Path:
    """Per-frame motion of one segment, relative to nothing: world metres."""

    tip: np.ndarray  # [n, 3] index fingertip
    yaw: np.ndarray  # [n] hand pointing direction about z (0 = forward, + = toward the body's left)
    pitch: np.ndarray  # [n] pointing down from horizontal
    roll: np.ndarray  # [n] about the pointing direction: 0 palm down, pi turned over
    obj: np.ndarray  # [n, 3] sponge centre


def _planar_dir(angle: float) -> np.ndarray:
    """Unit vector in the table plane; 0 = the body's right (+x), pi/2 = away from the body (+y)."""
    return np.array([math.cos(angle), math.sin(angle), 0.0])


def _hold(n: int, value: float) -> np.ndarray:
    return np.full(n, value, dtype=float)


def _cut(n: int, fps: float, b: Body3D, rng: np.random.Generator, o: np.ndarray, style: str) -> _Path:
    ph = _phase(n, fps, rng.uniform(0.8, 1.8), b, rng)
    length = 0.035 * b.amplitude * rng.uniform(0.7, 1.5)  # half-stroke, metres
    ang = {"across": 0.0, "depth": math.pi / 2, "diagonal": rng.choice([-1, 1]) * rng.uniform(0.5, 1.1)}[
        style
    ]
    ang += rng.uniform(-0.25, 0.25)
    d = _planar_dir(ang)
    hover = rng.uniform(0.02, 0.07)
    stroke = length * np.sin(2 * np.pi * ph)
    tip = o + stroke[:, None] * d + np.array([0.0, 0.0, hover])
    tip[:, 2] += 0.006 * np.sin(4 * np.pi * ph) + 0.004 * _smooth_noise(n, fps, rng, 0.5)
    along = rng.uniform() < 0.5  # the blade along the stroke, or the hand across it
    yaw = (ang - math.pi / 2 if along else ang) + rng.uniform(-0.3, 0.3)
    return _Path(
        tip,
        _hold(n, yaw) + 0.05 * np.sin(2 * np.pi * ph),
        _hold(n, rng.uniform(0.5, 1.1)),
        _hold(n, rng.uniform(-0.3, 0.5)),
        np.repeat(o[None], n, 0),
    )


def _stab(n: int, fps: float, b: Body3D, rng: np.random.Generator, o: np.ndarray, style: str) -> _Path:
    ph = _phase(n, fps, rng.uniform(0.7, 1.3) * (0.6 if style == "double" else 1.0), b, rng)
    frac = ph % 1.0
    height = 0.12 * b.amplitude * rng.uniform(0.7, 1.5)
    if style == "double":
        h = np.select(
            [frac < 0.22, frac < 0.30, frac < 0.45, frac < 0.53],
            [
                _smoothstep(frac / 0.22),
                1 - _smoothstep((frac - 0.22) / 0.08),
                0.75 * _smoothstep((frac - 0.30) / 0.15),
                0.75 * (1 - _smoothstep((frac - 0.45) / 0.08)),
            ],
            0.0,
        )
    else:
        pause = rng.uniform(0.0, 0.15)  # some wait at the top
        top = 0.55 + pause
        h = np.where(
            frac < 0.55,
            _smoothstep(frac / 0.55),
            np.where(frac < top, 1.0, 1 - _smoothstep((frac - top) / 0.1)),
        )
    h = h * height
    line = np.array([0.0, 0.0, 1.0])
    pitch = rng.uniform(1.0, 1.45)
    if style == "angled":
        tilt = rng.uniform(0.35, 0.7)
        line = np.array(
            [math.sin(tilt) * rng.choice([-1, 1]), -math.sin(tilt) * rng.uniform(0.0, 1.0), math.cos(tilt)]
        )
        line /= np.linalg.norm(line)
        pitch -= 0.4
    tip = o + np.array([0.0, 0.0, 0.01]) + h[:, None] * line
    tip[:, :2] += 0.006 * np.stack([_smooth_noise(n, fps, rng, 1.0) for _ in range(2)], 1)
    return _Path(
        tip,
        _hold(n, rng.uniform(-0.6, 0.4)),
        _hold(n, pitch),
        _hold(n, rng.uniform(-0.3, 0.4)),
        np.repeat(o[None], n, 0),
    )


def _flip(n: int, fps: float, b: Body3D, rng: np.random.Generator, o0: np.ndarray, style: str) -> _Path:
    ph = _phase(n, fps, rng.uniform(0.3, 0.5), b, rng)
    lift = 0.05 * b.amplitude * rng.uniform(0.7, 1.4)
    turn = math.pi * rng.uniform(0.85, 1.0)
    side_ang = {"side": 0.0, "front": -math.pi / 2, "partial": rng.choice([0.0, math.pi, -math.pi / 2])}[
        style
    ]
    side_ang += rng.uniform(-0.35, 0.35)
    if style == "partial":
        turn = math.pi * rng.uniform(0.45, 0.7)
        lift *= rng.uniform(1.5, 2.2)
    approach = 0.09 * _planar_dir(side_ang) + np.array([0.0, 0.0, 0.02])
    yaw_h = side_ang + math.pi / 2  # pointing from the approach side toward the sponge
    tip, roll, obj = np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3))
    o = o0.copy()
    prev = int(ph[0])
    land = np.zeros(3)
    for i in range(n):
        cyc, p = int(ph[i]), ph[i] % 1.0
        if cyc != prev:
            o = o + land
            land = np.array([*rng.uniform(-0.015, 0.015, 2), 0.0])
            prev = cyc
        under = o + np.array([0.0, 0.0, -0.01])
        if p < 0.25:
            w = _smoothstep(np.array(p / 0.25))
            tip[i], roll[i], obj[i] = o + approach + w * (under - o - approach), 0.15, o
        elif p < 0.6:
            q = (p - 0.25) / 0.35
            obj[i] = o + land * q + np.array([0.0, 0.0, lift * math.sin(math.pi * q)])
            tip[i], roll[i] = (
                obj[i] + np.array([0.0, 0.0, -0.01]),
                0.15 + (turn - 0.15) * _smoothstep(np.array(q)),
            )
        else:
            q = (p - 0.6) / 0.4
            w = _smoothstep(np.array(q))
            oo = o + land
            tip[i], roll[i], obj[i] = (
                (oo - np.array([0, 0, 0.01])) * (1 - w) + (oo + approach) * w,
                turn * (1 - w) + 0.15 * w,
                oo,
            )
    return _Path(tip, _hold(n, yaw_h), _hold(n, rng.uniform(0.2, 0.6)), roll, obj)


def _push(n: int, fps: float, b: Body3D, rng: np.random.Generator, o0: np.ndarray, style: str) -> _Path:
    dist = 0.12 * b.amplitude * rng.uniform(0.7, 1.4)
    half = 0.045  # fingertip to sponge centre while pushing
    if style == "back_forth":
        ph = _phase(n, fps, rng.uniform(0.4, 0.8), b, rng)
        d = _planar_dir(rng.uniform(-0.5, 0.5) + rng.choice([0.0, math.pi / 2]))
        k0 = min(n - 1, max(1, int(0.6 * fps)))
        reach = _smoothstep(np.arange(n) / k0)
        along = np.where(np.arange(n) >= k0, 0.5 * dist * (1 - np.cos(2 * np.pi * (ph - ph[k0]))), 0.0)
        obj = o0 + along[:, None] * d
        top = np.array([0.0, 0.0, 0.02])
        start = o0 + np.array([0.08, -0.06, 0.06])
        tip = start + reach[:, None] * (obj + top - start)
        return _Path(
            tip,
            _hold(n, rng.uniform(-0.5, 0.3)),
            _hold(n, rng.uniform(0.6, 1.2)),
            _hold(n, rng.uniform(-0.2, 0.4)),
            obj,
        )
    ph = _phase(n, fps, rng.uniform(0.3, 0.45), b, rng)
    base = {"sideways": 0.0, "depth": math.pi / 2, "edge": rng.choice([0.0, math.pi / 2])}[style]
    base += rng.uniform(-0.3, 0.3)
    roll_v = rng.uniform(1.2, 1.7) if style == "edge" else rng.uniform(-0.2, 0.4)
    if style == "edge":
        dist *= rng.uniform(0.5, 0.8)
    over = rng.uniform() < 0.5  # the hand comes back over the sponge, or around it
    tip, yaw, obj = np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3))
    o = o0.copy()
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    prev = int(ph[0])
    start = o.copy()
    d = direction * _planar_dir(base)
    came = start - (half + 0.06) * d + np.array([0, 0, 0.05])
    for i in range(n):
        cyc, p = int(ph[i]), ph[i] % 1.0
        if cyc != prev:  # next stroke the other way, so the sponge stays near where it was
            direction, start, prev, came = -direction, o.copy(), cyc, tip[i - 1].copy()
            d = direction * _planar_dir(base)
        contact = start - half * d + np.array([0.0, 0.0, 0.005])
        if p < 0.2:
            w = _smoothstep(np.array(p / 0.2))
            up = 0.06 * math.sin(math.pi * float(w)) if over else 0.0
            side = 0.0 if over else 0.05 * math.sin(math.pi * float(w))
            tip[i] = came + w * (contact - came) + np.array([0, 0, up]) + side * np.cross([0, 0, 1.0], d)
        elif p < 0.65:
            w = _smoothstep(np.array((p - 0.2) / 0.45))
            tip[i] = contact + dist * w * d
            o = tip[i] + half * d + np.array([0.0, 0.0, -0.005])
        else:
            w = _smoothstep(np.array((p - 0.65) / 0.35))
            end = contact + dist * d
            tip[i] = end + w * (end - 0.06 * d + np.array([0, 0, 0.05]) - end)
        obj[i] = o
        # fingertips lead along the stroke; "edge" turns the hand across it, the side leading
        stroke_yaw = math.atan2(d[1], d[0]) - math.pi / 2
        yaw[i] = stroke_yaw + (math.pi / 2 if style == "edge" else 0.0)
    return _Path(tip, yaw, _hold(n, rng.uniform(0.4, 0.9)), _hold(n, roll_v), obj)


def _idle(n: int, fps: float, b: Body3D, rng: np.random.Generator, o: np.ndarray) -> _Path:
    rest = o + np.array([b.rest_dx, b.rest_dy, 0.01]) + np.array([*rng.uniform(-0.04, 0.04, 2), 0.0])
    keys: list[tuple[float, np.ndarray]] = [(0.0, rest)]
    t = rng.uniform(1.0, 3.0)
    while t < n / fps:
        keys.append((t + 0.8, rest + np.array([*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.0, 0.03)])))
        t += 0.8 + rng.uniform(1.5, 4.0)
    tip = _keyframed(n, fps, keys) + 0.006 * np.stack([_smooth_noise(n, fps, rng, 1.0) for _ in range(3)], 1)
    tip[:, 2] = np.maximum(tip[:, 2], 0.005)
    return _Path(
        tip,
        _hold(n, rng.uniform(-0.8, 0.2)) + 0.05 * _smooth_noise(n, fps, rng, 1.5),
        _hold(n, rng.uniform(0.1, 0.6)),
        _hold(n, rng.uniform(-0.2, 0.6)),
        np.repeat(o[None], n, 0),
    )


def _non_action(n: int, fps: float, b: Body3D, rng: np.random.Generator, o0: np.ndarray, style: str) -> _Path:
    dur = n / fps
    rest = o0 + np.array([b.rest_dx, b.rest_dy, 0.01])
    r_sh = np.array([b.shoulder_w / 2, 0.0, b.shoulder_h])
    face = np.array([0.0, 0.08, b.shoulder_h + 0.20])  # chin, in front of the neck
    sp = b.speed
    keys: list[tuple[float, np.ndarray]] = [(0.0, rest)]
    t = rng.uniform(0.2, 1.0)
    obj = np.repeat(o0[None], n, 0)
    yaw_b, pitch_b = rng.uniform(-0.8, 0.3), rng.uniform(-0.3, 0.5)
    yaw_mod = np.zeros(n)
    if style == "wave":
        spot = r_sh + np.array([rng.uniform(0.0, 0.15), rng.uniform(0.1, 0.3), rng.uniform(0.1, 0.3)])
        keys.append((t + 0.7 / sp, spot))
        t += 0.7 / sp
        f = rng.uniform(1.5, 2.6) * sp
        amp = rng.uniform(0.06, 0.14)
        while t < dur - 1.0:
            keys.append((t + 0.5 / f, spot + np.array([amp, 0.0, rng.uniform(-0.01, 0.01)])))
            keys.append((t + 1.0 / f, spot + np.array([-amp, 0.0, rng.uniform(-0.01, 0.01)])))
            t += 1.0 / f
        pitch_b = -1.2  # fingers up
    elif style == "reach":
        while t < dur - 1.0:
            ang = rng.uniform(-0.4, 2.6)
            far = np.array([b.shoulder_w / 2, 0.0, 0.0]) + rng.uniform(0.35, 0.6) * _planar_dir(ang)
            far[2] = rng.choice([0.01, rng.uniform(0.1, 0.35)])
            if np.linalg.norm((far - o0)[:2]) < 0.12:
                far[:2] += 0.15 * (far - o0)[:2] / (np.linalg.norm((far - o0)[:2]) + 1e-9)
            keys.append((t + rng.uniform(0.6, 1.1) / sp, far))
            t = keys[-1][0] + rng.uniform(0.2, 0.8)
            keys.append((t, far))
            t += rng.uniform(0.6, 1.1) / sp
            keys.append((t, rest))
            t += rng.uniform(0.3, 1.5)
    elif style == "face":
        while t < dur - 1.0:
            spot = face + np.array(
                [rng.uniform(-0.05, 0.06), rng.uniform(-0.04, 0.02), rng.uniform(-0.03, 0.08)]
            )
            keys.append((t + rng.uniform(0.6, 1.0) / sp, spot))
            t = keys[-1][0]
            for _ in range(int(rng.integers(1, 5))):
                t += rng.uniform(0.2, 0.5)
                keys.append((t, spot + rng.uniform(-0.02, 0.02, 3)))
            t += rng.uniform(0.6, 1.0) / sp
            keys.append((t, rest))
            t += rng.uniform(0.5, 2.0)
        pitch_b, yaw_b = -0.9, rng.uniform(0.5, 1.5)
    elif style == "drink":
        cup = o0 + np.array(
            [rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.25), rng.uniform(-0.08, 0.05), 0.06]
        )
        while t < dur - 1.5:
            keys += [(t + 0.8 / sp, cup), (t + 0.8 / sp + 0.3, cup)]
            t += 0.8 / sp + 0.3 + 0.9 / sp
            keys.append((t, face + np.array([0.0, 0.04, -0.03])))
            t += rng.uniform(0.8, 1.8)
            keys.append((t, face + np.array([0.0, 0.05, 0.0])))
            t += 0.9 / sp
            keys += [(t, cup), (t + 0.3, cup)]
            t += 0.3 + 0.7 / sp
            keys.append((t, rest))
            t += rng.uniform(0.5, 2.0)
        yaw_mod = 0.5 * _smooth_noise(n, fps, rng, 0.8)
        pitch_b = rng.uniform(-0.3, 0.3)
    elif style == "straighten":
        o = o0.copy()
        obj_keys: list[tuple[float, np.ndarray]] = [(0.0, o)]
        while t < dur - 1.5:
            side = o + 0.05 * _planar_dir(rng.uniform(-math.pi, math.pi)) + np.array([0, 0, 0.005])
            keys.append((t + 0.8 / sp, side))
            t += 0.8 / sp
            obj_keys.append((t, o))
            nudge = np.array([*rng.uniform(-0.015, 0.015, 2), 0.0])
            t += rng.uniform(0.3, 0.6)
            keys.append((t, side + nudge))
            o = o + nudge
            obj_keys.append((t, o))
            t += 0.7 / sp
            keys.append((t, rest))
            t += rng.uniform(0.8, 2.5)
        obj = _keyframed(n, fps, obj_keys)
    elif style == "talk":
        centre = np.array(
            [rng.uniform(0.0, 0.25), rng.uniform(0.15, 0.35), b.shoulder_h * rng.uniform(0.2, 0.7)]
        )
        keys.append((t + 0.6 / sp, centre))
        t += 0.6 / sp
        while t < dur - 0.8:
            t += rng.uniform(0.25, 0.7) / sp
            keys.append((t, centre + rng.uniform(-0.08, 0.08, 3)))
        yaw_mod = 0.9 * _smooth_noise(n, fps, rng, 0.6)
        pitch_b = rng.uniform(-0.6, 0.4)
    else:
        raise ValueError(f"unknown non-action {style!r}; valid: {', '.join(NON_ACTIONS)}")
    keys.append((max(t, dur - 0.8) + 0.8 / sp, rest))
    tip = _keyframed(n, fps, keys) + 0.004 * np.stack([_smooth_noise(n, fps, rng, 0.7) for _ in range(3)], 1)
    tip[:, 2] = np.maximum(tip[:, 2], 0.005)
    roll = rng.uniform(-0.3, 1.2) + 0.4 * _smooth_noise(n, fps, rng, 1.2)
    return _Path(tip, yaw_b + yaw_mod, _hold(n, pitch_b) + 0.1 * _smooth_noise(n, fps, rng, 1.0), roll, obj)


_ACTIONS = {"cut": _cut, "stab": _stab, "flip": _flip, "push": _push}


def _hand_frame(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pointing direction d and thumb-side direction t of the right hand, [n, 3] each.

    Palm down, pointing forward (+y): the thumb is on the body's midline side (-x)."""
    d = np.stack([-np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), -np.sin(pitch)], 1)
    up = np.array([0.0, 0.0, 1.0])
    back = up - (d @ up)[:, None] * d  # back of the hand, palm down
    back /= np.linalg.norm(back, axis=1, keepdims=True).clip(1e-6)
    thumb0 = np.cross(back, d)  # for d = +y, back = +z: -x
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    thumb = c * thumb0 + s * back
    return d, thumb


def _arm(shoulder: np.ndarray, wrist: np.ndarray, body: Body3D) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Elbow of a two-link arm; returns (shoulder, elbow, wrist) with the reach and flexion limits."""
    l1, l2 = body.upper_arm, body.forearm
    dmin = math.sqrt(l1 * l1 + l2 * l2 - 2 * l1 * l2 * math.cos(math.radians(30)))  # flexion <= 150 deg
    dmax = math.sqrt(l1 * l1 + l2 * l2 - 2 * l1 * l2 * math.cos(math.radians(165)))  # >= 15 deg
    v = wrist - shoulder
    dist = np.linalg.norm(v, axis=1, keepdims=True).clip(1e-6)
    u = v / dist
    # out of reach: the shoulder comes forward by up to 8 cm, then the wrist stops at the limit
    lunge = np.clip(dist - dmax, 0.0, 0.08)
    shoulder = shoulder + lunge * u
    dist = np.clip(dist - lunge, dmin, dmax)
    wrist = shoulder + dist * u
    a = (l1 * l1 - l2 * l2 + dist**2) / (2 * dist)
    h = np.sqrt(np.clip(l1 * l1 - a**2, 0.0, None))
    pref = np.array([body.swivel, -0.25, -(1.0 - body.swivel)])  # out to the side and down
    perp = pref - (u @ pref)[:, None] * u
    perp /= np.linalg.norm(perp, axis=1, keepdims=True).clip(1e-6)
    return shoulder, shoulder + a * u + h * perp, wrist


def _render(path: _Path, body: Body3D, cam: Camera, fps: float, rng: np.random.Generator) -> np.ndarray:
    n = path.tip.shape[0]
    d, thumb_dir = _hand_frame(path.yaw, path.pitch, path.roll)
    wrist_goal = path.tip - body.hand * d
    sway = 0.01 * np.stack([_smooth_noise(n, fps, rng, 2.0) for _ in range(3)], 1)
    lean = 0.12 * (wrist_goal - wrist_goal.mean(0))  # the body follows the hand a little
    l_sh = np.array([-body.shoulder_w / 2, 0.0, body.shoulder_h]) + sway + 0.3 * lean
    r_sh0 = np.array([body.shoulder_w / 2, 0.0, body.shoulder_h]) + sway + lean
    r_sh, elbow, wrist = _arm(r_sh0, wrist_goal, body)
    tip = wrist + body.hand * d
    k = body.shoulder_w / 0.38
    pinky = wrist + 0.72 * body.hand * d - 0.04 * k * thumb_dir
    thumb = wrist + 0.42 * body.hand * d + 0.045 * k * thumb_dir
    pts = np.stack([l_sh, r_sh, elbow, wrist, pinky, tip, thumb, path.obj], 1)  # [n, 8, 3]
    return cam.project(pts, body)


def synthesize(
    script: Sequence[Segment],
    fps: float = 20.0,
    seed: int = 0,
    styles: Mapping[str, Sequence[str]] | None = None,
    clean: bool = False,
    body: Body3D | None = None,
    camera: Camera | None = None,
) -> SessionData:
    """One session of the 3D operator following `script` (same labels and meta keys as the planar one).

    Without `styles` a segment's style is drawn from all of its action's styles (this generator
    has no earlier dataset to keep)."""
    if not script:
        raise ValueError("script is empty")
    rng = np.random.default_rng(seed)
    style_rng = np.random.default_rng([seed, 11])
    body = body if body is not None else Body3D.random(rng)
    cam = camera if camera is not None else Camera.random(rng)
    sensor = OperatorProfile.random(rng)  # only its jitter and dropout fields are used
    obj = np.array([body.object_x, body.object_y, SPONGE_HALF_H])
    paths: list[_Path] = []
    labels: list[np.ndarray] = []
    used: list[str | None] = []
    for idx, seg in enumerate(script):
        n = max(1, int(round(seg.duration_s * fps)))
        style = resolve_style(seg, styles if styles is not None else STYLES, style_rng)
        used.append(style)
        if seg.action is None:
            p = (
                _non_action(n, fps, body, rng, obj.copy(), style)
                if style
                else _idle(n, fps, body, rng, obj.copy())
            )
        else:
            p = _ACTIONS[seg.action](n, fps, body, rng, obj.copy(), style)
        k = 0
        if idx > 0:
            k = min(int(TRANSITION_S * fps / max(body.speed, 0.5)), n // 3)
            prev = paths[-1]
            w = _smoothstep(np.linspace(0, 1, k + 1)[1:])
            for name in ("tip", "yaw", "pitch", "roll"):
                arr, last = getattr(p, name), getattr(prev, name)[-1]
                if k:
                    arr[:k] = last + (w[:, None] if arr.ndim == 2 else w) * (arr[:k] - last)
        lab = np.full(n, -1 if seg.action is None else ACTION_CLASSES.index(seg.action), dtype=np.int16)
        lab[:k] = -1
        paths.append(p)
        labels.append(lab)
        obj = p.obj[-1].copy()
    path = _Path(
        *(np.concatenate([getattr(p, f) for p in paths]) for f in ("tip", "yaw", "pitch", "roll", "obj"))
    )
    nodes = _render(path, body, cam, fps, rng).astype(np.float32)
    if not clean:
        nodes = _corrupt(nodes, sensor, fps, rng)
    conf = np.where(np.isnan(nodes[..., 0]), 0.0, rng.uniform(0.6, 1.0, nodes.shape[:2])).astype(np.float32)
    meta = {
        "generator": "3d",
        "seed": seed,
        "body": asdict(body),
        "camera": asdict(cam),
        "script": [[s.action, s.duration_s, st] for s, st in zip(script, used, strict=True)],
        "styles": sorted({f"{s.action or 'none'}:{st}" for s, st in zip(script, used, strict=True) if st}),
        "kind": _kind(script),
    }
    return SessionData(nodes=nodes, labels=np.concatenate(labels), fps=fps, confidence=conf, meta=meta)
