"""Preset trajectories, one per action: cut, stab, flip, push.

Each is a list of Cartesian targets of the fork tip, written in the sponge's frame S (origin at
the centre of the sponge's top face, x along its longer horizontal side, z up), so the presets
follow the sponge wherever it lies. `solve_preset` turns them into joint waypoints by IK (seeded
waypoint to waypoint, null-space pulled towards a rest pose near neutral), checks every waypoint by
FK (tip error < 5 mm), and caches the result per sponge pose (5 mm / 5 degree grid).

- cut:  above the sponge, down to its top face, four sawing strokes across it (7 cm, edge first),
        back up.
- stab: above the sponge, plunge to its top face, retract.
- flip: fork tilted 30 degrees below horizontal, blade flat; in front of the sponge's edge at board
        level, slide 2 cm under it, turn the wrist 70 degrees while lifting, back out.
- push: down beside the sponge, push it 10 cm along its short axis (towards the board's centre, so
        repeated pushes keep it on the board), back off, up. When the sponge lies more than 3 cm
        off the centre along its long axis, and further than along its short one, the push goes
        along the long axis instead, back to the centre: each flip shoves the sponge ~2 cm away from the robot, and nothing else brings it
        back (a flip from the far side is out of the arm's reach). A push stops short of leaving
        the sponge within 1 cm of the board's edge.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from .backend import RobotBackend
from .kinematics import NEUTRAL, IKError, SawyerKinematics, matrix_to_quat, rotation_vector
from .sim import FORK_TOOL

ACTIONS = ("cut", "stab", "flip", "push")
FK_TOLERANCE = 0.005  # m, tip error allowed at every waypoint
LINE_STEP = 0.02  # m between samples on straight strokes
ROLL_STEP = math.radians(10)  # between samples of a sweep that turns the fork
POSITION_GRID = 0.005
YAW_GRID = math.radians(5)
SAFE_HEIGHT = 0.08  # m above the sponge's top: every preset starts and ends this high
PUSH_DISTANCE = 0.10  # m a push shoves the sponge along its short axis
LONG_AXIS_SLACK = 0.03  # m off the board's centre along the sponge's long axis before a push corrects it
EDGE_MARGIN = 0.01  # m: a push shoves the sponge's footprint no closer than this to the board's edge


class PresetUnreachable(ValueError):
    """The preset cannot be solved for the sponge where it is (e.g. pushed out of reach)."""


@dataclass(frozen=True)
class SpongeFrame:
    origin: np.ndarray  # centre of the top face, base frame
    yaw: float  # of S's x axis, folded into [-pi/2, pi/2)
    size: tuple[float, float, float]  # extent along S x, y, z
    board_center: tuple[float, float]
    board_size: tuple[float, float]  # along base x, y

    @property
    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_base(self, offset) -> np.ndarray:
        return self.origin + self.rotation @ np.asarray(offset, dtype=float)

    def key(self) -> tuple[int, int, int, int]:
        o = self.origin
        return (
            round(o[0] / POSITION_GRID),
            round(o[1] / POSITION_GRID),
            round(o[2] / POSITION_GRID),
            round(self.yaw / YAW_GRID),
        )


def _fold(yaw: float) -> float:
    return (yaw + math.pi / 2) % math.pi - math.pi / 2


def sponge_frame(sim: RobotBackend) -> SpongeFrame:
    """S from the sponge's current pose: the vertical box axis gives the height, the longer
    horizontal one S's x axis."""
    pos, quat = sim.sponge_pose()
    rot = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
    dims = np.array(sim.scene.sponge_size)
    up = int(np.argmax(np.abs(rot[2])))
    horiz = [k for k in range(3) if k != up]
    horiz.sort(key=lambda k: -dims[k])
    ax = rot[:, horiz[0]]
    yaw = _fold(math.atan2(ax[1], ax[0]))
    top = pos[2] + dims[up] / 2
    return SpongeFrame(
        np.array([pos[0], pos[1], top]),
        yaw,
        (dims[horiz[0]], dims[horiz[1]], dims[up]),
        sim.scene.board_center,
        sim.scene.board_size[:2],
    )


