"""The recognizer's pipeline (streaming S-ST-GCN + smoothing + FSM) on scripted synthetic operators,
in process. The demo's script must come out exactly right; over random scripts the rates are
regression floors set from what the shipped model measured (see docs/benchmarks.md)."""

from __future__ import annotations

import numpy as np
import pytest

from services.operator_side.synthetic import DEMO_SCRIPT, random_script, synthesize
from services.recognizer.service import RecognitionPipeline
from services.recognizer.settings import RecognizerSettings
from shared.schemas import ACTION_CLASSES, Observation

FPS = 20.0
LEAD_S = 1.0  # a start this much before an action's onset counts for it (its transition is labelled idle)


def _segments(labels: np.ndarray) -> list[tuple[int, float, float]]:
    out, start = [], 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            out.append((int(labels[start]), start / FPS, i / FPS))
            start = i
    return out


def _run(data, **settings):
    pipe = RecognitionPipeline(RecognizerSettings(**settings), "test")
    recs = [
        pipe.push(
            Observation(
                session="test",
                seq=t,
                frame_time=t / FPS,
                nodes=data.nodes[t],
                source="synthetic",
                truth=int(data.labels[t]),
            ),
            now=t / FPS,
        )
        for t in range(data.n_frames)
    ]
    return pipe, recs


def _score(pipe, data) -> tuple[int, int, int, list[float]]:
    """(action segments executed right first, action segments, false starts, delays)."""
    starts = [tr for tr in pipe.fsm.transitions if tr.after in ACTION_CLASSES]
    segs = _segments(data.labels)
    right = total = false = 0
    delays: list[float] = []
    for i, (label, onset, _end) in enumerate(segs):
        nxt = segs[i + 1] if i + 1 < len(segs) else None
        until = nxt[1] if nxt else float("inf")
        if label < 0:
            coming = ACTION_CLASSES[nxt[0]] if nxt and nxt[0] >= 0 else None
            false += sum(
                1 for tr in starts if onset <= tr.time < until - (LEAD_S if tr.after == coming else 0)
            )
            continue
        total += 1
        mine = [tr for tr in starts if onset - LEAD_S <= tr.time < until]
        name = ACTION_CLASSES[label]
        if mine and mine[0].after == name:
            right += 1
            delays.append(mine[0].time - onset)
        false += sum(1 for tr in mine if tr.after != name)
    return right, total, false, delays


def test_demo_script_is_executed_exactly() -> None:
    data = synthesize(DEMO_SCRIPT, fps=FPS, seed=0)
    pipe, recs = _run(data)
    assert recs[0].label is None and recs[0].window_fill < 0.1 and recs[-1].window_fill == 1.0
    right, total, false, delays = _score(pipe, data)
    assert (right, total, false) == (4, 4, 0), [(t.after, round(t.time, 2)) for t in pipe.fsm.transitions]
    assert max(delays) < 3.5  # within the first 3.5 s of each 5.5-6 s action


def test_random_scripts_regression_floors() -> None:
    right = total = false = 0
    delays: list[float] = []
    idle_hits: list[bool] = []
    for seed in range(6):
        data = synthesize(random_script(np.random.default_rng(500 + seed)), fps=FPS, seed=500 + seed)
        pipe, recs = _run(data)
        r, n, f, d = _score(pipe, data)
        right, total, false, delays = right + r, total + n, false + f, delays + d
        w = pipe.recognizer.window_size
        for t, rec in enumerate(recs):  # steady idle: the window's majority label is idle
            if rec.label is not None and np.mean(data.labels[max(0, t - w + 1) : t + 1] < 0) > 0.5:
                idle_hits.append(rec.label == "idle")
    assert right / total >= 0.75, (right, total)
    assert false / total <= 0.5, (false, total)
    assert np.median(delays) < 2.0
    assert np.mean(idle_hits) >= 0.85


def test_smoothing_setting_changes_what_the_fsm_sees() -> None:
    """smooth_frames=5 hands the FSM the mean of the last 5 frames' probabilities (and their
    top class), smooth_frames=1 each frame's own."""
    data = synthesize(DEMO_SCRIPT[:3], fps=FPS, seed=1)
    _, raw = _run(data, smooth_frames=1)
    _, smooth = _run(data, smooth_frames=5)
    ready = [t for t, r in enumerate(raw) if r.label is not None]
    assert len(ready) > 50
    differ = 0
    for t in ready:
        if t - 4 < ready[0]:
            continue
        mean = np.mean([raw[u].probabilities for u in range(t - 4, t + 1)], axis=0)
        np.testing.assert_allclose(smooth[t].probabilities, mean, atol=1e-5)
        assert smooth[t].confidence == pytest.approx(float(mean.max()), abs=1e-5)
        differ += not np.allclose(smooth[t].probabilities, raw[t].probabilities, atol=1e-3)
    assert differ > 10


def _obs(data, t: int, seq: int | None = None) -> Observation:
    return Observation(
        session="test",
        seq=t if seq is None else seq,
        frame_time=t / FPS,
        nodes=data.nodes[t],
        source="synthetic",
    )


