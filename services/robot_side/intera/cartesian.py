"""Straight-line Cartesian segments of a MotionTrajectory: the joint path and its timing.

A line from the arm's pose to a goal pose (the tip moving straight, the orientation slerped, both
by the same path fraction s in [0, 1]) is sampled on an even grid of s and each sample solved by
continuation from the previous one: a fixed null-space pull towards the waypoint's bias, then
Newton steps with the exact pseudo-inverse. The joint path q(s) is therefore smooth (the general
IK's null-space pull acts per solver iteration, and a varying number of iterations per sample left
kinks that needed 2-3x the acceleration limits to follow at speed). Where that continuation runs
a joint into its limit (go_to_cartesian_pose with no arguments: a 173 degree turn ran j4 into its
limit and the IK flipped the wrist, 78 mm off the line), the redundancy is planned over the whole
line: the goal configuration first, the turn the way the joints can go there, the samples pulled
towards the joint interpolation to it; a line neither way can follow is refused (line_path).
A waypoint given as joint angles (their pose as its pose) is planned that way first, and its line
ends on those angles (the pull's lag left the 173 degree turn 0.04 rad from them).

The path is then timed time-optimally (a forward-backward pass on x = ds/dt^2 over the grid, as
in TOPP): at every sample, ds/dt is as high as max_linear_speed / max_rotational_speed, each
joint's velocity limit x max_joint_speed_ratio and the reachable deceleration allow, and ds/dt^2
as high as max_linear_accel / max_rotational_accel and each joint's acceleration limit allow.
Between samples each joint follows the quintic through the samples' positions, velocities and
accelerations; if any sampled peak of those quintics exceeds a joint limit, the whole line is
slowed uniformly by the factor that brings it back within the limit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import interp
from ..kinematics import IKError, matrix_to_quat, quat_to_matrix, rotation_vector
from .errors import UnreachablePoseError

LINE_STEP = 0.005  # m of travel between samples
LINE_ANGLE_STEP = 0.01  # rad of re-orientation between samples
MIN_INTERVALS = 16  # a short line still gets this many samples (the speed ramps need them)
JOINT_MARGIN = 0.97  # the timing aims at this share of each joint limit (the quintics' peaks
# between samples land a little above the samples' own)
NULLSPACE_PULL = 1.0  # null-space pull towards the bias per unit of s (e^-1 of the way over a line)
MAX_SAMPLE_STEP = 0.2  # rad: a continuation step larger than this is solved by the general IK,
# and a general IK step larger than this is a jump off the line (a wrist flip)
LONG_WAY_MIN_TURN = math.radians(150)  # a line may turn the other way round only past this (the
# long way is then at most 1.4x the short one)
TRACK_PULL = 16.0  # per unit of s: the planned line's pull towards the start-goal joint
# interpolation (measured without the reference's lead: 4 let the 173 degree turn drift to another
# goal configuration, j4 -2.5 rad; 40 followed a kink of the self-motion at 70 % of the line)
ENDS_ON_GOAL = 2.0  # a known goal configuration: the pull per sample is at least this over the
# samples left, so the lag shrinks as (1 - s)^2 to none at the last sample (the switch from
# TRACK_PULL rounded over half its gain: unrounded, its kink made the 173 degree turn 4 % slower)
GOAL_POSE_TOL = (1e-5, 1e-4)  # m, rad: the waypoint's joint angles are its goal configuration
# where their pose is this close to the goal pose
GOAL_SNAP = 1e-3  # rad: the continued last sample is replaced by the goal configuration within this


@dataclass
class LinePiece:
    """A timed straight line: joint sample q[k] is reached times[k] s after the start, with joint
    velocity qd[k] and acceleration qdd[k]; row 0 is the start, the last row the goal."""

    q: np.ndarray  # (n + 1, 7) joint samples, q[0] the start
    times: np.ndarray  # (n + 1,) seconds from the line's start
    qd: np.ndarray
    qdd: np.ndarray
    slowed: float  # the uniform factor the quintic check applied (1.0: none needed)

    @property
    def durations(self) -> list[float]:
        return [float(d) for d in np.diff(self.times)]

    def segments(self, t0: float, labels: list[str]) -> list[interp.Segment]:
        out = []
        for k in range(1, len(self.q)):
            T = float(self.times[k] - self.times[k - 1])
            c = interp.quintic(
                self.q[k - 1], self.qd[k - 1], self.qdd[k - 1], self.q[k], self.qd[k], self.qdd[k], T
            )
            out.append(interp.Segment(c, t0 + float(self.times[k - 1]), T, labels[k - 1]))
        return out


def _path_limits(dist: float, angle: float, options) -> tuple[float, float]:
    """The fastest ds/dt and d2s/dt2 along a line (s from 0 to 1) that max_linear / max_rotational
    speed and accel allow: a line `dist` m long turning `angle` rad."""
    v = min(
        options.max_linear_speed / dist if dist > 1e-9 else math.inf,
        options.max_rotational_speed / angle if angle > 1e-9 else math.inf,
    )
    a = min(
        options.max_linear_accel / dist if dist > 1e-9 else math.inf,
        options.max_rotational_accel / angle if angle > 1e-9 else math.inf,
    )
    return v, a


def cartesian_bound(dist: float, angle: float, options) -> tuple[float, float]:
    """(shortest duration s, peak tip speed m/s) of a line the Cartesian limits alone allow: the
    trapezoid (or triangle, on a short line) of ds/dt within max_linear / max_rotational speed and
    accel. The joint limits can only make a line slower than this."""
    if dist < 1e-9 and angle < 1e-9:
        return 0.0, 0.0
    v, a = _path_limits(dist, angle, options)
    v = min(v, math.sqrt(a))  # a triangle when the line is too short to reach v
    return 1.0 / v + v / a, v * dist


def line_geometry(
    kin, q_start, position, orientation, tool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(start position, start quaternion, goal position, goal quaternion, distance m, turn rad)."""
    start = kin.fk_matrix(q_start, tool)
    p0 = start[:3, 3].copy()
    qa = matrix_to_quat(start[:3, :3])
    qb = qa if orientation is None else np.asarray(orientation, dtype=float) / np.linalg.norm(orientation)
    p1 = np.asarray(position, dtype=float)
    dist = float(np.linalg.norm(p1 - p0))
    angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(qa, qb)))))
    return p0, qa, p1, qb, dist, angle


