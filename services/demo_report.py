"""Scoring and plotting of a teleoperation run: which action the robot executed for each scripted
segment, how long after the segment's onset, and whether anything moved during idle stretches.

Pure functions over recorded messages, so the demo, the system tests and bench/e2e.py share them.
They read only a few fields of each message: the demo records those as samples (`StateSample`...,
built on receipt), and scoring or plotting the samples gives what the messages give.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from shared.files import save_figure
from shared.schemas import ACTION_CLASSES, Observation, Recognition, RobotState

#: A robot start up to this long before an action segment's onset counts for that segment: the
#: synthetic operator labels the transition into an action as idle, yet its motion is already there.
LEAD_TOLERANCE_S = 1.0

#: How long after an idle segment's onset the robot may still be executing the action before it.
#: Stopping takes the moving window's lag (idle frames must first outvote the action's in the
#: N_w = 40 window, and the synthetic operator's motion fades out over the first frames labelled
#: idle), then K = 5 idle recognitions in a row (0.25 s at 20 fps) before the FSM holds, then the
#: command's trip to the robot, whose mode leaves "executing" as soon as the hold arrives (it
#: decelerates in mode "hold"). Measured with `teleop demo --json` on the 2-core dev machine, 4
#: idle stretches after an action per run: 0.56-0.96 s (seed 0), 0.32-0.72 s (seed 1), and
#: 0.85-1.09 s with the system test's impairment (150 ms +- 30 ms, 5 % loss on the observation
#: and command links). 2 s leaves about 1 s for a loaded machine and stays under the demo's
#: shortest idle stretch (2.5 s), so a robot that executes through a whole one is caught.
IDLE_STOP_GRACE_S = 2.0

#: The graph nodes the timeline figure plots (docs/actions.md order): the right index finger, the object.
PLOTTED_NODES = (5, 7)


class ObservationSample(NamedTuple):
    """What scoring and the timeline read of an Observation. The demo keeps one per frame for the
    whole run: a decoded message (arrays, timings, a payload buffer) is several times bigger."""

    seq: int
    frame_time: float
    truth: int | None
    plotted: np.ndarray  # nodes[PLOTTED_NODES]: (2, 2) x,y, a copy, not a view of the payload


class RecognitionSample(NamedTuple):
    """What the timeline reads of a Recognition."""

    seq: int
    frame_time: float
    label: str | None


class StateSample(NamedTuple):
    """What scoring and the timeline read of a RobotState: ~0.3 kB instead of the ~4.3 kB decoded
    message, which the demo used to keep at the robot's state rate (~13 MB a minute)."""

    time: float
    mode: str
    executing: str | None
    started_time: float | None
    endpoint_position: tuple[float, float, float]


ObservationLike = Observation | ObservationSample
RecognitionLike = Recognition | RecognitionSample
StateLike = RobotState | StateSample


def _name(text: str | None) -> str | None:
    # a decoded string is a new object per message; the few names there are are shared instead
    return None if text is None else sys.intern(text)


def observation_sample(o: ObservationLike) -> ObservationSample:
    if isinstance(o, ObservationSample):
        return o
    # fancy indexing copies: the sample keeps no reference to the message's payload buffer
    return ObservationSample(o.seq, o.frame_time, o.truth, o.nodes[list(PLOTTED_NODES)])


def recognition_sample(r: RecognitionLike) -> RecognitionSample:
    if isinstance(r, RecognitionSample):
        return r
    return RecognitionSample(r.seq, r.frame_time, _name(r.label))


def state_sample(s: StateLike) -> StateSample:
    if isinstance(s, StateSample):
        return s
    x, y, z = (float(v) for v in s.endpoint_position)
    return StateSample(s.time, sys.intern(s.mode), _name(s.executing), s.started_time, (x, y, z))


