"""Demo scoring rules: a restart of the same action in idle, a start long before its onset, API
motions, the first start's delay, a run with no action segments."""

from __future__ import annotations

from services.demo_report import score
from tests.helpers import REPORT_LABELS, report_observations, report_states


def test_restarting_the_same_action_during_idle_is_a_false_command() -> None:
    # stab in its segment (3-8 s), holds at 9 s, stab again at 10 s in the idle 8-11 s stretch
    states = report_states(
        [(4.2, "stab"), (9.0, None), (10.0, "stab"), (10.5, None), (12.5, "cut"), (17.0, None)], 19.0
    )
    rep = score(report_observations(REPORT_LABELS), states)
    assert rep.false_commands == 1 and not rep.ok


def test_a_start_long_before_the_onset_is_a_false_command() -> None:
    # stab's segment begins at 3.0 s; a stab at 1.0 s is 2 s early, beyond LEAD_TOLERANCE_S
    rep = score(
        report_observations(REPORT_LABELS),
        report_states([(1.0, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0),
    )
    assert rep.false_commands == 1 and not rep.ok


def test_api_motions_are_not_action_starts() -> None:
    states = report_states([(4.2, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0)
    for s in states:
        if 9.5 <= s.time - 100.0 < 10.5:  # someone drives the arm over the API during idle
            s.executing, s.mode, s.started_time = "api:set_joint_positions", "executing", 109.5
    rep = score(report_observations(REPORT_LABELS), states)
    assert rep.false_commands == 0 and rep.ok and all(st.action in ("stab", "cut") for st in rep.starts)


def test_the_delay_is_the_first_start_of_the_segment() -> None:
    states = report_states(
        [(4.2, "stab"), (5.0, None), (6.0, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0
    )
    rep = score(report_observations(REPORT_LABELS), states)
    assert abs(rep.segments[1].delay_s - 1.2) < 0.03


def test_a_run_with_no_action_segments_passes_only_when_nothing_moved() -> None:
    """A non-action session (waving, drinking: labels -1) is what must never move the robot: it
    passes when nothing started (it used to fail for having no action to score), and any start
    in it is a false command."""
    rep = score(report_observations([-1] * 200), report_states([], 10.0))
    assert rep.ok and rep.false_commands == 0
    rep = score(report_observations([-1] * 200), report_states([(4.0, "stab"), (5.0, None)], 10.0))
    assert not rep.ok and rep.false_commands >= 1
    rep = score(report_observations([]), report_states([], 10.0))
    assert not rep.ok  # no truth at all: nothing to say the run was a pass