def line_path(
    kin,
    q_start,
    position,
    orientation,
    tool,
    rest,
    solve: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    goal=None,
) -> tuple[np.ndarray, float, float]:
    """Joint samples (n + 1, 7) of the straight line from q_start's pose to the goal on an even
    grid of s, the line's length and the turn the hand makes along it. `solve(p, quat, seed)` is
    the general IK (it raises when a pose is unreachable). `goal`: the waypoint's joint angles,
    the line's goal configuration where their pose is the goal pose (a Cartesian waypoint given
    as joint angles: go_to_cartesian_pose with no arguments).

    First the samples are continued from the start with a weak pull towards `rest` (the lines
    this has always solved keep their joint paths and timings). Where that meets a joint limit (a
    173 degree turn ran j4 into its limit, and the IK's next solution was on the other wrist
    branch: a jump of the hand off the line), the redundancy is planned over the whole line
    instead: the joint configuration at the goal is solved first, the hand turns the way the
    joints can go there (the other way round for a turn past LONG_WAY_MIN_TURN, where the short way
    is not homotopic to any joint path to that goal), and each sample is pulled firmly towards the
    joint-space interpolation from the start to the goal configuration. If that fails too, the line
    is refused before anything moves, naming the joint and the limit.

    A known goal configuration is planned that way first (the weak continuation ends wherever
    its pull has drawn the redundancy, not in the given angles), its pull growing over the last
    part of the line so the last sample is the given angles (ENDS_ON_GOAL); the weak
    continuation is then the fallback.
    """
    p0, qa, p1, qb, dist, angle = line_geometry(kin, q_start, position, orientation, tool)
    rest = np.asarray(rest, dtype=float)
    q0 = np.asarray(q_start, dtype=float).copy()
    known = _goal_configuration(kin, goal, p1, qb, tool)

    def weak() -> tuple[np.ndarray, str | None]:
        # continued from the start with the weak pull towards `rest`: the lines this always solved
        return _continued(kin, q0, p0, p1, qa, qb, dist, angle, tool, solve, lambda s: rest, NULLSPACE_PULL)

    trouble = None
    if known is None:
        path, trouble = weak()
        if trouble is None:
            return path, dist, angle
    q_goal = known if known is not None else solve(p1, qb, rest)
    long_way = angle >= LONG_WAY_MIN_TURN and _joints_turn_long_way(kin, q0, q_goal, tool)
    turn = 2.0 * math.pi - angle if long_way else angle

    def reference(s: float) -> np.ndarray:
        # the pull lags a ramp by 1 / TRACK_PULL of s: leading it by as much cancels the lag (the
        # 173 degree turn ends 0.04 rad from the goal configuration, 0.10 without the lead)
        return q0 + min(1.0, s + 1.0 / TRACK_PULL) * (q_goal - q0)

    path, planned_trouble = _continued(
        kin, q0, p0, p1, qa, qb, dist, turn, tool, solve, reference, TRACK_PULL, long_way, known
    )
    if planned_trouble is None:
        return path, dist, turn
    if known is not None:
        path, trouble = weak()
        if trouble is None:
            return path, dist, angle
    raise LineOutOfReachError(
        f"the straight line to {np.round(p1, 4).tolist()} cannot be followed within the joint "
        f"limits: {trouble} (planned over the whole line, turning the "
        f"{'long' if long_way else 'short'} way round: {planned_trouble}); move in joint space or "
        "through an intermediate pose"
    )


