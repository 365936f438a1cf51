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
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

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
    """One part of a script: an action name (or None for idle) held for `duration_s` seconds."""

    action: str | None
    duration_s: float

    def __post_init__(self) -> None:
        if self.action is not None and self.action not in ACTION_CLASSES:
            raise ValueError(f"unknown action {self.action!r}; expected one of {ACTION_CLASSES} or None")
        if self.duration_s <= 0:
            raise ValueError(f"segment duration must be positive, got {self.duration_s}")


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


def _phase(n: int, fps: float, freq: float, prof: OperatorProfile, rng: np.random.Generator) -> np.ndarray:
    """Cycle count over time for a tempo `freq` (Hz) with the operator's speed and rhythm noise."""
    inst = freq * prof.speed * (1.0 + prof.rhythm * _smooth_noise(n, fps, rng, 0.8))
    return rng.uniform(0, 1) + np.cumsum(np.clip(inst, 0.05 * freq, None)) / fps


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _cut(n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.75, 1.4), prof, rng)
    amp = 0.11 * prof.amplitude * rng.uniform(0.8, 1.2)
    hover = rng.uniform(0.04, 0.08)
    x = amp * np.sin(2 * np.pi * ph)
    y = -hover + 0.015 * np.sin(4 * np.pi * ph) + 0.01 * _smooth_noise(n, fps, rng, 0.5)
    tip = obj0 + np.stack([x, y], 1)
    theta = np.full(n, np.pi / 2 + rng.uniform(0.2, 0.5)) + 0.08 * np.sin(2 * np.pi * ph)
    roll = np.full(n, rng.uniform(0.1, 0.4))
    return _Motion(tip, theta, roll, np.repeat(obj0[None], n, 0))


def _stab(n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.8, 1.25), prof, rng)
    frac = ph % 1.0
    height = 0.28 * prof.amplitude * rng.uniform(0.8, 1.2)
    rise = _smoothstep(frac / 0.6)
    plunge = 1.0 - _smoothstep((frac - 0.72) / 0.12)
    h = np.where(frac < 0.6, rise, np.where(frac < 0.72, 1.0, plunge)) * height
    x = 0.02 * _smooth_noise(n, fps, rng, 1.0)
    tip = obj0 + np.stack([x, -h - 0.01], 1)
    theta = np.full(n, np.pi / 2 + rng.uniform(-0.1, 0.2))
    roll = np.full(n, rng.uniform(0.1, 0.4))
    return _Motion(tip, theta, roll, np.repeat(obj0[None], n, 0))


def _flip(n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.33, 0.48), prof, rng)
    lift = 0.12 * prof.amplitude * rng.uniform(0.8, 1.2)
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
        side = o + np.array([-0.16, -0.02])
        under = o + np.array([0.0, 0.035])
        if p < 0.25:  # slide under
            w = _smoothstep(np.array(p / 0.25))
            tip[i], roll[i], obj[i] = side + w * (under - side), 0.2, o
        elif p < 0.6:  # lift and turn the wrist over
            q = (p - 0.25) / 0.35
            up = lift * np.sin(np.pi * q)
            obj[i] = o + np.array([land_dx * q, -up])
            tip[i], roll[i] = obj[i] + np.array([0.0, 0.035]), 0.2 + (np.pi - 0.2) * _smoothstep(np.array(q))
        else:  # turn back and withdraw to the side
            q = (p - 0.6) / 0.4
            w = _smoothstep(np.array(q))
            oo = o + np.array([land_dx, 0.0])
            tip[i], roll[i], obj[i] = (
                (oo + np.array([0.0, 0.035])) * (1 - w) + side * w,
                np.pi - (np.pi - 0.2) * w,
                oo,
            )
        theta[i] = np.pi / 2 + 0.6 - 0.4 * np.sin(roll[i])
    return _Motion(tip, theta, roll, obj)


