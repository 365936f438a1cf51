"""Box selection: each rule does what it says, on hand-made detections (no detector needed)."""

from __future__ import annotations

import numpy as np
import pytest

from services.recognizer.perception.detector.backends import Box
from services.recognizer.perception.selection import RULES, BoxSelector, SelectionConfig


def box(cx: float, cy: float, score: float, size: float = 0.1) -> Box:
    return Box(cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2, score)


def pose(shoulder_y: float = 0.4, finger: tuple[float, float] | None = None) -> np.ndarray:
    nodes = np.full((7, 2), np.nan, np.float32)
    nodes[0] = (0.6, shoulder_y)
    nodes[1] = (0.4, shoulder_y)
    if finger is not None:
        nodes[5] = finger
    return nodes


def run(sel: BoxSelector, frames: list[list[Box]], dt: float = 0.1, p: np.ndarray | None = None) -> list:
    return [sel.update(b, k * dt, p) for k, b in enumerate(frames)]


def test_the_first_box_is_the_node_at_once_and_sticks() -> None:
    sel = BoxSelector()
    sponge = box(0.5, 0.7, 0.6)
    assert run(sel, [[sponge]] * 3) == [sponge] * 3


def test_a_single_flicker_never_becomes_the_node() -> None:
    sel = BoxSelector()
    sponge = box(0.5, 0.7, 0.6)
    flicker = box(0.1, 0.1, 0.95)
    out = run(sel, [[sponge], [sponge], [sponge, flicker], [sponge]])
    assert out[2] == sponge and out[3] == sponge
    # with the top score the flicker would have been the node
    assert max([sponge, flicker], key=lambda b: b.score) == flicker
    assert sel.stats.held == 1
    # with the jump rule off, the flicker takes over as soon as it outscores the node
    off = run(
        BoxSelector(SelectionConfig(rules=RULES - {"jump", "track"})), [[sponge], [sponge], [sponge, flicker]]
    )
    assert off[2] == flicker


def test_the_track_beats_a_steady_distractor_that_sometimes_scores_higher() -> None:
    sponge, lemon = box(0.5, 0.7, 0.7), box(0.2, 0.8, 0.6)
    lemon_high = box(0.2, 0.8, 0.75)
    frames = [[sponge, lemon]] * 4 + [[sponge, lemon_high]] + [[sponge, lemon]] * 2
    out = run(BoxSelector(), frames)
    assert all(o is not None and o.center == sponge.center for o in out[1:])
    assert max(frames[4], key=lambda b: b.score) == lemon_high  # by score alone: the lemon


def test_a_moving_object_is_followed_within_its_speed() -> None:
    sel = BoxSelector(SelectionConfig(max_speed=1.5))
    frames = [[box(0.3 + 0.1 * k, 0.7, 0.6)] for k in range(6)]  # 1 width/s at 10 detections/s
    out = run(sel, frames)
    assert [o.center[0] for o in out[1:]] == pytest.approx([0.4, 0.5, 0.6, 0.7, 0.8])


def test_a_jump_further_than_the_object_can_move_is_held_until_confirmed() -> None:
    sel = BoxSelector(SelectionConfig(max_speed=0.5, coast_s=0.25))
    a, b = box(0.2, 0.7, 0.6), box(0.8, 0.7, 0.9)
    out = run(sel, [[a], [a], [b], [b], [b]])
    assert out[1] == a
    assert out[2] == a  # b jumped 0.6 in 0.1 s: held back, the node stays on a
    assert out[3] == b  # seen twice: confirmed
    assert sel.stats.switches == 1


def test_a_missed_detection_coasts_then_the_track_is_dropped() -> None:
    sel = BoxSelector(SelectionConfig(coast_s=0.25))
    a = box(0.5, 0.7, 0.6)
    out = run(sel, [[a], [a], [], [], [], []])
    assert out[2] == a and out[3] == a  # 0.1 and 0.2 s unseen
    assert out[4] is None and out[5] is None  # 0.3 s: gone
    assert sel.stats.coasted == 2


def test_table_rule_drops_boxes_above_the_shoulders_only_with_a_person() -> None:
    face = box(0.5, 0.2, 0.9)
    sel = BoxSelector()
    assert run(sel, [[face]] * 3, p=pose(0.4)) == [None, None, None]  # the head
    assert sel.stats.dropped_table == 3
    assert run(BoxSelector(), [[face]] * 3, p=None)[2] == face  # no pose: nothing to judge by
    assert run(BoxSelector(), [[face]] * 3, p=pose(0.22))[2] == face  # not above the line


def test_size_rule_drops_boxes_larger_than_a_sponge_can_be() -> None:
    shirt = box(0.5, 0.6, 0.9, size=0.5)  # 25 % of the image
    sel = BoxSelector(SelectionConfig(max_area=0.2))
    assert run(sel, [[shirt]] * 3) == [None, None, None]
    assert run(BoxSelector(SelectionConfig(rules=RULES - {"size"})), [[shirt]] * 3)[2] == shirt


def test_hand_prior_prefers_the_box_at_the_finger_among_close_scores() -> None:
    near, far = box(0.3, 0.7, 0.55), box(0.8, 0.7, 0.6)
    p = pose(0.4, finger=(0.32, 0.68))
    out = run(BoxSelector(), [[near, far]] * 3, p=p)
    assert out[2].center == near.center
    out = run(BoxSelector(SelectionConfig(rules=RULES - {"hand"})), [[near, far]] * 3, p=p)
    assert out[2].center == far.center


def test_capture_time_going_backwards_forgets_the_tracks() -> None:
    sel = BoxSelector()
    a = box(0.5, 0.7, 0.6)
    sel.update([a], 10.0)
    assert sel.update([a], 10.1) == a
    sel.update([box(0.2, 0.2, 0.9)], 10.2)  # a phantom beside it, once
    assert sel.update([a], 0.0) == a  # a restarted clock: every track forgotten, a new one
    assert sel.stats.switches == 0


def test_unknown_rule_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown box-selection rule"):
        SelectionConfig(rules=frozenset({"size", "magic"}))
