"""Quintic interpolation: limits, continuity from a moving start, smooth stops."""

from __future__ import annotations

import numpy as np

from services.robot_side import interp

V = np.array([1.0, 2.0])
A = np.array([5.0, 8.0])


def _sampled(tr, dt=1e-3):
    ts = np.arange(0, tr.duration + dt, dt)
    q = np.array([tr.sample(t)[0] for t in ts])
    return ts, q


def test_rest_to_rest_respects_velocity_and_accel() -> None:
    tr = interp.plan([0, 0], [[1.0, -0.5], [0.2, 0.3]], V, A)
    v, a = tr.peaks()
    assert np.all(v <= V * 1.001) and np.all(a <= A * 1.001)
    assert np.allclose(tr.sample(tr.duration)[0], [0.2, 0.3])
    # one joint is the bottleneck of each segment: it reaches its limit
    assert max(v / V) > 0.95 or max(a / A) > 0.95
    # all joints arrive together; the arm passes each waypoint at rest
    t1 = tr.waypoint_times[0]
    assert np.allclose(tr.sample(t1)[0], [1.0, -0.5]) and np.allclose(tr.sample(t1)[1], 0, atol=1e-9)


def test_moving_start_is_continuous() -> None:
    v0 = np.array([0.9, -1.5])
    tr = interp.plan([0.1, 0.2], [[0.5, 0.5]], V, A, v_start=v0)
    q, qd = tr.sample(0.0)
    assert np.allclose(q, [0.1, 0.2]) and np.allclose(qd, v0)
    v, a = tr.peaks()
    assert np.all(v <= V * 1.001) and np.all(a <= A * 1.001)
    assert interp.max_step(tr, 1 / 240) <= float(np.max(V)) / 240 * 1.01


def test_blended_waypoints_keep_moving_within_limits() -> None:
    wps = [[0.1 * k, 0.05 * k] for k in range(1, 8)]
    tr = interp.plan([0, 0], wps, V, A, blend=[True] * 6 + [False])
    v, a = tr.peaks()
    assert np.all(v <= V * 1.001) and np.all(a <= A * 1.001)
    mid = tr.waypoint_times[2]
    assert np.linalg.norm(tr.sample(mid)[1]) > 0.1  # passes through, does not stop
    assert np.allclose(tr.sample(tr.duration)[1], 0)


def test_stop_decelerates_within_accel() -> None:
    tr = interp.plan_stop([0, 0], [0.9, -1.8], A)
    _, a = tr.peaks()
    assert np.all(a <= A * 1.001)
    assert np.allclose(tr.sample(tr.duration)[1], 0)
    assert np.allclose(tr.sample(0)[1], [0.9, -1.8])


def test_start_faster_than_the_new_limit_stops_first_and_stays_near() -> None:
    """Preempting a fast motion with a slower one: the arm's velocity already exceeds the new
    v_max, so no quintic from it can pass the check. It used to stretch the segment 80 times and
    return the last (a 339 s path swinging 55 rad out, into the joint limits); it now decelerates
    within a_max first and plans from rest."""
    lower, upper = np.array([-3.0, -3.0]), np.array([3.0, 3.0])
    slow = V * 0.3
    v0 = np.array([0.9, 0.0])  # 3x the new limit on joint 0
    for blend, wps in (([False], [[0.2, 0.0]]), ([True, False], [[0.2, 0.0], [0.3, 0.1]])):
        tr = interp.plan([0.0, 0.0], wps, slow, A, v_start=v0, blend=blend, lower=lower, upper=upper)
        q, qd = tr.sample(0.0)
        assert np.allclose(qd, v0)  # continuous with the motion it replaces
        _, qs = _sampled(tr)
        assert tr.duration < 3.0
        assert qs[:, 0].max() <= 0.3 + 1e-6 and qs[:, 0].min() >= -1e-6  # no swing out
        _, a = tr.peaks()
        assert np.all(a <= A * 1.001)
        assert np.allclose(tr.sample(tr.duration)[0], wps[-1])
        # the stop is not a waypoint: indices still count the caller's waypoints
        assert tr.lead == 1 and len(tr.waypoint_times) == len(wps)
        assert tr.segment_index(0.0) == 0 and tr.segment_index(tr.duration + 1) == len(wps)


def test_repeated_waypoint_keeps_its_segment() -> None:
    """A waypoint equal to the one before gets a zero-length segment, so segment i still ends at
    waypoint i (the Intera API's last_successful_waypoint counts on it)."""
    tr = interp.plan([0.0, 0.0], [[0.0, 0.0], [0.0, 0.0], [0.5, 0.2]], V, A)
    assert len(tr.segments) == 3 and len(tr.waypoint_times) == 3
    assert tr.segment_index(tr.duration / 2) == 2
    assert tr.waypoint_times[:2] == [0.0, 0.0]
    assert np.allclose(tr.sample(tr.duration / 2)[0], [0.25, 0.1])  # half way along the only move
    assert np.allclose(tr.sample(tr.waypoint_times[2])[0], [0.5, 0.2])
    _, qs = _sampled(tr)
    assert np.all(np.isfinite(qs))


def test_a_blended_waypoint_never_swings_the_path_past_the_limits() -> None:
    """A short segment after a blended corner swung further out the longer it was stretched: a
    22 rad plan for a joint limited to 3.04 rad, returned anyway. The pass-through velocity is
    now slowed too, and without a blended fit the arm stops at the corner."""
    from services.robot_side.kinematics import NEUTRAL, default_kinematics

    kin = default_kinematics()
    q0 = np.array(NEUTRAL)
    w1 = q0.copy()
    w1[3] = 2.9
    w2 = w1.copy()
    w2[3], w2[0] = 2.95, 2.5
    tr = interp.plan(
        q0, [w1, w2], kin.velocity * 0.7, kin.accel, blend=[True, False], lower=kin.lower, upper=kin.upper
    )
    _, q = _sampled(tr, 2e-3)
    assert np.all(q <= kin.upper + 1e-6) and np.all(q >= kin.lower - 1e-6)
    assert tr.duration < 30.0
    v, a = tr.peaks()
    assert np.all(v <= kin.velocity * 0.7 * 1.001) and np.all(a <= kin.accel * 1.001)
    rng = np.random.default_rng(0)
    for _ in range(100):  # random blended paths from rest stay within the limits
        wps = [kin.lower + rng.random(7) * (kin.upper - kin.lower) for _ in range(int(rng.integers(2, 5)))]
        blend = list(rng.random(len(wps)) < 0.7)
        tr = interp.plan(
            q0, wps, kin.velocity * 0.5, kin.accel, blend=blend, lower=kin.lower, upper=kin.upper
        )
        for seg in tr.segments:
            _, _, lo, hi = interp._peaks(seg.coeffs, seg.duration)
            assert np.all(lo >= kin.lower - 1e-6) and np.all(hi <= kin.upper + 1e-6)