# --------------------------------------------------------------------------- tool orientations


def _down(yaw: float) -> np.ndarray:
    """Fork straight down, blade plane along Rz(yaw) * base y (the hand at neutral has yaw 0)."""
    c, s = math.cos(yaw), math.sin(yaw)
    x = np.array([-s, c, 0.0])
    y = np.array([c, s, 0.0])
    return np.column_stack([x, y, [0.0, 0.0, -1.0]])


def _tilted(frame: SpongeFrame, pitch: float, roll: float) -> np.ndarray:
    """Fork pointing along S x, `pitch` below horizontal, blade flat, then turned `roll` about itself."""
    r = frame.rotation
    sx, sy, up = r[:, 0], r[:, 1], np.array([0.0, 0.0, 1.0])
    z = math.cos(pitch) * sx - math.sin(pitch) * up
    x = sy
    y = np.cross(z, x)
    base = np.column_stack([x, y, z])
    c, s = math.cos(roll), math.sin(roll)
    return base @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Target:
    position: np.ndarray  # tip, base frame
    rotation: np.ndarray  # hand (= fork) rotation, base frame
    speed: float  # factor on the executor's speed ratio for the segment ending here
    label: str
    blend: bool = False  # pass through without stopping


def _line(frame: SpongeFrame, a, b, rot, speed: float, label: str) -> list[Target]:
    """Straight stroke a -> b (S offsets), sampled every LINE_STEP, passing through the samples."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n = max(1, int(math.ceil(np.linalg.norm(b - a) / LINE_STEP)))
    return [
        Target(frame.to_base(a + (b - a) * k / n), rot, speed, label, blend=k < n) for k in range(1, n + 1)
    ]


def _sweep(
    frame: SpongeFrame, a, b, pitch: float, roll_a: float, roll_b: float, speed: float, label: str
) -> list[Target]:
    """A tilted fork's straight move a -> b (S offsets) while its roll turns roll_a -> roll_b,
    sampled every LINE_STEP and ROLL_STEP, passing through the samples: near the board the joint
    path between two far-apart waypoints is not the straight line between them."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n = max(1, int(math.ceil(max(np.linalg.norm(b - a) / LINE_STEP, abs(roll_b - roll_a) / ROLL_STEP))))
    return [
        Target(
            frame.to_base(a + (b - a) * k / n),
            _tilted(frame, pitch, roll_a + (roll_b - roll_a) * k / n),
            speed,
            label,
            blend=k < n,
        )
        for k in range(1, n + 1)
    ]


def _towards_center(frame: SpongeFrame, axis: int) -> tuple[float, float]:
    """(sign, distance): which way along S's `axis` (0: x, 1: y) the board's centre lies from the
    sponge (+1 when level with it), and how far."""
    to_center = np.array([*frame.board_center, 0.0]) - np.array([frame.origin[0], frame.origin[1], 0.0])
    along = float(np.dot(to_center, frame.rotation[:, axis]))
    return (1.0 if along >= 0 else -1.0), abs(along)


def _room(frame: SpongeFrame, direction: np.ndarray) -> float:
    """How far (m) the sponge may be shoved along the horizontal unit `direction` (base frame)
    before its footprint comes within EDGE_MARGIN of one of the board's edges (0 if it is already)."""
    r = frame.rotation
    length, width = frame.size[0], frame.size[1]
    extent = np.abs(r[:2, 0]) * length / 2 + np.abs(r[:2, 1]) * width / 2  # footprint's half size in x, y
    limit = np.asarray(frame.board_size) / 2 - extent - EDGE_MARGIN
    offset = frame.origin[:2] - np.asarray(frame.board_center)
    room = math.inf
    for d, lim, off in zip(direction[:2], limit, offset, strict=True):
        if abs(d) > 1e-9:
            room = min(room, (lim - off * math.copysign(1.0, d)) / abs(d))
    return max(0.0, room)