def _goal_configuration(kin, goal, p1, qb, tool) -> np.ndarray | None:
    """`goal` where it is a configuration within the joint limits whose pose is the line's goal
    pose (to GOAL_POSE_TOL), else None."""
    if goal is None:
        return None
    goal = np.asarray(goal, dtype=float)
    if goal.shape != (7,) or not np.all(np.isfinite(goal)) or not kin.within_limits(goal):
        return None
    tip = kin.fk_matrix(goal, tool)
    off = np.linalg.norm(p1 - tip[:3, 3])
    turn = np.linalg.norm(rotation_vector(quat_to_matrix(qb) @ tip[:3, :3].T))
    if off > GOAL_POSE_TOL[0] or turn > GOAL_POSE_TOL[1]:
        return None
    return goal.copy()


class LineOutOfReachError(UnreachablePoseError):
    """A straight line whose every joint path leaves the joint limits (or jumps off the line)."""


def _continued(
    kin, q0, p0, p1, qa, qb, dist, turn, tool, solve, reference, pull, long_way: bool = False, goal=None
) -> tuple[np.ndarray, str | None]:
    """The line's samples continued from q0 with a null-space pull of `pull` per unit of s towards
    reference(s), and None; or the samples so far and what stopped them (which joint passes which
    limit where, or the jump the general IK made). With a `goal` configuration (reference(1)) the
    pull grows over the last part of the line to remove the rest of its lag by the last sample
    (ENDS_ON_GOAL), and the last sample is `goal` itself."""
    n = max(MIN_INTERVALS, math.ceil(dist / LINE_STEP), math.ceil(turn / LINE_ANGLE_STEP))
    qs = [q0]
    for k in range(1, n + 1):
        s = k / n
        p, quat = p0 + s * (p1 - p0), _slerp(qa, qb, s, long_way)
        gain = pull / n
        if goal is not None:  # the lag then shrinks as (1 - s)^ENDS_ON_GOAL, to none at s = 1
            gain = min(1.0, _smooth_max(gain, ENDS_ON_GOAL / (n - k + 1), 0.5 * gain))
        q, why = _follow(kin, qs[-1], p, quat_to_matrix(quat), tool, reference(s), gain)
        if q is None:
            try:
                q = solve(p, quat, qs[-1])
            except (UnreachablePoseError, IKError):
                return np.array(
                    qs
                ), f"{why} at {100 * s:.0f} % of the line, with no solution within the limits"
            jump = float(np.max(np.abs(q - qs[-1])))
            if jump > MAX_SAMPLE_STEP:
                j = int(np.argmax(np.abs(q - qs[-1])))
                return np.array(qs), (
                    f"{why} at {100 * s:.0f} % of the line, where the nearest solution within the "
                    f"limits is {jump:.2f} rad away ({kin.joint_names[j]}): a jump off the line"
                )
        qs.append(q)
    if goal is not None:
        miss = float(np.max(np.abs(qs[-1] - goal)))
        if miss > GOAL_SNAP:
            return np.array(qs), f"the line ends {miss:.3f} rad from the given joint angles"
        qs[-1] = np.asarray(goal, dtype=float).copy()
    return np.array(qs), None


