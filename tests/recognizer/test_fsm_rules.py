"""The FSM's stated boundaries: half idle, K idle in a row, the floor itself, what the
transition frame reports, and weak votes for the running action breaking a hold run."""

from __future__ import annotations

from tests.helpers import run_fsm


def test_weak_votes_for_the_running_action_interrupt_a_hold_streak() -> None:
    # 15 uncertain, one weak vote for the running flip, 15 uncertain: no run reaches uncertain_hold=20
    fsm, out = run_fsm(["flip"] * 5 + [("cut", 0.3)] * 15 + [("flip", 0.2)] + [("cut", 0.3)] * 15)
    assert set(out[4:]) == {"flip"} and [t.after for t in fsm.transitions] == ["flip"]


def test_a_confidence_equal_to_the_floor_is_confident() -> None:
    _, out = run_fsm([("cut", 0.6)] * 5, floor=0.6)
    assert out[-1] == "cut"


def test_exactly_half_idle_after_k_frames_holds() -> None:
    u = ("push", 0.2)
    fsm, out = run_fsm(["cut"] * 5 + [u, "idle", u, "idle", u, "idle"])
    assert out[-2] == "cut" and out[-1] == "hold" and "(3 idle)" in fsm.transitions[-1].reason


def test_idle_votes_that_are_not_in_a_row_do_not_make_the_idle_streak() -> None:
    u = ("push", 0.2)
    _, out = run_fsm(["cut"] * 5 + [u] * 10 + ["idle", u] * 4 + ["idle"])  # 19 frames, 5 idle, none in a row
    assert out[-1] == "cut"


def test_the_hold_frame_reports_state_hold() -> None:
    fsm = run_fsm(["cut"] * 5 + [("push", 0.5)] * 10 + ["idle"] * 4, floor=0.8)[0]
    d = fsm.step("idle", 0.9, 19 * 0.05)  # the 5th idle in a row, one frame on
    assert d.desired == "hold" and d.state == "hold" and d.candidate is None


def test_the_start_frame_reports_state_executing() -> None:
    from services.recognizer.fsm import ActionFSM, FSMConfig

    fsm = ActionFSM(FSMConfig(k=5, confidence_floor=0.6))
    for i in range(5):
        d = fsm.step("cut", 0.9, i * 0.05)
    assert d.desired == "cut" and d.state == "executing" and d.candidate is None
