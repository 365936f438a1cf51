"""Joint-space interpolation: minimum-jerk (quintic) segments timed to velocity and acceleration limits.

A path is a start state and a list of joint waypoints; every segment is one quintic per joint,
all joints arriving together, and the arm passes each waypoint at rest (Intera's corner_distance 0).
A segment's duration is the shortest one that keeps every joint within `v_max` (the URDF limit times
the speed ratio) and `a_max`: for a rest-to-rest quintic over distance d the peaks are
1.875 d / T and 5.7735 d / T^2, so T = max_j(1.875 |d_j| / v_j, sqrt(5.7735 |d_j| / a_j)).
The first segment may start moving (a re-plan from the current setpoint after a preemption); its
boundary velocity is kept, and its duration found by checking sampled peaks and stretching it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MINJERK_VEL = 1.875  # peak |velocity| of a rest-to-rest quintic, in units of d / T
MINJERK_ACC = 5.773502691896258  # peak |acceleration|, in units of d / T^2 (10 / sqrt(3))
_CHECK = np.linspace(0.0, 1.0, 41)


def quintic(p0, v0, a0, p1, v1, a1, T: float) -> np.ndarray:
    """Coefficients c[j, k] of p_j(t) = sum_k c[j, k] t^k, t in [0, T], per joint."""
    p0 = np.asarray(p0, dtype=float)
    v0, a0, p1, v1, a1 = (np.broadcast_to(np.asarray(x, dtype=float), p0.shape) for x in (v0, a0, p1, v1, a1))
    if T <= 0:
        c = np.zeros((p0.size, 6))
        c[:, 0] = p1
        return c
    d = p1 - p0
    c3 = (20 * d - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * d + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * d - 6 * (v1 + v0) * T - (a0 - a1) * T**2) / (2 * T**5)
    return np.stack([p0, v0, a0 / 2, c3, c4, c5], axis=1)


def _eval(c: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    tp = np.array([1.0, t, t * t, t**3, t**4, t**5])
    tv = np.array([0.0, 1.0, 2 * t, 3 * t * t, 4 * t**3, 5 * t**4])
    return c @ tp, c @ tv


def _peaks(c: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Max |velocity|, max |acceleration|, min and max position per joint, sampled over [0, T]."""
    t = _CHECK * T
    pos = c @ np.vstack([t**k for k in range(6)])
    vel = c[:, 1:] @ np.vstack([(k + 1) * t**k for k in range(5)])
    acc = c[:, 2:] @ np.vstack([(k + 1) * (k + 2) * t**k for k in range(4)])
    return np.abs(vel).max(axis=1), np.abs(acc).max(axis=1), pos.min(axis=1), pos.max(axis=1)


def rest_duration(d, v_max, a_max) -> float:
    d = np.abs(np.asarray(d, dtype=float))
    return float(max(np.max(MINJERK_VEL * d / v_max), np.max(np.sqrt(MINJERK_ACC * d / a_max)), 0.0))


@dataclass
class Segment:
    coeffs: np.ndarray
    t0: float
    duration: float
    label: str = ""


@dataclass
class JointTrajectory:
    """A timed joint path: `sample(t)` gives the (position, velocity) setpoint at t seconds."""

    segments: list[Segment]
    end: np.ndarray
    labels: list[str] = field(default_factory=list)
    lead: int = 0  # segments before the first waypoint's (a stop from a moving start)

    @property
    def duration(self) -> float:
        return self.segments[-1].t0 + self.segments[-1].duration if self.segments else 0.0

    @property
    def waypoint_times(self) -> list[float]:
        return [s.t0 + s.duration for s in self.segments[self.lead :]]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.segments or t >= self.duration:
            return self.end.copy(), np.zeros_like(self.end)
        t = max(t, 0.0)
        lo, hi = 0, len(self.segments) - 1
        while lo < hi:  # last segment starting at or before t
            mid = (lo + hi + 1) // 2
            if self.segments[mid].t0 <= t:
                lo = mid
            else:
                hi = mid - 1
        seg = self.segments[lo]
        return _eval(seg.coeffs, min(t - seg.t0, seg.duration))

    def segment_index(self, t: float) -> int:
        """Index of the waypoint being approached at time t (the number of waypoints once done)."""
        for i, s in enumerate(self.segments):
            if t < s.t0 + s.duration:
                return max(0, i - self.lead)
        return len(self.segments) - self.lead

    def peaks(self) -> tuple[np.ndarray, np.ndarray]:
        """Max |velocity| and |acceleration| per joint over the whole trajectory (sampled)."""
        v = np.zeros(self.end.size)
        a = np.zeros(self.end.size)
        for s in self.segments:
            pv, pa, _, _ = _peaks(s.coeffs, s.duration)
            v, a = np.maximum(v, pv), np.maximum(a, pa)
        return v, a