@dataclass
class Segment:
    expected: str | None
    onset_s: float
    end_s: float
    executed: list[str] = field(default_factory=list)
    delay_s: float | None = None
    # idle segments only: how long after the onset the robot stopped the action it was executing
    # (None: nothing to stop, or the recording ended too soon to tell), and whether that was
    # later than the grace (the robot kept executing into the idle stretch)
    stop_delay_s: float | None = None
    overrun: bool = False


@dataclass
class Start:
    action: str
    time_s: float


@dataclass
class Report:
    segments: list[Segment]
    starts: list[Start]
    false_commands: int
    ok: bool
    t0: float
    idle_overruns: int = 0  # idle segments the robot executed into past the grace; in false_commands

    def to_json(self) -> dict:
        return {
            "segments": [
                {
                    "expected": s.expected,
                    "executed": s.executed,
                    "onset_s": round(s.onset_s, 3),
                    "end_s": round(s.end_s, 3),
                    "delay_s": None if s.delay_s is None else round(s.delay_s, 3),
                    "stop_delay_s": None if s.stop_delay_s is None else round(s.stop_delay_s, 3),
                    "overrun": s.overrun,
                }
                for s in self.segments
            ],
            "false_commands": self.false_commands,
            "ok": self.ok,
        }

    def table(self) -> str:
        lines = [
            "segment  expected  onset_s  executed            delay_s  stopped_s",
            "-------  --------  -------  ------------------  -------  ---------",
        ]
        for i, s in enumerate(self.segments):
            exp = s.expected or "(idle)"
            ex = ",".join(s.executed) or "-"
            delay = f"{s.delay_s:7.2f}" if s.delay_s is not None else "      -"
            stop = f"{s.stop_delay_s:9.2f}" if s.stop_delay_s is not None else "        -"
            if s.overrun:
                stop += "  kept executing into idle"
            lines.append(f"{i:7d}  {exp:8s}  {s.onset_s:7.2f}  {ex:18s}  {delay}  {stop}".rstrip())
        overruns = f" ({self.idle_overruns} kept executing into idle)" if self.idle_overruns else ""
        lines.append(
            f"false commands: {self.false_commands}{overruns}   result: {'OK' if self.ok else 'FAILED'}"
        )
        return "\n".join(lines)


def segments_from_observations(observations: Sequence[ObservationLike]) -> tuple[list[Segment], float]:
    """Contiguous runs of the ground-truth label (idle = -1 or None); times relative to the first frame."""
    obs = sorted((o for o in observations if o.truth is not None), key=lambda o: o.seq)
    if not obs:
        return [], 0.0
    t0 = obs[0].frame_time
    return _segments([o.frame_time - t0 for o in obs], [int(o.truth) for o in obs]), t0  # type: ignore[arg-type]


def _segments(times: list[float], labels: list[int]) -> list[Segment]:
    """Contiguous runs of `labels` (negative = idle) at `times`, each ending where the next begins;
    the last ends one frame period (the median step) after its last frame, not at it."""
    segments: list[Segment] = []
    current: int | None = None
    for t, raw in zip(times, labels, strict=True):
        label = raw if raw >= 0 else -1
        if not segments or label != current:
            if segments:
                segments[-1].end_s = t
            segments.append(Segment(ACTION_CLASSES[label] if label >= 0 else None, t, t))
            current = label
    if segments:
        step = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
        segments[-1].end_s = times[-1] + step
    return segments


def _executing(s: StateLike) -> str | None:
    """The recognised action the robot is executing in this state (API motions are not one)."""
    action = s.executing if s.mode == "executing" else None
    return action if action in ACTION_CLASSES else None


def robot_starts(states: Sequence[StateLike], t0: float) -> list[Start]:
    """Each time the robot began a trajectory of a different action than the one before."""
    starts: list[Start] = []
    previous: str | None = None
    for s in sorted(states, key=lambda s: s.time):
        action = _executing(s)
        if action is not None and action != previous:
            when = s.started_time if s.started_time is not None else s.time
            starts.append(Start(action, when - t0))
        previous = action
    return starts


