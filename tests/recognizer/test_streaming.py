"""The streaming recognizer reports fill, then equals a batch evaluation of the same window."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.operator_side.synthetic import DEMO_SCRIPT, OperatorProfile, synthesize
from services.recognizer.model import forward_windows
from services.recognizer.preprocess import REASON_CENTER_MISSING, preprocess_windows
from services.recognizer.streaming import REASON_FILLING, StreamingRecognizer
from services.recognizer.training.dataset import class_names
from tests.helpers import random_model


def _batch_probs(model, window: np.ndarray) -> np.ndarray:
    x = torch.from_numpy(preprocess_windows(window).x)
    with torch.no_grad():
        return torch.softmax(forward_windows(model, x), -1).numpy()[0]


@pytest.mark.parametrize("pool", ["mean", "position"])
@pytest.mark.parametrize("continual", [True, False])
@pytest.mark.parametrize("n_w", [8, 40])
def test_streaming_equals_batch_with_dropouts(continual: bool, n_w: int, pool: str) -> None:
    model = random_model(position_window=n_w if pool == "position" else 0)
    # heavy dropouts and bursts: imputed values at the window start change as it slides
    nodes = synthesize(DEMO_SCRIPT[:3], seed=5, operator=OperatorProfile(dropout=0.15, burst_rate=0.8)).nodes[
        :160
    ]
    rec = StreamingRecognizer(model, n_w, class_names(True), continual=continual)
    for t in range(len(nodes)):
        out = rec.push(nodes[t])
        if t < n_w - 1:
            assert not out.ready and out.probabilities is None and out.label is None
            assert out.reason == REASON_FILLING and out.fill == pytest.approx((t + 1) / n_w)
            continue
        ref = _batch_probs(model, nodes[t - n_w + 1 : t + 1])
        assert out.ready and out.fill == 1.0
        if out.probabilities is None:
            assert out.reason == preprocess_windows(nodes[t - n_w + 1 : t + 1]).reasons()[0] != ""
            continue
        np.testing.assert_allclose(out.probabilities, ref, atol=1e-5)
        assert out.label == rec.classes[int(ref.argmax())]
        if continual and n_w >= 20 and t > n_w + 5:
            assert out.recomputed_frames < n_w  # really continual, not a full recompute


def test_reset_and_unclassifiable_window() -> None:
    rec = StreamingRecognizer(random_model(), 6, class_names(True))
    nodes = synthesize(DEMO_SCRIPT[:1], seed=1).nodes
    for t in range(6):
        out = rec.push(nodes[t])
    assert out.ready
    rec.reset()
    assert rec.push(nodes[0]).fill == pytest.approx(1 / 6)
    lost = nodes[:6].copy()
    lost[:, 0] = np.nan
    rec.reset()
    for t in range(6):
        out = rec.push(lost[t])
    assert out.ready and out.label is None and out.reason == REASON_CENTER_MISSING


@pytest.mark.parametrize("continual", [True, False])
def test_reset_then_a_new_session_equals_a_fresh_recognizer(continual: bool) -> None:
    """After reset() the recognizer is as good as new: a second session gives exactly what a fresh
    recognizer gives (the continual path's prepared slide plans must follow the new buffers)."""
    model = random_model(position_window=10)
    first = synthesize(DEMO_SCRIPT[:2], seed=3).nodes[:60]
    second = synthesize(DEMO_SCRIPT[2:4], seed=4).nodes[:60]
    used = StreamingRecognizer(model, 10, class_names(True), continual=continual)
    for nodes in first:
        used.push(nodes)
    used.reset()
    fresh = StreamingRecognizer(model, 10, class_names(True), continual=continual)
    seen = 0
    for nodes in second:
        a, b = used.push(nodes), fresh.push(nodes)
        assert a.ready == b.ready
        if b.probabilities is not None:
            np.testing.assert_allclose(a.probabilities, b.probabilities, atol=1e-6)
            seen += 1
    assert seen > 30


def test_rejects_wrong_shape() -> None:
    rec = StreamingRecognizer(random_model(), 6, class_names(True))
    with pytest.raises(ValueError, match=r"\[8, 2\]"):
        rec.push(np.zeros((7, 2), np.float32))


@pytest.mark.parametrize("n_w", [8, 40])
def test_continual_caches_equal_recomputation(n_w: int) -> None:
    """Continual updates keep the features bit-equal to `preprocess_windows` of the window and the
    output equal to a full recompute every frame, through dropouts, a node gone for longer than a
    window, the centre gone for most of and for a whole window, and a half-missing node."""
    model = random_model()
    nodes = synthesize(DEMO_SCRIPT[:4], seed=5, operator=OperatorProfile(dropout=0.15, burst_rate=0.8)).nodes[
        :400
    ]
    nodes = nodes.copy()
    nodes[100:160, 7] = np.nan
    nodes[200:230, 0] = np.nan
    nodes[300:345, 0] = np.nan
    nodes[250, 3, 1] = np.nan
    cont = StreamingRecognizer(model, n_w, class_names(True), continual=True)
    full = StreamingRecognizer(model, n_w, class_names(True), continual=False)
    partial = 0
    for t in range(len(nodes)):
        a, b = cont.push(nodes[t]), full.push(nodes[t])
        assert (a.ready, a.reason, a.label) == (b.ready, b.reason, b.label)
        if not a.ready:
            continue
        np.testing.assert_array_equal(cont._x, preprocess_windows(cont._raw, cont.preprocess).x[0])
        if a.probabilities is not None:
            np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=0, atol=1e-6)
        partial += a.recomputed_frames < n_w
    if n_w == 40:  # at N_w = 8 the head and tail ranges cover the window: always a full recompute
        assert partial > 250


