"""The missing-node policy shared by training and live inference."""

from __future__ import annotations

import numpy as np

from services.recognizer.preprocess import REASON_CENTER_MISSING, PreprocessConfig, preprocess_windows

PAPER = PreprocessConfig(scale=False, velocity=False)  # (dx, dy, present)


def _window(n: int = 6) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(0.2, 0.8, (n, 8, 2)).astype(np.float32)


def test_features_are_relative_to_left_shoulder_with_present_flag() -> None:
    w = _window()
    out = preprocess_windows(w, PAPER)
    assert out.x.shape == (1, 6, 8, 3)
    np.testing.assert_allclose(out.x[0, :, :, :2], w - w[:, :1], atol=1e-7)
    assert (out.x[0, :, :, 2] == 1).all()
    assert out.ok[0]


def test_dropout_carries_last_value_forward_and_backfills_the_start() -> None:
    w = _window()
    w[2:4, 5] = np.nan  # index finger lost for two frames
    w[0:2, 7] = np.nan  # object missing at the window start
    out = preprocess_windows(w, PAPER).x[0]
    rel = w - w[:, :1]
    np.testing.assert_allclose(out[2, 5, :2], w[1, 5] - w[2, 0], atol=1e-6)
    np.testing.assert_allclose(out[3, 5, :2], w[1, 5] - w[3, 0], atol=1e-6)
    np.testing.assert_allclose(out[0, 7, :2], w[2, 7] - w[0, 0], atol=1e-6)
    assert out[2, 5, 2] == 0 and out[3, 5, 2] == 0 and out[4, 5, 2] == 1
    assert out[0, 7, 2] == 0 and out[2, 7, 2] == 1
    np.testing.assert_allclose(out[5, :, :2], rel[5], atol=1e-6)


def test_node_never_seen_sits_on_the_shoulder() -> None:
    w = _window()
    w[:, 6] = np.nan
    out = preprocess_windows(w, PAPER).x[0]
    assert (out[:, 6] == 0).all()
    assert np.isfinite(out).all()


def test_shoulder_missing_in_most_frames_is_not_classifiable() -> None:
    w = _window(10)
    w[:5, 0] = np.nan  # half: still classified, shoulder carried
    a = preprocess_windows(w)
    assert a.ok[0] and np.isfinite(a.x).all()
    w[:6, 0] = np.nan  # most frames: refused
    b = preprocess_windows(w)
    assert not b.ok[0]
    assert b.reasons() == [REASON_CENTER_MISSING]


def test_batch_equals_one_by_one_and_fast_path_equals_general() -> None:
    rng = np.random.default_rng(1)
    ws = rng.uniform(0, 1, (5, 7, 8, 2)).astype(np.float32)
    ws[1, 3, 2] = np.nan
    ws[3, :, 4] = np.nan
    batch = preprocess_windows(ws)
    for i in range(5):
        one = preprocess_windows(ws[i])
        np.testing.assert_array_equal(batch.x[i], one.x[0])
    # window 0 alone has no NaN and takes the shortcut; inside the batch it took the general branch
    assert not np.isnan(ws[0]).any()


def test_scale_and_velocity_features() -> None:
    w = _window()
    out = preprocess_windows(w).x[0]  # default: (dx, dy, vx, vy, present), scaled by shoulder width
    assert out.shape == (6, 8, 5)
    rel = w - w[:, :1]
    width = np.linalg.norm(rel[:, 1], axis=-1)[:, None, None]
    np.testing.assert_allclose(out[..., :2], rel / width, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out[1:, :, 2:4], (rel / width)[1:] - (rel / width)[:-1], rtol=1e-4, atol=1e-5)
    assert (out[0, :, 2:4] == 0).all()
    # a bigger operator (everything scaled about the left shoulder) gives the same positions
    big = w[:, :1] + 1.3 * (w - w[:, :1])
    np.testing.assert_allclose(preprocess_windows(big).x[0], out, rtol=1e-4, atol=1e-5)


def test_a_window_that_never_sees_the_right_shoulder_is_not_classifiable() -> None:
    from services.recognizer.preprocess import REASON_SCALE_MISSING

    w = np.random.default_rng(0).random((2, 10, 8, 2)).astype(np.float32)
    w[0, :, 1] = np.nan  # never seen
    w[1, :9, 1] = np.nan  # seen once
    w[1, 9, 1] = w[1, 9, 0] + 0.2  # at a plausible width (random ones can nearly coincide)
    out = preprocess_windows(w)
    assert out.ok.tolist() == [False, True] and out.reasons() == [REASON_SCALE_MISSING, ""]
    assert np.abs(out.x[1]).max() < 50
    # without scaling the width does not matter: the paper's features classify it
    paper = PreprocessConfig(scale=False, velocity=False, present_feature=False)
    assert preprocess_windows(w, paper).ok.tolist() == [True, True]


def test_a_coordinate_far_outside_the_image_is_missing_in_training_too() -> None:
    """The streaming recognizer took |x| > 10 as not detected, training and eval used the value:
    probabilities on the same windows differed by up to 0.9."""
    from services.recognizer.preprocess import preprocess_windows

    rng = np.random.default_rng(0)
    win = rng.uniform(0.2, 0.8, (20, 8, 2)).astype(np.float32)
    huge, nan = win.copy(), win.copy()
    huge[5, 3] = 1e36
    nan[5, 3] = np.nan
    a, b = preprocess_windows(huge), preprocess_windows(nan)
    assert np.array_equal(a.x, b.x) and np.isfinite(a.x).all()


def test_a_right_shoulder_on_the_left_one_is_not_detected() -> None:
    """A detected right shoulder on (or within a few mm of) the left one divided that frame by
    the 0.02 width floor: features 10-70x their size in every window holding the frame. It now
    counts as not detected, as a NaN right shoulder does; a plausible narrow width is kept."""
    from services.recognizer.preprocess import MIN_SHOULDER_WIDTH, preprocess_windows

    rng = np.random.default_rng(0)
    win = rng.uniform(0.2, 0.8, (20, 8, 2)).astype(np.float32)
    win[:, 1] = win[:, 0] + np.array([0.2, 0.0], np.float32)  # shoulders 0.2 apart
    glitch, nan, narrow = win.copy(), win.copy(), win.copy()
    glitch[7, 1] = glitch[7, 0] + 0.004
    nan[7, 1] = np.nan
    narrow[7, 1] = narrow[7, 0] + np.array([MIN_SHOULDER_WIDTH * 1.2, 0.0], np.float32)
    a, b, c = preprocess_windows(glitch), preprocess_windows(nan), preprocess_windows(narrow)
    assert np.array_equal(a.x, b.x) and np.abs(a.x).max() < 10
    assert not np.array_equal(c.x, b.x)  # a narrow but plausible width is a real measurement
    assert glitch[7, 1, 0] == win[7, 0, 0] + np.float32(0.004)  # the caller's array untouched
    # the paper's features do not divide by the width: nothing to protect there
    paper = PreprocessConfig(scale=False, velocity=False, present_feature=False)
    assert not np.array_equal(preprocess_windows(glitch, paper).x, preprocess_windows(nan, paper).x)