def _push_axis(frame: SpongeFrame) -> tuple[int, float, float]:
    """(S axis, sign, shove distance) of the next push.

    Normally S y, 10 cm towards the centre. When the sponge lies more than LONG_AXIS_SLACK off the
    centre along S x, and further than along S y, the push goes along S x instead, back to the
    centre line (pushes along S y then alternate with these as before): the flip's wedge
    shoves it ~2 cm along S x, which is folded to point away from the robot, and the flip cannot
    come in from the other side (out of the arm's reach). Without this the demo script walked the
    sponge off the board's far edge within ~15 loops (+1.2 cm/min in a soak).

    Either way the shove stops short of the board's edges (`_room`): on a sponge turned far from
    the board's axes, a 10 cm push along S y also carries it up to 10 cm along base x, where the
    board is only 30 cm long."""
    u, off = _towards_center(frame, 0)
    v, off_short = _towards_center(frame, 1)
    if off > LONG_AXIS_SLACK and off >= off_short:
        axis, distance = 0, min(off, PUSH_DISTANCE)
    else:
        axis, u, distance = 1, v, PUSH_DISTANCE
    return axis, u, min(distance, _room(frame, u * frame.rotation[:, axis]))


def _push(frame: SpongeFrame) -> list[Target]:
    """Down beside the sponge, shove it along an S axis towards the board's centre, back off, up.
    The blade's faces are its pushing surfaces, so the blade lies across the push."""
    axis, u, distance = _push_axis(frame)
    L, W, H = frame.size
    e = np.eye(3)[axis]
    side = (L, W)[axis] / 2
    if axis == 1:
        # Always the same one of the blade's two faces: choosing the hand yaw nearer zero flipped
        # the hand half a turn as the sponge's yaw crossed 0 (its home), and the wrist's turn then
        # made a push from a flip's end pose take longer than the recognizer holds it.
        yaw = frame.yaw + math.pi / 2
    else:
        yaw = frame.yaw
    rot = _down(yaw)
    low = np.array([0.0, 0.0, -H + 0.012])
    start = low - u * (side + 0.05) * e
    end = low + u * (distance - side) * e
    back = low + u * (distance - side - 0.02) * e
    out = [
        Target(frame.to_base(start + [0, 0, SAFE_HEIGHT - low[2]]), rot, 0.8, "above"),
        Target(frame.to_base(start), rot, 0.5, "down"),
    ]
    out += _line(frame, start, end, rot, 0.3, "push")
    out.append(Target(frame.to_base(back), rot, 0.4, "back"))
    out.append(Target(frame.to_base(back + [0, 0, SAFE_HEIGHT - low[2]]), rot, 0.8, "lift"))
    return out


