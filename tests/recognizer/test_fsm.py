"""The FSM on scripted label streams: the paper's K-in-a-row rule and the hold extensions."""

from __future__ import annotations

import pytest

from services.recognizer.fsm import ActionFSM, FSMConfig
from tests.helpers import run_fsm


def test_needs_k_in_a_row_to_execute() -> None:
    fsm, out = run_fsm(["cut"] * 4)
    assert out == ["hold"] * 4
    fsm, out = run_fsm(["cut"] * 5)
    assert out[-1] == "cut" and out[:4] == ["hold"] * 4
    assert fsm.transitions[-1].reason == "cut recognised 5 times in a row"


def test_inconsistent_predictions_are_ignored_while_idle() -> None:
    _, out = run_fsm(["cut", "stab", "cut", "cut", "flip", "cut", "cut", "cut", "cut", "push"] * 3)
    assert set(out) == {"hold"}


def test_switch_only_after_k_consistent_new_predictions() -> None:
    labels = ["cut"] * 5 + ["stab"] * 3 + ["cut"] + ["stab"] * 4 + ["stab"]
    fsm, out = run_fsm(labels)
    assert out[4] == "cut"
    assert all(o == "cut" for o in out[4:13]), "a short burst of stab must not switch"
    assert out[13] == "stab"
    assert [t.after for t in fsm.transitions] == ["cut", "stab"]


def test_misclassification_burst_does_not_interrupt_execution() -> None:
    labels = ["push"] * 6 + ["flip", "flip", "cut", "flip", "idle", "flip"] + ["push"] * 5
    _, out = run_fsm(labels)
    assert all(o == "push" for o in out[4:])


def test_idle_k_times_leads_to_hold() -> None:
    fsm, out = run_fsm(["stab"] * 5 + ["idle"] * 5)
    assert out[4] == "stab" and out[8] == "stab" and out[9] == "hold"
    assert fsm.decision().state == "hold"
    assert "idle recognised 5 times" in fsm.transitions[-1].reason


def test_confidence_floor() -> None:
    # confident cut never reached 5 in a row: the low-confidence ones break the streak
    _, out = run_fsm([("cut", 0.9), ("cut", 0.9), ("cut", 0.3), ("cut", 0.9), ("cut", 0.9), ("cut", 0.9)])
    assert set(out) == {"hold"}
    # while executing, low-confidence votes for other actions are ignored for a while (the model
    # unsure mid-action), and mean "no confident action" -> hold once they last uncertain_hold frames
    fsm, out = run_fsm(["flip"] * 5 + [("push", 0.2)] * 2 + [("cut", 0.3)] * 18)
    assert set(out[4:-1]) == {"flip"}
    assert out[-1] == "hold" and "no confident action recognised 20 times" in fsm.transitions[-1].reason
    # ... but weak votes for the running action keep it running (that they also break a hold
    # run is test_fsm_rules.py's: 4 + 1 + 4 uncertain frames here hold neither way)
    fsm, out = run_fsm(["flip"] * 5 + [("flip", 0.3)] * 10)
    assert set(out[4:]) == {"flip"} and [t.after for t in fsm.transitions] == ["flip"]


def test_low_confidence_and_idle_together_count_towards_hold() -> None:
    fsm, out = run_fsm(["cut"] * 5 + ["idle", ("stab", 0.1), "idle", ("push", 0.2), "idle"])
    assert out[-1] == "hold" and "(3 idle)" in fsm.transitions[-1].reason
    # mostly uncertain with a little idle: not yet a stop after K frames
    _, out = run_fsm(["cut"] * 5 + [("stab", 0.1), ("push", 0.2), "idle", ("push", 0.2), ("stab", 0.1)])
    assert out[-1] == "cut"


def test_uncertain_hold_must_not_be_shorter_than_k() -> None:
    with pytest.raises(ValueError, match="uncertain_hold"):
        FSMConfig(k=5, uncertain_hold=4)


def test_lost_observations_lead_to_hold() -> None:
    fsm = ActionFSM(FSMConfig(k=3, lost_timeout_s=1.0))
    for i in range(3):
        fsm.step("cut", 0.9, i * 0.05)
    assert fsm.decision().desired == "cut"
    assert fsm.step(None, 0.0, 0.5).desired == "cut"  # window not classifiable, but not for long
    assert fsm.tick(1.0) is None
    t = fsm.tick(1.2)
    assert t is not None and fsm.decision().desired == "hold" and "no classifiable observation" in t.reason


