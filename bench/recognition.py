"""What the robot would do over many random scripted sessions, without the network (in-process).

    .venv/bin/python bench/recognition.py [--scripts 30] [--seed 100] [--checkpoint PATH]

Each script is `random_script` (idle, then 3-5 random actions with idle stretches), synthesised by
the synthetic operator with its own seed and operator profile, fed frame by frame through the
recognizer's `RecognitionPipeline` (streaming S-ST-GCN, probability smoothing, FSM) exactly as
the service runs it. A robot start is an FSM switch to an action; it is scored with the demo's
rules (`services.demo_report.score_starts`): the right action in each segment, false commands
(any start in an idle stretch or of the wrong action), onset-to-start delay.

Configurations, all in the same run on the same sessions: the paper's FSM (K = 5 on the raw
argmax, no floor, no smoothing) as the baseline, then the service defaults, then any extra
`--config k,floor,smooth` given. Fast enough (~1 min for 30 scripts) to sweep FSM settings and
compare checkpoints; bench/e2e.py is the same question through the real processes.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.demo_report import Start, score_starts, segments_from_labels  # noqa: E402
from services.operator_side.synthetic import random_script, synthesize  # noqa: E402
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
    idle_minutes: float = 0.0
    delays: list[float] | None = None
    # wrong actions (expected -> started); every other false command was a start in an idle stretch
    wrong: Counter[tuple[str, str]] = field(default_factory=Counter)
    per_action: dict[str, list[float]] = field(default_factory=dict)

    def breakdown(self) -> str:
        idle = self.false_commands - sum(self.wrong.values())
        wrong = ", ".join(f"{e}->{x} {n}" for (e, x), n in self.wrong.most_common())
        per = "  ".join(f"{a} {np.median(d):.2f}" for a, d in sorted(self.per_action.items()) if d)
        return f"{'':28s} false: in idle {idle}, wrong action {wrong or '-'};  median delay: {per}"

    def line(self) -> str:
        d = np.array(self.delays or [np.nan])
        rate = self.false_commands / self.idle_minutes if self.idle_minutes else float("nan")
        return (
            f"{self.name:28s} scripts ok {self.scripts_ok:3d}/{self.scripts:<3d} "
            f"actions right {self.segments_right:3d}/{self.segments:<3d} "
            f"false {self.false_commands:3d} ({rate:4.2f}/min idle)  "
            f"delay median {np.nanmedian(d):4.2f} s  p90 {np.nanpercentile(d, 90):4.2f} s"
        )


def run_script(settings: RecognizerSettings, nodes: np.ndarray) -> list[Start]:
    pipe = RecognitionPipeline(settings, session="bench")
    starts: list[Start] = []
    previous: str | None = None
    for t in range(len(nodes)):
        obs = Observation(session="bench", seq=t, frame_time=t / FPS, nodes=nodes[t], source="synthetic")
        pipe.push(obs, now=t / FPS)
        current = pipe.fsm.current
        if current is not None and current != previous:
            starts.append(Start(current, t / FPS))
        previous = current
    return starts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scripts", type=int, default=30)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped checkpoint")
    ap.add_argument(
        "--config", action="append", default=[], help="extra FSM config 'k,floor,smooth' (repeatable)"
    )
    ap.add_argument("--verbose", action="store_true", help="print each script's segment table")
    a = ap.parse_args()
    import logging

    logging.disable(logging.INFO)
    defaults = RecognizerSettings()
    configs = [
        ("paper FSM (K=5)", (5, 0.0, 1)),
        ("service defaults", (defaults.k, defaults.confidence_floor, defaults.smooth_frames)),
    ]
    for spec in a.config:
        k, floor, smooth = spec.split(",")
        configs.append((f"K={k} floor={floor} smooth={smooth}", (int(k), float(floor), int(smooth))))
    outcomes = [Outcome(name, delays=[]) for name, _ in configs]
    for i in range(a.scripts):
        seed = a.seed + i
        script = random_script(np.random.default_rng(seed))
        data = synthesize(script, fps=FPS, seed=seed)
        idle_minutes = (
            sum(s.end_s - s.onset_s for s in segments_from_labels(data.labels, FPS) if s.expected is None)
            / 60
        )
        for out, (_, (k, floor, smooth)) in zip(outcomes, configs, strict=True):
            settings = RecognizerSettings(
                checkpoint=a.checkpoint, k=k, confidence_floor=floor, smooth_frames=smooth
            )
            starts = run_script(settings, data.nodes)
            segments = segments_from_labels(data.labels, FPS)
            rep = score_starts(segments, starts)
            out.scripts += 1
            out.scripts_ok += rep.ok
            out.false_commands += rep.false_commands
            out.idle_minutes += idle_minutes
            for s in rep.segments:
                if s.expected is None:
                    continue
                out.segments += 1
                out.segments_right += bool(s.executed) and all(x == s.expected for x in s.executed)
                out.wrong.update((s.expected, x) for x in s.executed if x != s.expected)
                if s.delay_s is not None:
                    out.delays.append(s.delay_s)  # type: ignore[union-attr]
                    out.per_action.setdefault(s.expected, []).append(s.delay_s)
            if a.verbose:
                print(f"script {seed} [{out.name}]\n{rep.table()}")
        print(f"\r{i + 1}/{a.scripts} scripts", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    for out in outcomes:
        print(out.line())
        print(out.breakdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
