"""What the robot would do over many random scripted sessions, without the network (in-process).

    .venv/bin/python bench/recognition.py [--scripts 30] [--seed 100] [--checkpoint PATH]
        [--generator planar|3d] [--styles first|all] [--non-action-share 0.3] [--non-action-minutes 10]
        [--lead-in 0.3,1.5] [--min-frames 12]

Each script is `random_script` (idle, then 3-5 random actions with idle stretches), synthesised by
the synthetic operator with its own seed and operator profile, fed frame by frame through the
recognizer's `RecognitionPipeline` (streaming S-ST-GCN, probability smoothing, FSM) exactly as
the service runs it. A robot start is an FSM switch to an action; it is scored with the demo's
rules (`services.demo_report.score_starts`): the right action in each segment, false commands
(any start in an idle stretch or of the wrong action), onset-to-start delay; "repeated" counts the
action segments whose right action was started more than once (the robot did it twice).

Configurations, all in the same run on the same sessions: the paper's FSM (K = 5 on the raw
argmax, no floor, no smoothing) as the baseline, then the service defaults, then any extra
`--config k,floor,smooth` given; with a checkpoint that has a fitted unfamiliar-motion gate, the
service defaults are run again with the gate switched the other way. `--generator 3d` takes the scripts
from the 3D operator (a camera per session) instead of the planar one; `--non-action-share` turns
that share of the rests between actions into non-actions (waving, drinking, ...: starts there are
false commands like any in idle), and `--non-action-minutes` adds sessions of non-actions only,
whose starts are reported per minute of non-action. `--lead-in LO,HI` draws each script's opening
rest from that range instead (an operator who starts before the 2 s window has filled), and
`--min-frames N` adds the service defaults classifying the first windows from N frames
(`RecognizerSettings.min_frames`); the first action's delay is reported on its own. Fast enough (~1 min for 30 scripts) to sweep FSM settings and
compare checkpoints; bench/e2e.py is the same question through the real processes.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.demo_report import Start, score_starts, segments_from_labels  # noqa: E402
from services.operator_side.styles import STYLES  # noqa: E402
from services.operator_side.synthetic import non_action_script, random_script, synthesizer  # noqa: E402
from services.recognizer.service import RecognitionPipeline  # noqa: E402
from services.recognizer.settings import RecognizerSettings  # noqa: E402
from shared.schemas import Observation  # noqa: E402

FPS = 20.0


@dataclass
class Outcome:
    name: str
    scripts: int = 0
    scripts_ok: int = 0
    segments: int = 0
    segments_right: int = 0
    false_commands: int = 0
    # action segments whose right action the robot started more than once (a dip mid-action)
    repeats: int = 0
    idle_minutes: float = 0.0
    delays: list[float] | None = None
    first_delays: list[float] = field(default_factory=list)  # each script's first action segment
    # wrong actions (expected -> started); every other false command was a start in an idle stretch
    wrong: Counter[tuple[str, str]] = field(default_factory=Counter)
    per_action: dict[str, list[float]] = field(default_factory=dict)
    non_action_minutes: float = 0.0
    non_action_starts: int = 0
    # action segments the robot stopped within while the operator still acted (then restarted or not)
    interrupted: int = 0
    stop_delays: list[float] = field(default_factory=list)  # an action segment's end -> the robot stops

    def breakdown(self) -> str:
        idle = self.false_commands - sum(self.wrong.values())
        wrong = ", ".join(f"{e}->{x} {n}" for (e, x), n in self.wrong.most_common())
        per = "  ".join(f"{a} {np.median(d):.2f}" for a, d in sorted(self.per_action.items()) if d)
        return f"{'':28s} false: in idle {idle}, wrong action {wrong or '-'};  median delay: {per}"

    def line(self) -> str:
        d = np.array(self.delays or [np.nan])
        rate = self.false_commands / self.idle_minutes if self.idle_minutes else float("nan")
        text = (
            f"{self.name:28s} scripts ok {self.scripts_ok:3d}/{self.scripts:<3d} "
            f"actions right {self.segments_right:3d}/{self.segments:<3d} "
            f"false {self.false_commands:3d} ({rate:4.2f}/min idle)  repeated {self.repeats:3d}  "
            f"delay median {np.nanmedian(d):4.2f} s  p90 {np.nanpercentile(d, 90):4.2f} s"
        )
        if self.first_delays:
            text += f"  first action {np.median(self.first_delays):4.2f} s (n={len(self.first_delays)})"
        if self.stop_delays:
            text += (
                f"\n{'':28s} stopped mid-action in {self.interrupted} segments; end -> stop median "
                f"{np.median(self.stop_delays):4.2f} s  p90 {np.percentile(self.stop_delays, 90):4.2f} s"
            )
        if self.non_action_minutes:
            per = self.non_action_starts / self.non_action_minutes
            text += f"\n{'':28s} non-action sessions: {self.non_action_starts} starts in {self.non_action_minutes:.1f} min ({per:.2f}/min)"
        return text


def run_script(
    settings: RecognizerSettings, nodes: np.ndarray, stops: list[float] | None = None
) -> list[Start]:
    """The robot starts the FSM makes over `nodes`; the times it stops a running action go to `stops`."""
    pipe = RecognitionPipeline(settings, session="bench")
    starts: list[Start] = []
    previous: str | None = None
    for t in range(len(nodes)):
        obs = Observation(session="bench", seq=t, frame_time=t / FPS, nodes=nodes[t], source="synthetic")
        pipe.push(obs, now=t / FPS)
        current = pipe.fsm.current
        if current is not None and current != previous:
            starts.append(Start(current, t / FPS))
        if current is None and previous is not None and stops is not None:
            stops.append(t / FPS)
        previous = current
    return starts


def score_stops(out: Outcome, segments: list, starts: list[Start], stops: list[float]) -> None:
    """Per action segment the robot executed: did it stop while the operator still acted (after
    its first start there, before the segment's end), and how long after the end did it stop."""
    for i, s in enumerate(segments):
        if s.expected is None or not s.executed:
            continue
        first = min((st.time_s for st in starts if s.onset_s <= st.time_s < s.end_s), default=None)
        if first is not None and any(first < t < s.end_s for t in stops):
            out.interrupted += 1
        following = segments[i + 1] if i + 1 < len(segments) else None
        if following is not None and following.expected is None:  # a rest follows: when did it stop
            after = [t for t in stops if s.end_s <= t < following.end_s]
            if after:
                out.stop_delays.append(after[0] - s.end_s)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scripts", type=int, default=30)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped checkpoint")
    ap.add_argument(
        "--config", action="append", default=[], help="extra FSM config 'k,floor,smooth' (repeatable)"
    )
    ap.add_argument("--verbose", action="store_true", help="print each script's segment table")
    ap.add_argument(
        "--generator", default="planar", choices=["planar", "3d"], help="which synthetic operator"
    )
    ap.add_argument(
        "--styles",
        default=None,
        choices=["first", "all"],
        help="planar: first (each action's first style, the default) or all; 3d: always all",
    )
    ap.add_argument("--non-action-share", type=float, default=0.0, help="share of rests made non-actions")
    ap.add_argument(
        "--non-action-minutes", type=float, default=0.0, help="minutes of non-action-only sessions"
    )
    ap.add_argument(
        "--lead-in",
        default=None,
        help="LO,HI: each script's opening rest drawn from [LO, HI] s (default: random_script's 2-3.5 s)",
    )
    ap.add_argument(
        "--hold-frames",
        type=int,
        default=None,
        help="add the service defaults stopping a running action after this many idle frames",
    )
    ap.add_argument(
        "--min-frames",
        type=int,
        default=None,
        help="add the service defaults classifying the first windows from this many frames",
    )
    a = ap.parse_args()
    lead_in = None
    if a.lead_in:
        try:
            lo, hi = (float(x) for x in a.lead_in.split(","))
        except ValueError:
            ap.error(f"--lead-in must be LO,HI in seconds, got {a.lead_in!r}")
        if not 0 < lo <= hi:
            ap.error(f"--lead-in must be LO,HI with 0 < LO <= HI, got {a.lead_in!r}")
        lead_in = (lo, hi)
    import logging

    from services.recognizer.checkpoint import load_checkpoint

    logging.disable(logging.INFO)
    synth = synthesizer(a.generator)
    styles = STYLES if (a.styles == "all" or a.generator == "3d") else None
    defaults = RecognizerSettings()
    # each row: its name and what it sets beyond the service defaults (RecognizerSettings fields)
    configs: list[tuple[str, dict]] = [
        (
            "paper FSM (K=5)",
            {"k": 5, "confidence_floor": 0.0, "smooth_frames": 1, "gate": False, "hold_frames": None},
        ),
        ("service defaults", {}),
    ]
    if load_checkpoint(a.checkpoint).gate:
        configs.append((f"service, gate {'on' if not defaults.gate else 'off'}", {"gate": not defaults.gate}))
    if a.min_frames is not None and a.min_frames != defaults.min_frames:
        configs.append((f"service, from {a.min_frames} frames", {"min_frames": a.min_frames}))
    if a.hold_frames is not None and a.hold_frames != defaults.hold_frames:
        configs.append((f"service, hold after {a.hold_frames}", {"hold_frames": a.hold_frames}))
    for spec in a.config:
        k, floor, smooth = spec.split(",")
        configs.append(
            (
                f"K={k} floor={floor} smooth={smooth}",
                {"k": int(k), "confidence_floor": float(floor), "smooth_frames": int(smooth), "gate": True},
            )
        )
    outcomes = [Outcome(name, delays=[]) for name, _ in configs]
    for i in range(a.scripts):
        seed = a.seed + i
        script = random_script(np.random.default_rng(seed), non_action_share=a.non_action_share)
        if lead_in is not None:  # its own draw: the same actions and rests as without --lead-in
            script[0] = replace(
                script[0], duration_s=float(np.random.default_rng(seed + 7).uniform(*lead_in))
            )
        data = synth(script, fps=FPS, seed=seed, styles=styles)
        idle_minutes = (
            sum(s.end_s - s.onset_s for s in segments_from_labels(data.labels, FPS) if s.expected is None)
            / 60
        )
        for out, (_, overrides) in zip(outcomes, configs, strict=True):
            settings = RecognizerSettings(checkpoint=a.checkpoint, **overrides)
            stops: list[float] = []
            starts = run_script(settings, data.nodes, stops)
            segments = segments_from_labels(data.labels, FPS)
            rep = score_starts(segments, starts)
            score_stops(out, rep.segments, starts, stops)
            out.scripts += 1
            out.scripts_ok += rep.ok
            out.false_commands += rep.false_commands
            out.idle_minutes += idle_minutes
            actions = [s for s in rep.segments if s.expected is not None]
            if actions and actions[0].delay_s is not None:
                out.first_delays.append(actions[0].delay_s)
            for s in actions:
                out.segments += 1
                out.segments_right += bool(s.executed) and all(x == s.expected for x in s.executed)
                out.repeats += s.executed.count(s.expected) > 1
                out.wrong.update((s.expected, x) for x in s.executed if x != s.expected)
                if s.delay_s is not None:
                    out.delays.append(s.delay_s)  # type: ignore[union-attr]
                    out.per_action.setdefault(s.expected, []).append(s.delay_s)
            if a.verbose:
                print(f"script {seed} [{out.name}]\n{rep.table()}")
        print(f"\r{i + 1}/{a.scripts} scripts", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    done, j = 0.0, 0
    while done < a.non_action_minutes:
        seed = a.seed + 10_000 + j
        script = non_action_script(np.random.default_rng(seed), minutes=min(2.0, a.non_action_minutes - done))
        data = synth(script, fps=FPS, seed=seed, styles=styles)
        minutes = data.n_frames / FPS / 60
        for out, (_, overrides) in zip(outcomes, configs, strict=True):
            settings = RecognizerSettings(checkpoint=a.checkpoint, **overrides)
            out.non_action_starts += len(run_script(settings, data.nodes))
            out.non_action_minutes += minutes
        done += minutes
        j += 1
        print(
            f"\r{done:.1f}/{a.non_action_minutes:.1f} min of non-action", end="", file=sys.stderr, flush=True
        )
    if a.non_action_minutes:
        print(file=sys.stderr)
    print(
        f"generator {a.generator}, styles {'all' if styles else 'first'}, non-action share {a.non_action_share}"
    )
    for out in outcomes:
        print(out.line())
        print(out.breakdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