def preset_targets(action: str, frame: SpongeFrame) -> list[Target]:
    L, W, H = frame.size
    if action == "cut":
        rot = _down(frame.yaw)
        z = 0.002
        out = [
            Target(frame.to_base([0, 0, SAFE_HEIGHT]), rot, 0.8, "above"),
            Target(frame.to_base([0, -0.035, z]), rot, 0.5, "touch"),
        ]
        for i in range(4):
            sgn = 1 if i % 2 == 0 else -1
            out.append(Target(frame.to_base([0, sgn * 0.035, z]), rot, 0.6, f"stroke{i + 1}"))
        out.append(Target(frame.to_base([0, 0, SAFE_HEIGHT]), rot, 0.8, "retract"))
        return out
    if action == "stab":
        rot = _down(frame.yaw)
        return [
            Target(frame.to_base([0, 0, SAFE_HEIGHT]), rot, 0.8, "above"),
            Target(frame.to_base([0, 0, -0.002]), rot, 1.2, "plunge"),
            Target(frame.to_base([0, 0, SAFE_HEIGHT]), rot, 0.7, "retract"),
        ]
    if action == "flip":
        pitch = math.radians(30)
        turn = -math.radians(70)
        flat = _tilted(frame, pitch, 0.0)
        board = -H
        approach = [-L / 2 - 0.07, 0, board + 0.06]
        edge = [-L / 2 - 0.025, 0, board + 0.006]
        under = [-L / 2 + 0.02, 0, board + 0.005]
        turned = [-L / 2 + 0.02, 0, board + 0.035]
        # Every move near the board is a sampled sweep: one joint-space quintic from the approach
        # to the edge, or from edge to under, bowed the tip up to 23 mm into the board at some
        # sponge poses (a corner of the board, turned 0.5-1 rad).
        return [
            Target(frame.to_base([-L / 2 - 0.07, 0, SAFE_HEIGHT]), flat, 0.8, "entry"),
            Target(frame.to_base(approach), flat, 0.6, "approach"),
            *_sweep(frame, approach, edge, pitch, 0.0, 0.0, 0.4, "edge"),
            *_sweep(frame, edge, under, pitch, 0.0, 0.0, 0.25, "under"),
            *_sweep(frame, under, turned, pitch, 0.0, turn, 0.5, "turn"),
            *_sweep(frame, turned, approach, pitch, turn, 0.0, 0.6, "retract"),
            Target(frame.to_base([-L / 2 - 0.07, 0, SAFE_HEIGHT]), flat, 0.8, "exit"),
        ]
    if action == "push":
        return _push(frame)
    raise ValueError(f"unknown action {action!r}; actions are {ACTIONS}")


# --------------------------------------------------------------------------- solving and caching


@dataclass(frozen=True)
class Preset:
    """A solved preset: joint waypoints (with per-segment speed factors) and the tip targets."""

    action: str
    joints: list[np.ndarray]
    speeds: list[float]
    blend: list[bool]
    labels: list[str]
    tip_targets: list[np.ndarray]
    frame: SpongeFrame
    fk_errors: list[float]


def solve_targets(
    kin: SawyerKinematics, targets: list[Target], seed=NEUTRAL, rest=NEUTRAL
) -> tuple[list[np.ndarray], list[float]]:
    joints, errors = [], []
    q = np.asarray(seed, dtype=float)
    for t in targets:
        quat = matrix_to_quat(t.rotation)
        try:
            q = kin.ik(t.position, quat, seed=q, rest=rest, tool=FORK_TOOL)
        except IKError as exc:
            raise PresetUnreachable(f"{t.label}: {exc}") from None
        tip = kin.fk_matrix(q, FORK_TOOL)
        err = float(np.linalg.norm(tip[:3, 3] - t.position))
        rot_err = float(np.linalg.norm(rotation_vector(t.rotation @ tip[:3, :3].T)))
        if err > FK_TOLERANCE or rot_err > 0.05:
            raise PresetUnreachable(f"{t.label}: FK check failed ({err * 1000:.1f} mm, {rot_err:.3f} rad)")
        joints.append(q)
        errors.append(err)
    return joints, errors


class PresetLibrary:
    """Solves presets for the sponge's current pose and keeps the last `size` solutions."""

    def __init__(self, kin: SawyerKinematics, size: int = 64, rest=NEUTRAL) -> None:
        self.kin = kin
        self.rest = np.asarray(rest, dtype=float)
        self.size = size
        self._cache: OrderedDict[tuple, Preset] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def get(self, action: str, frame: SpongeFrame) -> Preset:
        key = (action, *frame.key())
        found = self._cache.get(key)
        if found is not None:
            self._cache.move_to_end(key)
            self.hits += 1
            return found
        self.misses += 1
        targets = preset_targets(action, frame)
        joints, errors = solve_targets(self.kin, targets, seed=self.rest, rest=self.rest)
        preset = Preset(
            action,
            joints,
            [t.speed for t in targets],
            [t.blend for t in targets],
            [t.label for t in targets],
            [t.position for t in targets],
            frame,
            errors,
        )
        self._cache[key] = preset
        while len(self._cache) > self.size:
            self._cache.popitem(last=False)
        return preset

    def for_sim(self, action: str, sim: RobotBackend) -> Preset:
        return self.get(action, sponge_frame(sim))