def _push(n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray) -> _Motion:
    ph = _phase(n, fps, rng.uniform(0.3, 0.42), prof, rng)
    dist = 0.35 * prof.amplitude * rng.uniform(0.8, 1.2)
    half_w = 0.07  # fingertip to sponge centre while pushing
    tip, theta, roll, obj = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros((n, 2))
    o = obj0.astype(float).copy()
    # Alternate the push direction so the sponge stays on the table over a long take.
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    cycle_prev = int(ph[0])
    start = o.copy()
    came_from = start - direction * np.array([half_w + 0.12, 0.0]) + np.array([0.0, -0.08])
    for i in range(n):
        cyc, p = int(ph[i]), ph[i] % 1.0
        if cyc != cycle_prev:  # the hand goes round to the other side from wherever it is
            direction, start, cycle_prev, came_from = -direction, o.copy(), cyc, tip[i - 1].copy()
        contact = start - direction * np.array([half_w, 0.0]) + np.array([0.0, -0.01])
        retreat = start - direction * np.array([half_w + 0.12, 0.0]) + np.array([0.0, -0.08])
        if p < 0.2:  # come to the side of the sponge (lifting the hand over it when changing sides)
            w = _smoothstep(np.array(p / 0.2))
            arc = np.array([0.0, -0.10 * np.sin(np.pi * w)]) if cyc != int(ph[0]) else 0.0
            tip[i], o = came_from + w * (contact - came_from) + arc, start.copy()
        elif p < 0.65:  # push: sponge and hand travel together
            w = _smoothstep(np.array((p - 0.2) / 0.45))
            tip[i] = contact + direction * np.array([dist * w, 0.0])
            # the sponge rides level with the hand's contact point (0.01 above it) either way:
            # `direction * [half_w, 0.01]` lifted it 0.02 on every leftward stroke, and a long
            # scripted take carried the lift on until the object left the training distribution
            o = tip[i] + np.array([direction * half_w, 0.01])
        else:  # hand comes back, sponge stays
            w = _smoothstep(np.array((p - 0.65) / 0.35))
            end = contact + direction * np.array([dist, 0.0])
            tip[i] = end + w * (retreat - end)
        obj[i] = o
        theta[i] = np.pi / 2 + (0.9 if direction > 0 else -0.3)
        roll[i] = 0.3
    return _Motion(tip, theta, roll, obj)


def _idle(n: int, fps: float, prof: OperatorProfile, rng: np.random.Generator, obj0: np.ndarray) -> _Motion:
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
) -> SessionData:
    """Generate one session following `script`; labels are the action index, -1 on idle and transitions.

    `operator` defaults to a random profile drawn from `seed`; `clean=True` skips jitter and dropouts.
    A one-segment script is a single-action clip (the paper's 7.5 s takes): no transition, every frame
    labelled with the action.
    """
    if not script:
        raise ValueError("script is empty")
    rng = np.random.default_rng(seed)
    prof = operator if operator is not None else OperatorProfile.random(rng)
    obj = OBJECT_HOME + np.array([prof.object_dx, prof.object_dy])
    motions: list[_Motion] = []
    labels: list[np.ndarray] = []
    for idx, seg in enumerate(script):
        n = max(1, int(round(seg.duration_s * fps)))
        m = _GENERATORS[seg.action](n, fps, prof, rng, obj.copy())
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
        "generator": "services.operator_side.synthetic",
        "seed": seed,
        "operator": asdict(prof),
        "script": [[s.action, s.duration_s] for s in script],
        "kind": _kind(script),
    }
    return SessionData(nodes=nodes, labels=np.concatenate(labels), fps=fps, confidence=conf, meta=meta)


def _kind(script: Sequence[Segment]) -> str:
    if len(script) == 1:
        return script[0].action or "idle"
    return "script"


def random_script(rng: np.random.Generator, n_actions: int | None = None) -> list[Segment]:
    """Idle, then 3-5 actions with idle stretches between and after (for FSM and end-to-end tests)."""
    n_actions = n_actions or int(rng.integers(3, 6))
    script = [Segment(None, float(rng.uniform(2.0, 3.5)))]
    for _ in range(n_actions):
        script.append(Segment(str(rng.choice(ACTION_CLASSES)), float(rng.uniform(4.0, 7.0))))
        script.append(Segment(None, float(rng.uniform(2.0, 4.0))))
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
) -> list[Path]:
    """Write `sessions` single-action clips (classes balanced), idle clips and scripted sessions."""
    from tqdm import tqdm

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
        jobs.append((f"script_{i:04d}", random_script(script_rng)))
    paths: list[Path] = []
    try:  # the bar is closed on Ctrl-C too, so the line below starts on a line of its own
        with tqdm(jobs, desc="synth", unit="session", disable=not progress) as bar:
            for k, (name, script) in enumerate(bar):
                state = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
                data = synthesize(script, fps=fps, seed=state)
                paths.append(save_session(out / f"{name}.npz", data))  # whole file or none
    except KeyboardInterrupt:
        log.warning("interrupted: %d of %d sessions written to %s", len(paths), len(jobs), out)
        raise
    log.info("wrote %d sessions to %s", len(paths), out)
    return paths


def nominal_operator(**changes: float) -> OperatorProfile:
    """The default profile with some fields changed (tests, docs plots)."""
    return replace(OperatorProfile(), **changes)