def test_smoothing_does_not_carry_probabilities_across_a_gap() -> None:
    """With smoothing on, an operator who stops (the stream pauses for longer than
    lost_timeout_s) and comes back must not be averaged with the probabilities from before."""
    data = synthesize(DEMO_SCRIPT[2:4], fps=FPS, seed=2)  # idle, then cut
    smooth = RecognitionPipeline(RecognizerSettings(smooth_frames=20), "test")
    raw = RecognitionPipeline(RecognizerSettings(smooth_frames=1), "test")
    n = data.n_frames
    for t in range(n - 10):
        a, b = smooth.push(_obs(data, t), now=t / FPS), raw.push(_obs(data, t), now=t / FPS)
    assert not np.allclose(a.probabilities, b.probabilities, atol=1e-4)  # smoothing is on
    for t in range(n - 10, n):  # the last frames arrive after 3 s without observations
        a, b = smooth.push(_obs(data, t), now=3.0 + t / FPS), raw.push(_obs(data, t), now=3.0 + t / FPS)
        if t == n - 10:  # the first frame after the gap: its own probabilities only
            np.testing.assert_allclose(a.probabilities, b.probabilities, atol=1e-6)
    assert not np.allclose(a.probabilities, b.probabilities, atol=1e-6)  # and smoothing resumes


def test_restart_starts_a_new_window() -> None:
    data = synthesize(DEMO_SCRIPT[:2], fps=FPS, seed=3)
    pipe = RecognitionPipeline(RecognizerSettings(), "test")
    for t in range(60):
        pipe.push(_obs(data, t), now=t / FPS)
    pipe.restart()
    rec = pipe.push(_obs(data, 0, seq=0), now=3.1)
    assert rec.label is None and rec.window_fill == pytest.approx(1 / pipe.recognizer.window_size)


def _stream_obs(seq: int, t: float, source: str = "synthetic") -> Observation:
    return Observation(session="s", seq=seq, frame_time=t, nodes=np.zeros((8, 2)), source=source)


def test_observation_order_tells_late_from_restarted() -> None:
    from services.recognizer.service import ObservationOrder

    order = ObservationOrder()
    assert [order.check(_stream_obs(i, 100 + i / FPS)) for i in range(50)] == ["next"] * 50
    assert order.check(_stream_obs(47, 100 + 47 / FPS)) == "late"  # overtaken on the network
    assert order.check(_stream_obs(50, 100 + 50 / FPS)) == "next"
    # the operator restarted 3 s later: seq from 0 again, newer frames (used to be "late" up to 50)
    assert order.check(_stream_obs(0, 105.0)) == "restart"
    assert [order.check(_stream_obs(i, 105 + i / FPS)) for i in range(1, 5)] == ["next"] * 4
    assert order.check(_stream_obs(2, 104.0)) == "late"
    assert order.check(_stream_obs(9, 106.0, source="perception")) == "next"  # another source: carries on


def test_a_straggler_from_before_a_restart_is_late() -> None:
    from services.recognizer.service import ObservationOrder

    order = ObservationOrder()
    for i in range(50):
        order.check(_stream_obs(i, 100 + i / FPS))
    assert order.check(_stream_obs(0, 105.0)) == "restart"
    assert order.check(_stream_obs(49, 102.45)) == "late"  # an old frame with a higher seq
    assert order.check(_stream_obs(1, 105.05)) == "next"  # not a second restart
    # a source restarted far back, with a clock behind ours: still a restart, not late forever
    assert order.check(_stream_obs(6000, 106.0)) == "next"
    assert order.check(_stream_obs(0, 50.0)) == "restart"
    assert order.check(_stream_obs(1, 50.05)) == "next"


def test_a_clock_step_back_on_the_sender_does_not_drop_the_stream() -> None:
    """An NTP step back of 2 s on the operator: every frame counted as late (older frame time)
    until its clock passed the old time again, and the robot held for that long."""
    from services.recognizer.service import ObservationOrder

    order = ObservationOrder()
    for i in range(50):
        order.check(_stream_obs(i, 100 + i / FPS))
    after = [order.check(_stream_obs(50 + i, 100 + 49 / FPS - 2.0 + i / FPS)) for i in range(40)]
    assert after == ["next"] * 40
    assert order.check(_stream_obs(60, 98.0)) == "late"  # an overtaken frame is still late


def test_the_window_says_why_it_cannot_be_classified() -> None:
    """A full window without the left shoulder carried the FSM's old reason ('stab recognised
    5 times in a row'), so the operator was told nothing."""
    data = synthesize(DEMO_SCRIPT[:3], seed=1)
    pipe = RecognitionPipeline(RecognizerSettings(), "s")
    for i in range(140):
        nodes = data.nodes[i].copy()
        if i >= 80:
            nodes[0] = np.nan
        rec = pipe.push(
            Observation(session="o", seq=i, frame_time=1000 + i / FPS, nodes=nodes, source="synthetic"),
            now=i / FPS,
        )
    assert rec.label is None and rec.window_fill == 1.0 and rec.fsm_reason == "left shoulder missing"