def hold_trajectory(q) -> JointTrajectory:
    return JointTrajectory([], np.asarray(q, dtype=float).copy())


def _fit_segment(
    q0, v0, q1, v_max, a_max, lower, upper, min_T: float = 0.0
) -> tuple[np.ndarray, float] | None:
    """Quintic from (q0, v0, 0) to (q1, 0, 0) within limits, with the shortest duration found
    (at least `min_T`); None when a moving start cannot be fitted (a longer segment only swings
    further out)."""
    T = max(rest_duration(np.asarray(q1) - q0, v_max, a_max), min_T)
    moving = np.any(np.abs(v0) > 1e-9)
    if not moving:
        T = max(T, 1e-3) if np.any(np.abs(np.asarray(q1) - q0) > 1e-12) else 0.0
        return quintic(q0, v0, 0, q1, 0, 0, T), T
    T = max(T, 0.05, float(np.max(np.abs(v0) / a_max)))
    for _ in range(80):
        c = quintic(q0, v0, 0, q1, 0, 0, T)
        pv, pa, pmin, pmax = _peaks(c, T)
        if np.all(pv <= v_max * 1.0001) and np.all(pa <= a_max * 1.0001):
            if lower is None or (np.all(pmin >= lower - 1e-6) and np.all(pmax <= upper + 1e-6)):
                return c, T
        T *= 1.08
    return None


def plan(
    q_start,
    waypoints,
    v_max,
    a_max,
    *,
    v_start=None,
    labels=None,
    blend=None,
    lower=None,
    upper=None,
    min_durations=None,
    tight_blends: bool = False,
) -> JointTrajectory:
    """Quintic path q_start -> waypoints[0] -> ... within v_max / a_max (per segment or shared).

    `min_durations[i]`, if given, is the shortest time segment i may take (a Cartesian speed limit).
    `tight_blends`: a blended segment starts from its cruise time (distance / v_max, or its
    min_duration) instead of 0.7 x the rest-to-rest time, and is stretched only where a limit is
    broken: for densely sampled paths already timed by a speed profile (a Cartesian line), whose
    sub-millimetre steps the rest-to-rest acceleration term made 2-3x too slow.

    The arm stops at every waypoint except those with blend[i] True, which it passes at the
    velocity the JTAS minjerk rule gives: the mean of the two adjacent segment slopes where they
    have the same sign, else 0. The last waypoint is always reached at rest.
    """
    q0 = np.asarray(q_start, dtype=float).copy()
    v0 = np.zeros_like(q0) if v_start is None else np.asarray(v_start, dtype=float).copy()
    wps = [np.asarray(w, dtype=float) for w in waypoints]
    n = len(wps)
    vms = [np.asarray(v, dtype=float) for v in (v_max if isinstance(v_max, list) else [v_max] * n)]
    ams = [np.asarray(a, dtype=float) for a in (a_max if isinstance(a_max, list) else [a_max] * n)]
    labels = list(labels) if labels is not None else [""] * n
    blend = [bool(b) for b in blend] if blend is not None else [False] * n
    mins = [float(m) for m in min_durations] if min_durations is not None else [0.0] * n
    if n == 0:
        return hold_trajectory(q0)
    blend[-1] = False

    def stop_first() -> JointTrajectory:
        # The arm moves faster than this path may, or no single quintic from its motion stays in
        # limits: decelerate within a_max, then plan from rest (which always fits).
        stop = plan_stop(q0, v0, ams[0], lower, upper)
        rest = plan(
            stop.end, wps, vms, ams, labels=labels, blend=blend, lower=lower, upper=upper, min_durations=mins
        )
        out = concat(stop, rest)
        out.lead = len(stop.segments)
        return out

    if np.any(np.abs(v0) > vms[0] * 1.0001):
        return stop_first()
    if not any(blend):
        segments: list[Segment] = []
        t = 0.0
        q, v = q0, v0
        for i, w in enumerate(wps):
            fit = _fit_segment(q, v, w, vms[i], ams[i], lower, upper, mins[i])
            if fit is None:
                return stop_first()
            c, T = fit
            # kept when T == 0 (a waypoint equal to the previous one), so segment i ends at waypoint i
            segments.append(Segment(c, t, T, labels[i]))
            t += T
            q, v = w, np.zeros_like(q)
        return JointTrajectory(segments, q.copy(), labels)
    starts = [q0] + wps[:-1]
    # Initial durations: cruise time at v_max for blended ends, rest-to-rest time otherwise.
    T = np.empty(n)
    for i in range(n):
        d = np.abs(wps[i] - starts[i])
        blended = blend[i] or (i > 0 and blend[i - 1])
        if tight_blends and blended:
            first = float(np.max(d / vms[i]))
        else:
            first = rest_duration(d, vms[i], ams[i]) * (0.7 if blended else 1.0)
        T[i] = max(first, mins[i], 1e-3)
    # Pass-through velocity scale per waypoint: stretching a segment cures its speed, but not an
    # overshoot past a joint limit that a blended end's velocity causes (a short segment after a
    # long one swings further out the longer it gets), so such a segment also slows its ends.
    scale = np.ones(n + 1)
    for _ in range(60):
        vel = [v0] + [np.zeros_like(q0)] * n
        for i in range(n - 1):
            if blend[i]:
                s1 = (wps[i] - starts[i]) / T[i]
                s2 = (wps[i + 1] - wps[i]) / T[i + 1]
                vel[i + 1] = scale[i + 1] * np.where(np.sign(s1) == np.sign(s2), (s1 + s2) / 2, 0.0)
        ok = True
        coeffs = []
        for i in range(n):
            c = quintic(starts[i], vel[i], 0, wps[i], vel[i + 1], 0, T[i])
            pv, pa, pmin, pmax = _peaks(c, T[i])
            bad = np.any(pv > vms[i] * 1.0001) or np.any(pa > ams[i] * 1.0001)
            out = lower is not None and (np.any(pmin < lower - 1e-6) or np.any(pmax > upper + 1e-6))
            if bad or out:
                T[i] *= 1.08
                if out:  # an overshoot: stretching alone makes it worse, slow the ends too
                    if i > 0 and blend[i - 1]:
                        scale[i] *= 0.7
                    if blend[i]:
                        scale[i + 1] *= 0.7
                ok = False
            coeffs.append(c)
        if ok:
            break
    else:
        # No blended timing fits: stop at every waypoint instead (from rest that always fits;
        # from a moving start it decelerates first if it must). Never return a path out of limits.
        return plan(
            q0, wps, vms, ams, v_start=v0, labels=labels, lower=lower, upper=upper, min_durations=mins
        )
    segments = []
    t = 0.0
    for i in range(n):
        segments.append(Segment(coeffs[i], t, float(T[i]), labels[i]))
        t += float(T[i])
    return JointTrajectory(segments, wps[-1].copy(), labels)


