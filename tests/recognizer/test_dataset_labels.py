"""Window labels: the paper's majority rule and the onset rule that calls an action sooner."""

from __future__ import annotations

import numpy as np

from services.recognizer.training.dataset import window_labels

IDLE_INDEX = 4


def _labels(*runs: tuple[int, int]) -> np.ndarray:
    return np.concatenate([np.full(n, lab) for lab, n in runs])


def test_majority_rule_counts_idle_and_transition_frames_as_idle() -> None:
    y = window_labels(_labels((-1, 10), (2, 10)), n_w=10, n_classes=5)
    assert len(y) == 11
    assert y[0] == IDLE_INDEX and y[-1] == 2
    assert y[4] == IDLE_INDEX  # 6 idle vs 4 flip
    assert y[6] == 2  # 4 idle vs 6 flip


def test_onset_rule_labels_the_ongoing_action_once_it_fills_enough_frames() -> None:
    lab = _labels((-1, 10), (2, 10))
    y = window_labels(lab, n_w=10, n_classes=5, onset_frames=3)
    # window starting at s holds s flip frames at its end (s = 0..10)
    assert y.tolist() == [IDLE_INDEX, IDLE_INDEX, IDLE_INDEX, 2, 2, 2, 2, 2, 2, 2, 2]


def test_onset_rule_labels_idle_once_the_operator_has_stopped_long_enough() -> None:
    lab = _labels((0, 10), (-1, 10))  # cut, then idle
    y = window_labels(lab, n_w=10, n_classes=5, onset_frames=3)
    assert y.tolist() == [
        0,
        0,
        0,
        IDLE_INDEX,
        IDLE_INDEX,
        IDLE_INDEX,
        IDLE_INDEX,
        IDLE_INDEX,
        IDLE_INDEX,
        IDLE_INDEX,
        IDLE_INDEX,
    ]
    assert window_labels(lab, 10, 5)[3] == 0  # the majority rule still says cut


def test_onset_rule_needs_the_frames_inside_the_window() -> None:
    # a window that is too short to hold onset_frames of anything falls back to the majority
    lab = _labels((0, 2), (1, 1))
    assert window_labels(lab, n_w=3, n_classes=5, onset_frames=5).tolist() == [0]


def test_onset_rule_switches_between_actions() -> None:
    lab = _labels((0, 10), (3, 10))  # cut then push, no idle between
    y = window_labels(lab, n_w=10, n_classes=5, onset_frames=3)
    assert y[2] == 0 and y[3] == 3  # 3 push frames at the end of the window: push