def _smooth_max(a: float, b: float, h: float) -> float:
    """max(a, b) with its kink rounded over |a - b| < h (continuous slope)."""
    if abs(a - b) >= h:
        return max(a, b)
    return 0.5 * (a + b) + (a - b) ** 2 / (4 * h) + h / 4


def _joints_turn_long_way(kin, q_start, q_goal, tool) -> bool:
    """Whether joint paths from q_start to q_goal turn the hand the long way round.

    Every joint path between two configurations turns the hand in the same homotopy class (the
    joint box is simply connected): followed as a continuous unit quaternion, the hand's
    orientation along the joint-space interpolation ends at +-(the goal's quaternion), and a minus
    against the short way means the long way. A line that turns the other way cannot end in q_goal.
    """
    steps = max(8, math.ceil(float(np.max(np.abs(q_goal - q_start))) / 0.02))
    first = prev = matrix_to_quat(kin.fk_matrix(q_start, tool)[:3, :3])
    for k in range(1, steps + 1):
        quat = matrix_to_quat(kin.fk_matrix(q_start + (k / steps) * (q_goal - q_start), tool)[:3, :3])
        prev = quat if np.dot(quat, prev) >= 0 else -quat
    goal = matrix_to_quat(kin.fk_matrix(q_goal, tool)[:3, :3])
    short_end = goal if np.dot(first, goal) >= 0 else -goal
    return bool(np.dot(prev, short_end) < 0)


def _follow(kin, q_prev, p, rot, tool, rest, pull) -> tuple[np.ndarray | None, str]:
    """The sample at pose (p, rot) continued from q_prev, or None and why where Newton does not
    converge within the joint limits (or jumps)."""
    jac, _ = kin.jacobian(q_prev, tool)
    j_pinv = np.linalg.pinv(jac, rcond=1e-4)
    q = q_prev + (np.eye(7) - j_pinv @ jac) @ (pull * (rest - q_prev))
    for _ in range(30):
        jac, tip = kin.jacobian(q, tool)
        e = np.concatenate([p - tip[:3, 3], rotation_vector(rot @ tip[:3, :3].T)])
        if np.linalg.norm(e[:3]) < 1e-7 and np.linalg.norm(e[3:]) < 1e-6:
            if not kin.within_limits(q):
                over = np.maximum(kin.lower - q, q - kin.upper)
                j = int(np.argmax(over))
                side, limit = ("upper", kin.upper[j]) if q[j] > kin.upper[j] else ("lower", kin.lower[j])
                return None, f"{kin.joint_names[j]} would pass its {side} limit {limit:.4f} rad"
            if np.max(np.abs(q - q_prev)) > MAX_SAMPLE_STEP:
                return None, "the continued solution jumps"
            return q, ""
        q = q + np.linalg.pinv(jac, rcond=1e-4) @ e
    return None, "the continuation does not converge"


