"""End-to-end delays of the whole system over scripted sessions (real processes, loopback).

    .venv/bin/python bench/e2e.py [--runs 3] [--k 5] [--impair SPEC]

Each run is one `teleop demo --json` with a different random script (seeded): idle, then 3-5
actions with idle stretches. Reports the delay from each action segment's onset to the robot
starting the new trajectory (median, p90), the first-action delay, the false-command rate per
minute of idle, and the paper's figures for comparison (quoted, not measured here, and counted
from when the operator completed an action, not from its onset): the first action after the 2 s
window wait, later actions 0.4 s after the operator completed them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "bench"))

from services.demo import run_json  # noqa: E402

FPS = 20.0


def in_process_delays(script: str, seed: int, k: int) -> list[float | None]:
    """The same operator stream (script, seed) through the recognizer pipeline in this process,
    no network: each action segment's onset -> FSM start, the baseline of the process overhead."""
    import logging

    from recognition import run_script  # the in-process bench's loop (bench/ is on sys.path)

    from services.demo_report import score_starts, segments_from_labels
    from services.operator_side.sources import SyntheticSource
    from services.recognizer.settings import RecognizerSettings

    logging.disable(logging.INFO)
    items = list(SyntheticSource(script, FPS, seed, loop=False).items())
    nodes = np.stack([it.nodes for it in items])
    labels = np.array([it.label for it in items])
    rep = score_starts(segments_from_labels(labels, FPS), run_script(RecognizerSettings(k=k), nodes))
    logging.disable(logging.NOTSET)
    return [s.delay_s for s in rep.segments if s.expected is not None]


def script_for(seed: int) -> str:
    from services.operator_side.synthetic import random_script

    segs = random_script(np.random.default_rng(seed))
    return ",".join(f"{s.action or 'idle'}:{s.duration_s:.1f}" for s in segs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--impair", default="")
    ap.add_argument("--seed", type=int, default=100)
    a = ap.parse_args()
    transition, first, idle_s, false_cmds, oks = [], [], 0.0, 0, 0
    overhead: list[float] = []  # through the processes minus in process, per action, seconds
    base_transition: list[float] = []
    for r in range(a.runs):
        script = script_for(a.seed + r)
        args = [
            "--script",
            script,
            "--seed",
            str(a.seed + r),
            "--k",
            str(a.k),
            "--log-dir",
            f"runs/bench_e2e/{r}",
        ]
        if a.impair:
            args += ["--impair", a.impair]
        summary, out = run_json(args)
        if summary is None or summary.get("error"):
            why = summary["error"] if summary else out.stderr[-1500:]
            print(f"run {r}: the demo could not be scored (exit {out.returncode}): {why}", file=sys.stderr)
            return 1
        oks += summary["ok"]
        false_cmds += summary["false_commands"]
        segs = summary["segments"]
        actions = [s for s in segs if s["expected"] is not None]
        base = in_process_delays(script, a.seed + r, a.k) if not a.impair else [None] * len(actions)
        for i, s in enumerate(actions):
            if s["delay_s"] is not None:
                (first if i == 0 else transition).append(s["delay_s"])
            b = base[i] if i < len(base) else None
            if s["delay_s"] is not None and b is not None:
                overhead.append(s["delay_s"] - b)
                if i:
                    base_transition.append(b)
        # every idle stretch, the last one too (it used to be left out while its false commands
        # counted: the rate per idle minute came out ~1.2x too high)
        idle_s += sum(s["end_s"] - s["onset_s"] for s in segs if s["expected"] is None)
        print(
            f"run {r}: ok={summary['ok']} false={summary['false_commands']} "
            f"delays={[s['delay_s'] for s in actions]}  script={script}",
            flush=True,
        )
    tr = np.asarray(transition)
    print()
    print(f"end-to-end over {a.runs} scripted sessions (K={a.k}{', impair ' + a.impair if a.impair else ''})")
    print(f"  runs fully correct            {oks}/{a.runs}")
    if len(tr):
        print(
            f"  action onset -> robot start   median {np.median(tr):.2f} s, p90 {np.percentile(tr, 90):.2f} s"
            f"  (n={len(tr)}; target median <= 1.0 s)"
        )
    if first:
        print(f"  first action delay            median {np.median(first):.2f} s (n={len(first)})")
    if overhead:
        ov = np.asarray(overhead) * 1e3
        print(
            f"  baseline, same streams in process (no network): median {np.median(base_transition):.2f} s; "
            f"the processes add median {np.median(ov):.0f} ms (range {ov.min():.0f} to {ov.max():.0f} ms, "
            f"n={len(ov)}); ratio of medians {np.median(tr) / np.median(base_transition):.3f}"
        )
    print(
        f"  false commands                {false_cmds} in {idle_s / 60:.1f} min of idle "
        f"= {false_cmds / max(idle_s / 60, 1e-9):.2f} per minute (target 0)"
    )
    print(
        "  paper (real operator, Wi-Fi): first action executed ~2.0 s after the operator completed it "
        "(2 s window wait); a later action 0.4 s after its completion"
    )
    return 0 if oks == a.runs else 1


if __name__ == "__main__":
    sys.exit(main())