def mark_idle_overruns(
    segments: list[Segment], states: Sequence[StateLike], t0: float, grace_s: float = IDLE_STOP_GRACE_S
) -> int:
    """Set each idle segment's stop delay and overrun flag; returns the number of overruns.

    Starts alone miss a robot that never stops: one that executes the previous action through a
    whole idle stretch starts nothing there. The action executing at an idle segment's onset must
    end (hold, or the next action's start) within `grace_s`; a robot still executing it then
    counts as a command during idle."""
    timed = sorted(((s.time - t0, _executing(s)) for s in states), key=lambda p: p[0])
    overruns = 0
    for seg in segments:
        if seg.expected is not None or seg.end_s - seg.onset_s <= grace_s:
            # an idle stretch no longer than the grace (the synthetic operator's ~0.7 s between
            # two actions) cannot tell a robot that never holds from one that switches in time
            continue
        before = [a for t, a in timed if t <= seg.onset_s]
        carried = before[-1] if before else None
        if carried is None:
            continue  # nothing was executing when the idle stretch began
        after = [(t, a) for t, a in timed if t > seg.onset_s]
        stopped = next((t for t, a in after if a != carried), None)
        if stopped is not None:
            seg.stop_delay_s = stopped - seg.onset_s
        elif after and after[-1][0] - seg.onset_s > grace_s:
            seg.stop_delay_s = after[-1][0] - seg.onset_s  # never stopped while recorded: at least this
        # (a recording that ends within the grace cannot tell: no stop delay, no overrun)
        if seg.stop_delay_s is not None and seg.stop_delay_s > grace_s:
            seg.overrun = True
            overruns += 1
    return overruns


def segments_from_labels(labels: np.ndarray, fps: float) -> list[Segment]:
    """The same segments as `segments_from_observations`, from a session's per-frame labels."""
    return _segments([i / fps for i in range(len(labels))], np.asarray(labels).tolist())


def score(
    observations: Sequence[ObservationLike], states: Sequence[StateLike], grace_s: float = IDLE_STOP_GRACE_S
) -> Report:
    """Starts attributed to segments (`score_starts`), plus idle stretches the robot executed into
    (`mark_idle_overruns`): each such stretch is a false command and fails the run."""
    segments, t0 = segments_from_observations(observations)
    report = score_starts(segments, robot_starts(states, t0), t0)
    report.idle_overruns = mark_idle_overruns(report.segments, states, t0, grace_s)
    if report.idle_overruns:
        report.false_commands += report.idle_overruns
        report.ok = False
    return report


def score_starts(segments: list[Segment], starts: list[Start], t0: float = 0.0) -> Report:
    """Attribute each robot start to the segment it fell in (or the action just ahead of it)."""
    false_commands = 0
    if not segments:  # nothing scripted to compare with (no truth came): every start is unasked for
        return Report(segments, starts, len(starts), False, t0)
    for st in starts:
        target = None
        for i, seg in enumerate(segments):
            if (
                seg.onset_s
                <= st.time_s
                < (segments[i + 1].onset_s if i + 1 < len(segments) else float("inf"))
            ):
                target = i
                break
        if target is None:
            target = 0
        seg = segments[target]
        nxt = segments[target + 1] if target + 1 < len(segments) else None
        if (
            seg.expected is None
            and nxt is not None
            and nxt.expected == st.action
            and nxt.onset_s - st.time_s <= LEAD_TOLERANCE_S
        ):
            seg = nxt
        if seg.expected is None:
            false_commands += 1
            seg.executed.append(st.action)
            continue
        seg.executed.append(st.action)
        if st.action != seg.expected:
            false_commands += 1
        elif seg.delay_s is None:
            seg.delay_s = st.time_s - seg.onset_s
    action_segments = [s for s in segments if s.expected is not None]
    # A session of idle and non-actions only (what must never move the robot) passes when nothing
    # started; with no segments at all (no truth arrived) the early return above fails the run.
    ok = (
        (bool(action_segments) or not starts)
        and false_commands == 0
        and all(s.executed and all(a == s.expected for a in s.executed) for s in action_segments)
    )
    return Report(segments, starts, false_commands, ok, t0)