def time_line(
    q: np.ndarray,
    dist: float,
    angle: float,
    options,
    v_max: np.ndarray,
    a_max: np.ndarray,
) -> LinePiece:
    """Time-optimal timing of the joint samples `q` (even in s) within the options' Cartesian
    limits and the joint limits `v_max` / `a_max`, from rest to rest."""
    n = len(q) - 1
    h = 1.0 / n
    s = np.linspace(0.0, 1.0, n + 1)
    dq = np.gradient(q, s, axis=0, edge_order=2)
    ddq = np.gradient(dq, s, axis=0, edge_order=2)
    v_cart, a_cart = _path_limits(dist, angle, options)
    vm = JOINT_MARGIN * np.asarray(v_max, dtype=float)
    am = JOINT_MARGIN * np.asarray(a_max, dtype=float)

    def u_range(i: int, x: float) -> tuple[float, float]:
        """The ds/dt^2 interval the limits allow at sample i moving at ds/dt = sqrt(x)."""
        lo, hi = -a_cart, a_cart
        d, dd = dq[i], ddq[i]
        moving = np.abs(d) > 1e-9
        if np.any(moving):
            b1 = (-am[moving] - dd[moving] * x) / d[moving]
            b2 = (am[moving] - dd[moving] * x) / d[moving]
            lo = max(lo, float(np.max(np.minimum(b1, b2))))
            hi = min(hi, float(np.min(np.maximum(b1, b2))))
        if np.any(~moving) and np.any(np.abs(dd[~moving]) * x > am[~moving]):
            return 1.0, -1.0  # a joint at rest on the path's curve: too fast for its acceleration
        return lo, hi

    # velocity caps: the Cartesian speeds and each joint's velocity limit
    with np.errstate(divide="ignore"):
        joint_cap = np.min(np.where(np.abs(dq) > 1e-12, (vm / np.abs(dq)) ** 2, math.inf), axis=1)
    x_cap = np.minimum(joint_cap, v_cart**2)

    def largest(i: int, ok: Callable[[float], bool]) -> float:
        if ok(x_cap[i]):
            return float(x_cap[i])
        lo, hi = 0.0, float(min(x_cap[i], 1e6))
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo

    # backward: the largest x at each sample from which the rest of the line can still stop
    reach = np.zeros(n + 1)
    for i in range(n - 1, 0, -1):
        nxt = reach[i + 1]

        def can_stop(x: float, i: int = i, nxt: float = nxt) -> bool:
            lo, hi = u_range(i, x)
            return max(lo, -x / (2 * h)) <= min(hi, (nxt - x) / (2 * h)) + 1e-12

        reach[i] = largest(i, can_stop)
    # forward: as fast as the limits allow, staying where the line can still stop
    x = np.zeros(n + 1)
    for i in range(n):
        lo, hi = u_range(i, x[i])
        u = min(hi, (reach[i + 1] - x[i]) / (2 * h))
        u = max(u, -x[i] / (2 * h))
        x[i + 1] = min(max(0.0, x[i] + 2 * h * u), reach[i + 1])
    x[n] = 0.0
    sd = np.sqrt(np.maximum(x, 0.0))
    dt = 2 * h / np.maximum(sd[:-1] + sd[1:], 1e-12)
    times = np.concatenate([[0.0], np.cumsum(dt)])
    u_int = np.diff(x) / (2 * h)  # ds/dt^2 on each interval (constant: x is linear in s there)
    u_node = np.empty(n + 1)
    u_node[1:-1] = 0.5 * (u_int[:-1] + u_int[1:])
    u_node[0], u_node[-1] = u_int[0], u_int[-1]
    qd = dq * sd[:, None]
    qdd = dq * u_node[:, None] + ddq * x[:, None]
    qd[0] = qd[-1] = 0.0
    piece = LinePiece(np.asarray(q, dtype=float), times, qd, qdd, 1.0)
    # the quintics between samples peak a little above the samples: slow the whole line
    # uniformly where they break a limit (times x f, velocities / f, accelerations / f^2)
    f = _overshoot(piece, np.asarray(v_max, dtype=float), np.asarray(a_max, dtype=float))
    if f > 1.0:
        f *= 1.0001
        piece = LinePiece(piece.q, times * f, qd / f, qdd / f**2, f)
    return piece


def _overshoot(piece: LinePiece, v_max: np.ndarray, a_max: np.ndarray) -> float:
    worst = 1.0
    for seg in piece.segments(0.0, [""] * (len(piece.q) - 1)):
        pv, pa, _, _ = interp._peaks(seg.coeffs, seg.duration)
        worst = max(worst, float(np.max(pv / v_max)), math.sqrt(float(np.max(pa / a_max))))
    return worst


def _slerp(q0, q1, s: float, long_way: bool = False) -> np.ndarray:
    """The orientation at fraction s of the constant-axis turn from q0 to q1 (the short way, or the
    long way round about the same axis)."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    d = float(np.dot(q0, q1))
    if (d < 0) != long_way:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (math.sin((1 - s) * th) * q0 + math.sin(s * th) * q1) / math.sin(th)