@pytest.mark.parametrize("continual", [True, False])
def test_a_window_without_the_right_shoulder_is_not_classified(continual: bool) -> None:
    """With the right shoulder missing in every frame of the window the shoulder width is the
    0.02 floor and every feature ~30x its usual size: not classified, as preprocess_windows says."""
    from services.recognizer.preprocess import REASON_SCALE_MISSING

    nodes = synthesize(DEMO_SCRIPT[:2], seed=5).nodes[:40].copy()
    nodes[10:, 1] = np.nan  # the right shoulder goes out of view at frame 10
    rec = StreamingRecognizer(random_model(), 10, class_names(True), continual=continual)
    reasons = [rec.push(f).reason for f in nodes]
    assert reasons[9] == ""  # frames 0-9 have it
    assert reasons[18] == ""  # frames 9-18: still once
    assert all(r == REASON_SCALE_MISSING for r in reasons[19:])  # frames 10-19 on: never


@pytest.mark.parametrize("continual", [True, False])
def test_a_coordinate_far_outside_the_image_is_no_detection(continual: bool) -> None:
    """A finite wrist at 1e36 made every probability NaN; argmax then said 'cut' and the FSM,
    NaN < floor being False, took it as a confident action. It now counts as not detected."""
    rec = StreamingRecognizer(random_model(), 6, class_names(True), continual=continual)
    ref = StreamingRecognizer(random_model(), 6, class_names(True), continual=continual)
    nodes = synthesize(DEMO_SCRIPT[:1], seed=1).nodes
    for t in range(12):
        bad, nan = nodes[t].copy(), nodes[t].copy()
        bad[3] = 1e36
        nan[3] = np.nan
        out, want = rec.push(bad), ref.push(nan)
    assert out.ready and out.probabilities is not None and np.all(np.isfinite(out.probabilities))
    assert out.label == want.label and np.allclose(out.probabilities, want.probabilities)


@pytest.mark.parametrize("continual", [True, False])
def test_a_collapsed_shoulder_width_is_no_detection(continual: bool) -> None:
    """Streaming takes a right shoulder sitting on the left one as not detected, like training."""
    rec = StreamingRecognizer(random_model(), 6, class_names(True), continual=continual)
    ref = StreamingRecognizer(random_model(), 6, class_names(True), continual=continual)
    nodes = synthesize(DEMO_SCRIPT[:1], seed=1).nodes
    for t in range(12):
        bad, nan = nodes[t].copy(), nodes[t].copy()
        if t in (4, 9):
            bad[1] = bad[0]
            nan[1] = np.nan
        out, want = rec.push(bad), ref.push(nan)
        if want.ready:
            assert out.label == want.label and np.allclose(out.probabilities, want.probabilities)


def test_an_idle_operator_with_a_glitched_shoulder_commands_nothing() -> None:
    """The shipped model and the service FSM: three frames with the right shoulder 5 mm from the
    left one made an idle operator command push or stab at confidence 1.0 (4 of 4 seeds)."""
    from services.operator_side.synthetic import Segment
    from services.recognizer.fsm import ActionFSM, FSMConfig

    rec = StreamingRecognizer.from_checkpoint()
    for seed in range(4):
        nodes = synthesize([Segment(None, 6.0)], seed=seed, clean=True).nodes.copy()
        for t in (50, 51, 52):
            nodes[t, 1] = nodes[t, 0] + np.float32(0.005)
        rec.reset()
        fsm = ActionFSM(FSMConfig())
        started = []
        for t, frame in enumerate(nodes):
            out = rec.push(frame)
            d = fsm.step(out.label, out.confidence, t / 20.0)
            if d.transition is not None and d.transition.after != "hold":
                started.append(d.transition.after)
        assert started == [], f"seed {seed}"


@pytest.mark.parametrize("continual", [True, False])
def test_partial_windows_are_the_first_frame_padded_and_leave_the_full_ones_unchanged(
    continual: bool,
) -> None:
    """`min_frames`: from that many frames on, a window padded at its start with the first frame is
    classified like a batch of that padded window; the full windows after it are bit-for-bit
    those of a recognizer that waited (the padding never reaches the caches)."""
    n_w, m = 40, 12
    model = random_model(position_window=n_w)
    nodes = synthesize(DEMO_SCRIPT[:3], seed=5, operator=OperatorProfile(dropout=0.1, burst_rate=0.5)).nodes[
        :120
    ]
    early = StreamingRecognizer(model, n_w, class_names(True), continual=continual, min_frames=m)
    waiting = StreamingRecognizer(model, n_w, class_names(True), continual=continual)
    assert early.ready_fill == pytest.approx(m / n_w) and waiting.ready_fill == 1.0
    for t in range(len(nodes)):
        out, ref = early.push(nodes[t]), waiting.push(nodes[t])
        if t < m - 1:
            assert not out.ready and out.reason == REASON_FILLING
        elif t < n_w - 1:
            assert not ref.ready
            padded = np.concatenate([np.repeat(nodes[:1], n_w - t - 1, axis=0), nodes[: t + 1]])
            assert out.ready and out.fill == pytest.approx((t + 1) / n_w)
            np.testing.assert_allclose(out.probabilities, _batch_probs(model, padded), atol=1e-5)
        else:
            np.testing.assert_array_equal(out.probabilities, ref.probabilities)


def test_min_frames_out_of_range_is_refused() -> None:
    model = random_model(position_window=40)
    for bad in (0, 41):
        with pytest.raises(ValueError, match="min_frames must be in"):
            StreamingRecognizer(model, 40, class_names(True), min_frames=bad)