def test_k_in_a_row_does_not_span_a_gap_in_the_stream() -> None:
    fsm = ActionFSM(FSMConfig(k=5, lost_timeout_s=1.0))
    for i in range(4):
        fsm.step("cut", 0.9, i * 0.05)
    fsm.tick(2.0)  # observations stopped for longer than lost_timeout_s
    assert fsm.decision().candidate is None
    fsm.step("cut", 0.9, 10.0)
    assert fsm.current is None and fsm.decision().count == 1
    # the same without any tick in between: the gap is seen at the next recognition
    fsm = ActionFSM(FSMConfig(k=5, lost_timeout_s=1.0))
    for i in range(4):
        fsm.step("cut", 0.9, i * 0.05)
    fsm.step("cut", 0.9, 10.0)
    assert fsm.current is None and fsm.decision().count == 1
    for i in range(1, 5):
        fsm.step("cut", 0.9, 10.0 + i * 0.05)
    assert fsm.current == "cut"


def test_a_recognition_after_a_long_gap_holds_first() -> None:
    """Executing, then nothing for longer than lost_timeout_s, then a recognition with no tick in
    between (a replay, or the service's ticker a little late): the robot holds, as tick would
    have made it, instead of carrying on with the action from before the gap."""
    fsm = ActionFSM(FSMConfig(k=3, lost_timeout_s=1.0))
    for i in range(3):
        fsm.step("cut", 0.9, i * 0.05)
    assert fsm.current == "cut"
    d = fsm.step("idle", 0.99, 5.0)
    assert d.desired == "hold" and d.transition is not None and "no classifiable" in d.transition.reason
    d = fsm.step("cut", 0.9, 5.05)  # and the old action must be confirmed K times again
    assert d.desired == "hold" and d.count == 1


def test_idle_while_idle_is_not_a_transition() -> None:
    fsm, out = run_fsm(["idle"] * 20)
    assert set(out) == {"hold"} and fsm.transitions == [] and fsm.decision().state == "idle"


def test_bad_config_and_label() -> None:
    with pytest.raises(ValueError, match="k must be"):
        FSMConfig(k=0)
    with pytest.raises(ValueError, match="unknown label"):
        ActionFSM().step("dance", 1.0, 0.0)


def test_decision_reports_confirmation_progress() -> None:
    fsm = ActionFSM(FSMConfig(k=5))
    for i in range(3):
        d = fsm.step("flip", 0.9, i * 0.05)
    assert (d.state, d.candidate, d.count, d.needed) == ("confirming", "flip", 3, 5)


def test_recognizer_settings_uncertain_hold_follows_k_or_is_refused() -> None:
    from services.recognizer.settings import RecognizerSettings
    from shared.settings import SettingsError, load_settings

    assert RecognizerSettings().uncertain_hold == 20
    assert RecognizerSettings(k=30).uncertain_hold == 30  # unset: never shorter than K
    assert RecognizerSettings(k=5, uncertain_hold_frames=8).uncertain_hold == 8
    with pytest.raises(SettingsError, match=r"uncertain_hold_frames \(3\) must be >= k \(5\)"):
        load_settings(RecognizerSettings, uncertain_hold_frames=3)


def test_the_fsm_default_floor_is_the_services() -> None:
    from services.recognizer.settings import RecognizerSettings

    assert FSMConfig().confidence_floor == RecognizerSettings().confidence_floor


def test_after_a_gap_a_weak_vote_for_the_old_action_is_no_vote() -> None:
    """The floor was applied before the gap's hold: 'cut' at 0.30 still agreed with the cut from
    before the gap and, with K = 1, restarted it at once."""
    fsm = ActionFSM(FSMConfig(k=1, confidence_floor=0.8, lost_timeout_s=1.0))
    fsm.step("cut", 0.9, 0.0)
    assert fsm.current == "cut"
    d = fsm.step("cut", 0.30, 5.0)
    assert d.desired == "hold" and fsm.current is None


