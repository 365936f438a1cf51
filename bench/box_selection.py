"""What each box-selection rule buys: top score vs the tracker, on generated detections with phantoms.

    .venv/bin/python bench/box_selection.py                  # 200 sequences, every rule set
    .venv/bin/python bench/box_selection.py --sequences 50 --json out.json

A sequence is 6 s at 30 fps with the detector on every 3rd frame (the run-time default), an
operator whose shoulders are at y 0.35-0.45, and a sponge on the table (y 0.55-0.9) that rests
and is pushed now and then (up to 0.8 image widths a second). What the detector returns each
time is generated: the sponge's box with centre noise (sigma 3 px), missed 10 % of the time,
plus phantoms of the kinds seen on real photographs (docs/perception.md): a face phantom above
the shoulders present in 40 % of detections (score 0.3-0.6), single-detection flickers anywhere
(a third of detections, score 0.25-0.9), a yellow distractor resting on the table in half of the
sequences (its score near the sponge's, above it a third of the time), and a box over the
operator's clothes larger than 20 % of the image (15 % of detections). The selector sees the
pose nodes (shoulders, index finger near the sponge when it is pushed).

Reported per rule set, over every frame (a reused detection counts for its frames): the share
of frames whose node is within 10 px of the true sponge centre (640x480), on something else
(further than 30 px), or missing while the sponge is there. The detector is simulated, so this
measures the selection logic alone; `teleop detector eval --negatives` measures it with the
real detector and MediaPipe on real photographs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.recognizer.perception.detector.backends import Box  # noqa: E402
from services.recognizer.perception.selection import RULES, BoxSelector, SelectionConfig  # noqa: E402

FPS, STRIDE, SECONDS = 30.0, 3, 6.0
W, H = 640.0, 480.0


def _box(cx: float, cy: float, bw: float, bh: float, score: float) -> Box:
    return Box(cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2, float(np.clip(score, 0, 1)))


def sequence(rng: np.random.Generator):
    """(truth centres [T, 2], pose nodes [T, 7, 2], detections {frame: [Box]}) of one sequence."""
    t_n = int(SECONDS * FPS)
    sh_y = rng.uniform(0.35, 0.45)
    cx0 = rng.uniform(0.35, 0.65)
    pose = np.full((t_n, 7, 2), np.nan, np.float32)
    pose[:, 0] = (cx0 + 0.12, sh_y)
    pose[:, 1] = (cx0 - 0.12, sh_y + rng.normal(0, 0.01))
    pos = np.array([rng.uniform(0.2, 0.8), rng.uniform(0.55, 0.9)])
    size = np.array([rng.uniform(0.08, 0.2), 0.0])
    size[1] = size[0] * W / H / rng.uniform(1.15, 2.0)
    truth = np.zeros((t_n, 2))
    vel = np.zeros(2)
    push_left = 0
    for k in range(t_n):
        if push_left == 0 and rng.random() < 0.01:
            push_left = int(FPS * rng.uniform(0.3, 0.7))
            ang = rng.uniform(0, 2 * np.pi)
            vel = rng.uniform(0.3, 0.8) * np.array([np.cos(ang), np.sin(ang) * W / H]) / FPS
        if push_left:
            pos = np.clip(pos + vel, [0.1, 0.5], [0.9, 0.92])
            push_left -= 1
            pose[k, 5] = pos + rng.normal(0, 0.02, 2)  # the finger on the sponge while pushing
        else:
            pose[k, 5] = pos + np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.15, 0.05)])
        truth[k] = pos
    lemon = None
    if rng.random() < 0.5:
        lemon = np.array([rng.uniform(0.1, 0.9), rng.uniform(0.55, 0.9)])
    dets: dict[int, list[Box]] = {}
    base = rng.uniform(0.5, 0.9)
    for k in range(0, t_n, STRIDE):
        boxes = []
        if rng.random() > 0.1:
            c = truth[k] + rng.normal(0, 3 / W, 2)
            boxes.append(_box(c[0], c[1], size[0], size[1], base + rng.normal(0, 0.08)))
        if rng.random() < 0.4:  # the face
            boxes.append(_box(cx0 + rng.normal(0, 0.01), sh_y - 0.18, 0.08, 0.12, rng.uniform(0.3, 0.6)))
        if rng.random() < 0.33:  # a flicker anywhere
            boxes.append(
                _box(rng.uniform(0.05, 0.95), rng.uniform(0.05, 0.95), 0.06, 0.06, rng.uniform(0.25, 0.9))
            )
        if lemon is not None and rng.random() < 0.8:
            s = base + (0.08 if rng.random() < 0.33 else -0.1) + rng.normal(0, 0.05)
            boxes.append(_box(lemon[0], lemon[1], 0.07, 0.09, s))
        if rng.random() < 0.15:  # the operator's shirt, large
            boxes.append(_box(cx0, sh_y + 0.25, 0.45, 0.5, rng.uniform(0.3, 0.7)))
        dets[k] = [b for b in boxes if b.score >= 0.25]
    return truth, pose, dets


def top_score(boxes: list[Box]) -> Box | None:
    return max(boxes, key=lambda b: b.score) if boxes else None


def score(seqs, rules: frozenset[str] | None) -> dict[str, float]:
    """Shares of frames (hit / wrong / missing) with `rules` on (None: the top score, no selector)."""
    hit = wrong = missing = n = 0
    t0 = time.perf_counter()
    updates = 0
    for truth, pose, dets in seqs:
        sel = BoxSelector(SelectionConfig(rules=rules)) if rules is not None else None
        node = None
        for k in range(len(truth)):
            if k in dets:
                node = sel.update(dets[k], k / FPS, pose[k]) if sel is not None else top_score(dets[k])
                updates += 1
            n += 1
            if node is None:
                missing += 1
                continue
            err = np.hypot((node.center[0] - truth[k][0]) * W, (node.center[1] - truth[k][1]) * H)
            hit += err <= 10
            wrong += err > 30
    us = 1e6 * (time.perf_counter() - t0) / max(updates, 1)
    return {"hit": hit / n, "wrong": wrong / n, "missing": missing / n, "us_per_detection": round(us, 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sequences", type=int, default=200, help="generated sequences (default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="also write the table as JSON here")
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    seqs = [sequence(rng) for _ in range(args.sequences)]
    cases: list[tuple[str, frozenset[str] | None]] = [("top score (no selector)", None)]
    cases += [(f"only {r}", frozenset({r})) for r in ("size", "table", "track", "hand", "jump")]
    cases += [(f"all but {r}", RULES - {r}) for r in ("size", "table", "track", "hand", "jump")]
    cases += [("all rules (default)", RULES)]
    out = {}
    print(f"{args.sequences} sequences of {SECONDS:.0f} s at {FPS:.0f} fps, detector every {STRIDE} frames")
    print(f"{'rules':28s} {'hit<=10px':>10s} {'wrong>30px':>11s} {'missing':>8s} {'us/det':>7s}")
    for name, rules in cases:
        r = score(seqs, rules)
        out[name] = r
        print(
            f"{name:28s} {r['hit']:10.3f} {r['wrong']:11.3f} {r['missing']:8.3f} {r['us_per_detection']:7.1f}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