def plot_timeline(
    path: str,
    observations: Sequence[ObservationLike],
    recognitions: Sequence[RecognitionLike],
    states: Sequence[StateLike],
    report: Report,
    title: str = "teleoperation run",
) -> None:
    """The paper's teleoperation figure: finger/object coordinates, recognised vs executed, endpoint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = report.t0
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, gridspec_kw={"height_ratios": [2, 1.4, 2]})
    obs = sorted(map(observation_sample, observations), key=lambda o: o.seq)
    if obs:
        t = np.array([o.frame_time - t0 for o in obs])
        nodes = np.stack([o.plotted for o in obs])  # (frames, PLOTTED_NODES, x/y)
        for node, name, style in ((0, "pos20", "-"), (1, "obj", "--")):
            axes[0].plot(t, nodes[:, node, 0], style, label=f"$x_{{{name}}}$", lw=1)
            axes[0].plot(t, nodes[:, node, 1], style, label=f"$y_{{{name}}}$", lw=1)
    axes[0].set_ylabel("normalised\ncoordinates")
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    names = ["idle", *ACTION_CLASSES]
    ymap = {n: i for i, n in enumerate(names)}
    recs = sorted(map(recognition_sample, recognitions), key=lambda r: r.seq)
    if recs:
        axes[1].plot(
            [r.frame_time - t0 for r in recs],
            [ymap.get(r.label or "idle", 0) for r in recs],
            ".",
            ms=2.5,
            label="recognised",
            color="tab:blue",
        )
    sts = sorted(map(state_sample, states), key=lambda s: s.time)
    if sts:
        axes[1].step(
            [s.time - t0 for s in sts],
            [ymap.get(s.executing if s.mode == "executing" and s.executing else "idle", 0) for s in sts],
            where="post",
            label="executed",
            color="tab:red",
            lw=1.5,
        )
        ep = np.stack([s.endpoint_position for s in sts])
        ts = np.array([s.time - t0 for s in sts])
        for i, n in enumerate("xyz"):
            axes[2].plot(ts, ep[:, i], label=f"${n}_r$", lw=1)
    for seg in report.segments:
        if seg.expected is not None:
            for ax in axes:
                ax.axvspan(seg.onset_s, seg.end_s, color="0.92", zorder=0)
            axes[1].text(seg.onset_s, len(names) - 0.4, seg.expected, fontsize=8, va="top")
    axes[1].set_yticks(range(len(names)), names)
    axes[1].set_ylim(-0.5, len(names) - 0.2)
    axes[1].legend(loc="lower right", fontsize=8)
    axes[2].set_ylabel("endpoint (m)")
    axes[2].legend(loc="upper right", ncol=3, fontsize=8)
    axes[2].set_xlabel("time since the first frame (s)")
    if obs:
        axes[2].set_xlim(-1.0, obs[-1].frame_time - t0 + 1.0)
    axes[0].set_title(f"{title} — {'OK' if report.ok else 'FAILED'}, false commands {report.false_commands}")
    fig.tight_layout()
    try:
        # whole or absent: a Ctrl-C in the demo skips the figure, and must not leave half a PNG
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


__all__ = [
    "Report",
    "Segment",
    "Start",
    "IDLE_STOP_GRACE_S",
    "ObservationSample",
    "RecognitionSample",
    "StateSample",
    "asdict",
    "mark_idle_overruns",
    "observation_sample",
    "plot_timeline",
    "recognition_sample",
    "robot_starts",
    "score",
    "segments_from_observations",
    "state_sample",
]