def plan_stop(q0, v0, a_max, lower=None, upper=None) -> JointTrajectory:
    """Bring a moving arm to rest smoothly within a_max: a quintic to (q0 + v0 T / 2, 0, 0)."""
    q0 = np.asarray(q0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    a_max = np.asarray(a_max, dtype=float)
    if not np.any(np.abs(v0) > 1e-9):
        return hold_trajectory(q0)
    T = max(0.02, 1.5 * float(np.max(np.abs(v0) / a_max)))
    for _ in range(80):
        q1 = q0 + v0 * T / 2
        if lower is not None:
            q1 = np.clip(q1, lower, upper)
        c = quintic(q0, v0, 0, q1, 0, 0, T)
        _, pa, _, _ = _peaks(c, T)
        if np.all(pa <= a_max * 1.0001):
            break
        T *= 1.08
    return JointTrajectory([Segment(c, 0.0, T, "stop")], q1, ["stop"])


def concat(first: JointTrajectory, second: JointTrajectory) -> JointTrajectory:
    """`second` after `first` (second must start where first ends, at rest)."""
    offset = first.duration
    segs = list(first.segments) + [
        Segment(s.coeffs, s.t0 + offset, s.duration, s.label) for s in second.segments
    ]
    return JointTrajectory(segs, second.end.copy(), first.labels + second.labels, first.lead)


def max_step(trajectory: JointTrajectory, dt: float) -> float:
    """Largest joint change between consecutive samples dt apart (for continuity checks)."""
    n = max(2, int(math.ceil(trajectory.duration / dt)) + 1)
    prev = trajectory.sample(0.0)[0]
    worst = 0.0
    for i in range(1, n):
        q = trajectory.sample(i * dt)[0]
        worst = max(worst, float(np.max(np.abs(q - prev))))
        prev = q
    return worst
