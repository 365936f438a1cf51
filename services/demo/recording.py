"""What the demo's own client records of a run, and the live line it prints from it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.demo_report import ObservationSample, RecognitionSample, StateSample


def truth(obs) -> str:
    """The scripted action of the operator's latest frame, for the live line."""
    from shared.schemas import ACTION_CLASSES

    if obs is None or obs.truth is None:
        return "-"
    return ACTION_CLASSES[obs.truth] if obs.truth >= 0 else "idle"


def live_line(elapsed: float, rec, state, truth: str) -> str:
    from services.operator_side.service import fsm_text, recognition_text

    r, fsm = recognition_text(rec), fsm_text(rec)
    robot = "-" if state is None else f"{state.mode}{' ' + state.executing if state.executing else ''}"
    lat = f"{(rec.time - rec.frame_time) * 1e3:5.1f} ms" if rec is not None else "-"
    return f"t={elapsed:5.1f}s operator={truth:5s} | {r} | fsm {fsm} | robot {robot} | capture->recognition {lat}"


#: The demo's subscriptions whose messages are recorded, by their key in `DemoRun`'s `subs`.
RECORDED = ("obs", "rec", "state", "cmd")


@dataclass
class Recording:
    """What the demo's own client received during a run, scored once the fleet has stopped.

    Only what scoring, the timeline figure and the summary read is kept, as small samples built
    on receipt (services/demo_report.py: StateSample...); commands are only counted. Keeping every
    decoded message grew the demo by ~19 MB a minute (a RobotState is ~4.3 kB decoded, at the
    robot's state rate). `close()` ends the recording while messages keep coming (--keep-console
    after the script's end): they are counted, no longer kept."""

    observations: list[ObservationSample] = field(default_factory=list)
    recognitions: list[RecognitionSample] = field(default_factory=list)
    states: list[StateSample] = field(default_factory=list)
    seen: dict[str, int] = field(default_factory=lambda: dict.fromkeys(RECORDED, 0))
    cut_short: bool = False  # --max-duration ended the run before the operator's source did
    closed: bool = False

    def add(self, key: str, messages: list) -> None:
        """Record the messages just drained from the `key` subscription (see RECORDED)."""
        from services.demo_report import observation_sample, recognition_sample, state_sample

        self.seen[key] += len(messages)
        if self.closed or key == "cmd":
            return
        if key == "obs":
            self.observations.extend(map(observation_sample, messages))
        elif key == "rec":
            self.recognitions.extend(map(recognition_sample, messages))
        elif key == "state":
            self.states.extend(map(state_sample, messages))
        else:
            raise KeyError(key)

    def close(self) -> None:
        self.closed = True