def test_k_idle_in_a_row_hold_after_a_stretch_of_uncertainty() -> None:
    """10 uncertain frames then the operator stops: the run was 15 long with 5 idle, under half,
    so hold came only at 10 idle frames (0.25 s more of an unwanted action)."""
    labels = ["cut"] * 5 + [("push", 0.5)] * 10 + ["idle"] * 5
    fsm, out = run_fsm(labels, floor=0.8)
    assert out[4] == "cut" and out[-2] == "cut" and out[-1] == "hold"
    assert fsm.transitions[-1].reason == "idle recognised 5 times in a row (after 10 uncertain)"


def test_a_nan_confidence_is_no_recognition() -> None:
    fsm, out = run_fsm([("cut", float("nan"))] * 6)
    assert out == ["hold"] * 6 and fsm.count == 0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), 1e9])
def test_lost_timeout_must_be_positive_and_bounded(bad: float) -> None:
    with pytest.raises(ValueError, match="lost_timeout_s"):
        FSMConfig(lost_timeout_s=bad)


def test_the_idle_streak_reason_counts_only_the_uncertain_frames() -> None:
    labels = ["cut"] * 5 + ["idle"] + [("push", 0.5)] * 9 + ["idle"] * 5
    fsm, out = run_fsm(labels, floor=0.8)
    assert out[-1] == "hold"
    assert fsm.transitions[-1].reason == "idle recognised 5 times in a row (after 9 uncertain)"


def test_a_mostly_uncertain_hold_run_shows_the_count_it_needs() -> None:
    """Uncertain frames while executing hold only at uncertain_hold: the display said
    'confirming idle (12/5)', a count past what it needed with nothing happening."""
    fsm = ActionFSM(FSMConfig())
    t = 0.0
    for _ in range(5):
        fsm.step("cut", 0.95, t)
        t += 0.05
    for i in range(12):
        d = fsm.step("push", 0.5, t)  # below the floor: no confident action
        t += 0.05
        assert (d.candidate, d.count, d.needed) == ("idle", i + 1, 20) and fsm.current == "cut"
    d = fsm.step("idle", 0.99, t)
    assert d.needed == 20  # 1 idle of 13: still the uncertain rule
    fresh = ActionFSM(FSMConfig())
    for _ in range(5):
        fresh.step("cut", 0.95, t)
    assert fresh.step("idle", 0.99, t).needed == 5  # idle votes: K


def test_hold_k_rides_out_a_short_idle_dip_and_still_stops() -> None:
    """hold_k: a running action stops after that many idle frames, not K; starting still needs K."""
    fsm = ActionFSM(FSMConfig(k=5, confidence_floor=0.6, hold_k=10))
    labels = ["push"] * 5 + ["idle"] * 8 + ["push"] * 3 + ["idle"] * 10
    out = [fsm.step(lab, 0.9, i * 0.05).desired for i, lab in enumerate(labels)]
    assert out[4] == "push" and set(out[4:-1]) == {"push"}, "8 idle frames must not stop it"
    assert out[-1] == "hold" and "idle recognised 10 times in a row" in fsm.transitions[-1].reason
    assert [t.after for t in fsm.transitions] == ["push", "hold"]
    d = ActionFSM(FSMConfig(k=5, hold_k=10))
    for i, lab in enumerate(["cut"] * 5 + ["idle"] * 3):
        dec = d.step(lab, 0.95, i * 0.05)
    assert (dec.candidate, dec.count, dec.needed) == ("idle", 3, 10)
    # the default (None) is K, as before
    _, out = run_fsm(["push"] * 5 + ["idle"] * 5)
    assert out[-1] == "hold"
    with pytest.raises(ValueError, match="hold_k"):
        FSMConfig(k=5, hold_k=21)


def test_recognizer_settings_hold_frames_reach_the_fsm_or_are_refused() -> None:
    from services.recognizer.service import RecognitionPipeline
    from services.recognizer.settings import RecognizerSettings
    from shared.settings import SettingsError, load_settings

    pipe = RecognitionPipeline(RecognizerSettings(hold_frames=12), session="t")
    assert pipe.fsm.config.hold_k == 12
    assert RecognizerSettings().hold == 10 and RecognizerSettings(hold_frames=None).hold == 5
    assert RecognizerSettings(uncertain_hold_frames=8).hold == 8  # the default yields to it
    with pytest.raises(SettingsError, match=r"hold_frames \(25\) must be <= the uncertain hold \(20\)"):
        load_settings(RecognizerSettings, hold_frames=25)
