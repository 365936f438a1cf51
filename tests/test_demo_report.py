"""Scoring of a run from recorded messages: segments, robot starts, false commands, delays."""

from __future__ import annotations

import numpy as np
import pytest

from services.demo_report import IDLE_STOP_GRACE_S, Start, plot_timeline, score, score_starts
from tests.helpers import REPORT_LABELS, report_observations, report_states


def test_correct_run_is_ok_with_delays() -> None:
    states = report_states([(4.2, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0)
    rep = score(report_observations(REPORT_LABELS), states)
    assert [s.expected for s in rep.segments] == [None, "stab", None, "cut", None]
    assert rep.segments[1].executed == ["stab"] and abs(rep.segments[1].delay_s - 1.2) < 0.03
    assert rep.segments[3].executed == ["cut"] and abs(rep.segments[3].delay_s - 1.5) < 0.03
    assert rep.false_commands == 0 and rep.ok
    assert rep.to_json()["segments"][1] == {
        "expected": "stab",
        "executed": ["stab"],
        "onset_s": 3.0,
        "end_s": 8.0,
        "delay_s": 1.2,
        "stop_delay_s": None,
        "overrun": False,
    }
    assert rep.segments[2].stop_delay_s == pytest.approx(1.0, abs=0.03) and not rep.segments[2].overrun
    assert rep.segments[0].stop_delay_s is None  # nothing was executing when the run began


def test_command_during_idle_is_false() -> None:
    states = report_states(
        [(1.0, "push"), (2.0, None), (4.2, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0
    )
    rep = score(report_observations(REPORT_LABELS), states)
    assert rep.false_commands == 1 and not rep.ok


def test_wrong_action_and_missed_segment_fail() -> None:
    rep = score(
        report_observations(REPORT_LABELS),
        report_states([(4.2, "flip"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0),
    )
    assert rep.segments[1].executed == ["flip"] and rep.segments[1].delay_s is None and not rep.ok
    rep = score(report_observations(REPORT_LABELS), report_states([(12.5, "cut"), (17.0, None)], 19.0))
    assert rep.segments[1].executed == [] and not rep.ok and rep.false_commands == 0


def test_start_just_before_onset_counts_for_the_coming_action() -> None:
    rep = score(
        report_observations(REPORT_LABELS),
        report_states([(2.6, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0),
    )
    assert rep.segments[1].executed == ["stab"] and rep.segments[1].delay_s < 0 and rep.ok


def test_timeline_figure_is_written(tmp_path) -> None:
    obs = report_observations(REPORT_LABELS)
    states = report_states([(4.2, "stab"), (12.5, "cut")], 19.0)
    rep = score(obs, states)
    out = tmp_path / "timeline.png"
    plot_timeline(str(out), obs, [], states, rep)
    assert out.stat().st_size > 10_000


def test_starts_with_no_scripted_segments_are_all_false() -> None:
    """Observations without truth give no segments: a robot that moved anyway must not crash scoring."""
    report = score_starts([], [Start("stab", 1.0), Start("cut", 4.0)])
    assert report.false_commands == 2 and not report.ok and report.segments == []


def test_segments_cover_the_whole_session() -> None:
    """The last segment ends one frame after its last frame, as every other ends where the next
    begins: the idle minutes the benches divide by came out a frame short per script."""
    from services.demo_report import segments_from_labels

    labels = np.array([-1] * 10 + [0] * 6 + [-1] * 4)  # 20 frames at 5 fps = 4.0 s
    segs = segments_from_labels(labels, 5.0)
    assert [(s.expected, s.onset_s, s.end_s) for s in segs] == [
        (None, 0.0, 2.0),
        ("cut", 2.0, 3.2),
        (None, 3.2, 4.0),
    ]
    assert sum(s.end_s - s.onset_s for s in segs) == pytest.approx(4.0)


def test_executing_through_an_idle_stretch_is_a_false_command() -> None:
    """Counting starts alone passed a robot that never stopped: stab from 3.8 s on through the
    8-11 s idle stretch, cut from 11.6 s on through the final one, started nothing during idle."""
    rep = score(report_observations(REPORT_LABELS), report_states([(3.8, "stab"), (11.6, "cut")], 19.0))
    assert [s.overrun for s in rep.segments] == [False, False, True, False, True]
    assert rep.segments[2].stop_delay_s == pytest.approx(3.6, abs=0.03)  # stab ran until cut began
    assert rep.segments[4].stop_delay_s == pytest.approx(3.0, abs=0.03)  # still executing at the end
    assert rep.idle_overruns == 2 and rep.false_commands == 2 and not rep.ok
    js = rep.to_json()
    assert set(js) == {"segments", "false_commands", "ok"} and js["false_commands"] == 2 and not js["ok"]
    assert js["segments"][2]["overrun"] and js["segments"][2]["stop_delay_s"] == pytest.approx(3.6, abs=0.03)
    assert "kept executing into idle" in rep.table()


def test_stopping_within_the_grace_is_fine_and_later_is_not() -> None:
    just_in = 8.0 + IDLE_STOP_GRACE_S - 0.1
    rep = score(
        report_observations(REPORT_LABELS),
        report_states([(3.8, "stab"), (just_in, None), (11.6, "cut"), (17.0, None)], 19.0),
    )
    assert rep.ok and rep.false_commands == 0
    assert rep.segments[2].stop_delay_s == pytest.approx(IDLE_STOP_GRACE_S - 0.1, abs=0.03)
    too_late = 8.0 + IDLE_STOP_GRACE_S + 0.2
    rep = score(
        report_observations(REPORT_LABELS),
        report_states([(3.8, "stab"), (too_late, None), (11.6, "cut"), (17.0, None)], 19.0),
    )
    assert rep.segments[2].overrun and rep.false_commands == 1 and not rep.ok


def test_a_recording_that_ends_within_the_grace_cannot_tell() -> None:
    """States that stop before the grace is over (the demo records a short tail) prove nothing."""
    rep = score(
        report_observations(REPORT_LABELS),
        report_states([(3.8, "stab"), (9.0, None), (11.6, "cut")], 16.0 + IDLE_STOP_GRACE_S / 2),
    )
    assert rep.segments[4].stop_delay_s is None and not rep.segments[4].overrun and rep.ok


def test_a_short_idle_between_two_actions_is_no_overrun() -> None:
    """The synthetic operator labels ~0.7 s between two actions idle: the robot rightly kept
    cutting until stab was recognised, 2.2 s after that short stretch's onset, and the run failed."""
    labels = [-1] * 60 + [0] * 100 + [-1] * 14 + [1] * 100 + [-1] * 60  # idle, cut, 0.7 s, stab, idle
    rep = score(
        report_observations(labels), report_states([(4.2, "cut"), (10.2, "stab"), (15.0, None)], 17.0)
    )
    short = rep.segments[2]
    assert short.expected is None and short.end_s - short.onset_s < IDLE_STOP_GRACE_S
    assert not short.overrun and rep.false_commands == 0 and rep.ok
