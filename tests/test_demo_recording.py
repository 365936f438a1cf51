"""What `teleop demo` records of a run: small samples of the messages, scored and plotted exactly
as the messages themselves, and nothing kept once a --keep-console run's script has ended.

The demo kept every decoded message for the whole run and grew by ~19 MB a minute (a RobotState
is ~4.3 kB decoded, at the robot's state rate), for as long as --keep-console kept it running."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from services.demo.recording import Recording
from services.demo_report import observation_sample, plot_timeline, score, state_sample
from shared import codec
from shared.schemas import Observation, Recognition, RobotState
from tests.helpers import REPORT_FPS, REPORT_LABELS, report_states

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def _wire(messages: list) -> list:
    """The messages as the demo's subscriber has them: encoded, then decoded (arrays that are
    views of the payload, fresh strings)."""
    return [codec.decode(codec.encode(m), type(m)) for m in messages]


def _observations(labels: list[int], seed: int = 0) -> list[Observation]:
    rng = np.random.default_rng(seed)
    return [
        Observation(
            session="s",
            seq=i,
            frame_time=100.0 + i / REPORT_FPS,
            nodes=rng.random((8, 2), dtype=np.float32),
            confidence=rng.random(8, dtype=np.float32),
            source="synthetic",
            timings_ms={"pose": 3.1, "detector": 7.4},
            truth=lab,
        )
        for i, lab in enumerate(labels)
    ]


def _recognitions(labels: list[int]) -> list[Recognition]:
    names = ["cut", "stab", "flip", "push"]
    return [
        Recognition(
            session="s",
            seq=i,
            frame_time=100.0 + i / REPORT_FPS,
            time=100.02 + i / REPORT_FPS,
            classes=[*names, "idle"],
            probabilities=np.full(5, 0.2, np.float32),
            label=None if i < 40 else (names[lab] if lab >= 0 else "idle"),
            window_fill=min(1.0, (i + 1) / 40),
            window_size=40,
        )
        for i, lab in enumerate(labels)
    ]


def _robot_states(timeline: list[tuple[float, str | None]], end: float) -> list[RobotState]:
    """`_states`, filled in as the robot's are: 7 joints, orientation, sponge, counters."""
    rng = np.random.default_rng(1)
    return [
        s.model_copy(
            update={
                "joint_names": JOINTS,
                "positions": rng.random(7),
                "velocities": rng.random(7),
                "efforts": rng.random(7),
                "endpoint_position": rng.random(3),
                "sponge_position": rng.random(3),
                "progress": 0.5,
                "last_command_id": 12,
                "last_command_origin": "recognizer",
                "counters": {f"counter_{k}": k for k in range(15)},
            }
        )
        for s in report_states(timeline, end)
    ]


RUNS = {
    "correct": [(4.2, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)],
    "false_and_wrong": [(1.0, "push"), (2.0, None), (4.2, "flip"), (9.0, None), (12.5, "cut")],
    "overruns": [(3.8, "stab"), (11.6, "cut")],
}


def _recorded(observations: list, states: list, recognitions: list | None = None) -> Recording:
    """The demo's recording of these messages, received off the wire."""
    rec = Recording()
    rec.add("obs", _wire(observations))
    rec.add("rec", _wire(recognitions or []))
    rec.add("state", _wire(states))
    return rec


@pytest.mark.parametrize("run", sorted(RUNS))
def test_the_recorded_samples_score_as_the_messages(run: str) -> None:
    """Same Report (segments, starts, delays, stop delays, overruns, verdict) from the demo's
    recording as from the decoded messages it was built from."""
    observations, states = _wire(_observations(REPORT_LABELS)), _wire(_robot_states(RUNS[run], 19.0))
    rec = _recorded(observations, states)
    assert len(rec.observations) == len(observations) and len(rec.states) == len(states)
    old, new = score(observations, states), score(rec.observations, rec.states)
    assert new == old
    assert new.to_json() == old.to_json() and new.table() == old.table()


def test_api_motions_are_scored_the_same_from_samples() -> None:
    states = report_states([(4.2, "stab"), (9.0, None), (12.5, "cut"), (17.0, None)], 19.0)
    for s in states:
        if 9.5 <= s.time - 100.0 < 10.5:
            s.executing, s.mode, s.started_time = "api:set_joint_positions", "executing", 109.5
    observations = _observations(REPORT_LABELS)
    rec = _recorded(observations, states)
    assert score(rec.observations, rec.states) == score(observations, states)


@pytest.mark.filterwarnings("ignore:No artists with labels")
def test_the_timeline_of_the_samples_is_the_figure_of_the_messages(tmp_path) -> None:
    observations = _wire(_observations(REPORT_LABELS))
    recognitions = _wire(_recognitions(REPORT_LABELS))
    states = _wire(_robot_states(RUNS["correct"], 19.0))
    rec = _recorded(observations, states, recognitions)
    report = score(observations, states)
    plot_timeline(str(tmp_path / "old.png"), observations, recognitions, states, report)
    plot_timeline(str(tmp_path / "new.png"), rec.observations, rec.recognitions, rec.states, report)
    assert (tmp_path / "new.png").read_bytes() == (tmp_path / "old.png").read_bytes()


def test_a_sample_keeps_no_part_of_the_message() -> None:
    """A view of the decoded payload's nodes would keep the whole payload buffer alive."""
    (obs,) = _wire(_observations([1]))
    (state,) = _wire(_robot_states([(0.0, "stab")], 0.01))
    sample = observation_sample(obs)
    assert not np.shares_memory(sample.plotted, obs.nodes)
    np.testing.assert_array_equal(sample.plotted, obs.nodes[[5, 7]])
    st = state_sample(state)
    assert st.endpoint_position == tuple(state.endpoint_position.tolist())
    assert all(type(v) is float for v in st.endpoint_position)


def test_a_recorded_robot_state_costs_a_tenth_of_the_decoded_message() -> None:
    """Kept as decoded messages, 1000 states (20 s at 50 Hz) took ~4.2 MB; as samples ~0.26 MB."""
    payloads = [codec.encode(s) for s in _robot_states(RUNS["correct"], 20.0)]
    rec = Recording()
    tracemalloc.start()
    try:
        for p in payloads:  # as the demo's loop: decoded, recorded, the message dropped
            rec.add("state", [codec.decode(p, RobotState)])
        kept, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(rec.states) == len(payloads) >= 1000
    assert kept / len(payloads) < 600, f"{kept / len(payloads):.0f} bytes kept per state"


def test_a_closed_recording_keeps_nothing_more_but_counts() -> None:
    """--keep-console: the services keep running after the script (and its --tail-s), for as long
    as --max-duration allows; what arrives then is counted for the summary line, not kept."""
    states = _robot_states(RUNS["correct"], 19.0)
    observations = _observations(REPORT_LABELS)
    rec = _recorded(observations, states)
    rec.add("cmd", [object()] * 3)  # commands are only counted
    rec.close()
    for _ in range(20):
        rec.add("state", states[:500])
        rec.add("obs", observations[:100])
        rec.add("rec", _recognitions([0] * 5))
    assert (len(rec.observations), len(rec.recognitions), len(rec.states)) == (
        len(REPORT_LABELS),
        0,
        len(states),
    )
    assert rec.seen == {
        "obs": len(REPORT_LABELS) + 2000,
        "rec": 100,
        "state": len(states) + 10_000,
        "cmd": 3,
    }
    assert score(rec.observations, rec.states) == score(observations, states)
