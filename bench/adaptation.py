"""Per-operator calibration measured: `teleop adapt` with 0, 1, 3 and 5 clips per class of one
operator of the 3D generator, scored on that operator's other sessions.

    .venv/bin/python bench/adaptation.py [--operator 1] [--shots 0,1,3,5] [--scripts 6]
        [--checkpoint PATH] [--out runs/bench/adapt] [--tune all] [--steps 150] [--json]

One operator = one body and one camera (`synthetic3d.Body3D.random` / `Camera.random` drawn from
`--operator`), every clip of it with its own seed, style (all of the generator's styles) and sensor
noise, like sessions one person records on different days with the same webcam set-up. Written
under `--out`/op<N>: 5 calibration clips per class (cut, stab, flip, push, and rest), and, held
out, 4 clips per class, one clip of each non-action (waving, drinking, ...) and `--scripts` random
scripts (idle, 3-5 actions, idle between). For each number of clips per class, the first that many
calibration clips of each class are given to `adapt` (0 = the base checkpoint as it is), then on the
held-out sessions:

- window accuracy: every third window of the held-out clips (5 classes, the base's labels);
- the robot's starts over the scripts through the recognizer's own pipeline (streaming model,
  smoothing, FSM, service defaults) with the gate off (the service default) and on: segments
  executed as the right action, false commands (a start in idle or of the wrong action), and the
  starts over the non-action clips;
- the share of held-out action windows that pass the gate, and of non-action windows counted
  as an action (one of the four classes and through the gate);
- the wall time of each adapt (the figure `teleop adapt`'s 3-minute cap is about).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "bench"))  # bench/recognition.py

from services.demo_report import score_starts, segments_from_labels  # noqa: E402
from services.operator_side.styles import NON_ACTIONS, STYLES  # noqa: E402
from services.operator_side.synthetic import Segment, random_script  # noqa: E402
from services.operator_side.synthetic3d import Body3D, Camera, synthesize  # noqa: E402
from shared.schemas import ACTION_CLASSES, IDLE  # noqa: E402
from shared.sessions import save_session  # noqa: E402

FPS = 20.0
CLIP_S = 7.5
CALIBRATION_CLIPS = 5
HELD_OUT_CLIPS = 4
#: Every STRIDE-th held-out window is scored (neighbours differ by one frame of 40).
STRIDE = 3


def write_operator(out: Path, operator: int, scripts: int) -> tuple[Path, Path]:
    """One 3D operator's calibration pool and held-out sessions under `out` (kept if complete)."""
    rng = np.random.default_rng([operator, 3])
    body, cam = Body3D.random(rng), Camera.random(rng)
    pool, held = out / "calibration", out / "held_out"
    done = out / "complete"
    if done.is_file():
        return pool, held
    shutil.rmtree(out, ignore_errors=True)
    jobs: list[tuple[Path, list[Segment]]] = []
    for cls in (*ACTION_CLASSES, IDLE):
        action = None if cls == IDLE else cls
        for i in range(CALIBRATION_CLIPS):
            jobs.append((pool / f"{cls}_{i:02d}.npz", [Segment(action, CLIP_S)]))
        for i in range(HELD_OUT_CLIPS):
            jobs.append((held / "clips" / f"{cls}_{i:02d}.npz", [Segment(action, CLIP_S)]))
    for i, style in enumerate(NON_ACTIONS):
        jobs.append((held / "non_action" / f"nonaction_{i:02d}.npz", [Segment(None, CLIP_S, style)]))
    script_rng = np.random.default_rng([operator, 7])
    for i in range(scripts):
        jobs.append((held / "scripts" / f"script_{i:02d}.npz", random_script(script_rng)))
    for k, (path, script) in enumerate(jobs):
        seed = int(np.random.SeedSequence([operator, 1000 + k]).generate_state(1)[0])
        data = synthesize(script, fps=FPS, seed=seed, styles=STYLES, body=body, camera=cam)
        data.meta["operator"] = operator
        save_session(path, data)
    done.write_text(json.dumps({"operator": operator, "sessions": len(jobs)}))
    return pool, held


def shots_dir(pool: Path, shots: int, out: Path) -> Path:
    """A folder with the first `shots` calibration clips of each class (links to the pool's)."""
    d = out / f"shots{shots}"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    for cls in (*ACTION_CLASSES, IDLE):
        for i in range(shots):
            (d / f"{cls}_{i:02d}.npz").symlink_to((pool / f"{cls}_{i:02d}.npz").resolve())
    return d


def run_starts(checkpoint: Path | None, gate: bool, nodes: np.ndarray) -> list:
    """bench/recognition.py's run: the service's pipeline frame by frame, the robot's starts."""
    from recognition import run_script

    from services.recognizer.settings import RecognizerSettings

    return run_script(RecognizerSettings(checkpoint=checkpoint, gate=gate), nodes)


def score(checkpoint: Path | None, held: Path, n_scripts: int) -> dict[str, Any]:
    from services.recognizer.checkpoint import load_checkpoint
    from services.recognizer.gate import FamiliarityGate
    from services.recognizer.training.dataset import WindowSet, load_sessions
    from services.recognizer.training.evaluate import predict_windows
    from services.recognizer.training.gate_fit import window_outputs

    ck = load_checkpoint(checkpoint)
    clips = load_sessions(held / "clips")
    ws = WindowSet(clips, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
    rows = np.arange(0, len(ws), STRIDE)
    pred, y = predict_windows(ck.model, ws, rows).argmax(1), ws.labels[rows]
    res: dict[str, Any] = {"window_accuracy": float((pred == y).mean()), "windows": len(rows)}
    res["per_class"] = {c: float((pred[y == i] == i).mean()) for i, c in enumerate(ck.classes)}
    gate = FamiliarityGate.from_dict(ck.gate)
    logits, feats, y = window_outputs(ck, [s for s in clips if s.kind != IDLE], stride=2)
    nl, nf, _ = window_outputs(ck, load_sessions(held / "non_action"), stride=2)
    passes = gate.score(logits, feats) >= gate.threshold if gate else np.ones(len(y), bool)
    npass = gate.score(nl, nf) >= gate.threshold if gate else np.ones(len(nl), bool)
    res["action_windows_passing_gate"] = float(passes.mean())
    res["non_action_counted_as_action"] = float(((nl.argmax(1) < len(ACTION_CLASSES)) & npass).mean())
    scripts = load_sessions(held / "scripts")[:n_scripts]
    non_action = load_sessions(held / "non_action")
    for gate_on in (False, True):
        right = segs = false = 0
        idle_min = 0.0
        for s in scripts:
            segments = segments_from_labels(s.data.labels, FPS)
            rep = score_starts(segments, run_starts(checkpoint, gate_on, s.data.nodes))
            false += rep.false_commands
            idle_min += sum(g.end_s - g.onset_s for g in segments if g.expected is None) / 60
            for g in rep.segments:
                if g.expected is not None:
                    segs += 1
                    right += bool(g.executed) and all(x == g.expected for x in g.executed)
        na = sum(len(run_starts(checkpoint, gate_on, s.data.nodes)) for s in non_action)
        na_min = sum(s.data.n_frames for s in non_action) / FPS / 60
        res[f"fsm_gate_{'on' if gate_on else 'off'}"] = {
            "segments_right": right,
            "segments": segs,
            "false_commands": false,
            "idle_minutes": idle_min,
            "non_action_starts": na,
            "non_action_minutes": na_min,
        }
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--operator", type=int, default=1, help="seed of the operator's body and camera")
    ap.add_argument("--shots", default="0,1,3,5", help="clips per class to calibrate with")
    ap.add_argument(
        "--scripts",
        type=int,
        default=6,
        help="held-out random scripts (written once; fewer scores the first)",
    )
    ap.add_argument("--checkpoint", type=Path, default=None, help="base (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/adapt"))
    ap.add_argument("--tune", default="all", help="adapt --tune")
    ap.add_argument("--steps", type=int, default=None, help="adapt --steps (default: adapt's)")
    ap.add_argument("--l2sp", type=float, default=None, help="adapt --l2sp (default: adapt's)")
    ap.add_argument("--lr", type=float, default=None, help="adapt --lr (default: adapt's)")
    ap.add_argument("--no-recalibrate", action="store_true", help="adapt without BatchNorm re-estimation")
    ap.add_argument("--minutes", type=float, default=3.0, help="adapt --minutes (0: no cap)")
    ap.add_argument("--threads", type=int, default=2, help="adapt --threads")
    ap.add_argument("--base-data", type=Path, default=None, help="adapt --base-data")
    ap.add_argument("--no-fsm", action="store_true", help="window figures only (faster)")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON object too")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from services.recognizer.training.adapt import AdaptConfig, adapt

    out = a.out / f"op{a.operator}"
    pool, held = write_operator(out, a.operator, max(a.scripts, 6))
    overrides = {k: v for k, v in {"steps": a.steps, "l2sp": a.l2sp, "lr": a.lr}.items() if v is not None}
    results = []
    for shots in (int(s) for s in a.shots.split(",")):
        row: dict[str, Any] = {"shots": shots}
        ckpt = a.checkpoint
        if shots:
            cfg = AdaptConfig(
                data=shots_dir(pool, shots, out),
                out=out / f"adapted{shots}",
                checkpoint=a.checkpoint,
                tune=a.tune,
                recalibrate=not a.no_recalibrate,
                base_data=a.base_data,
                minutes=a.minutes,
                threads=a.threads,
                **overrides,
            )
            t0 = time.monotonic()
            rep = adapt(cfg)
            row["adapt_s"] = time.monotonic() - t0
            row["steps"] = rep["steps"]
            ckpt = Path(rep["checkpoint"])
        if a.no_fsm:
            row.update({k: v for k, v in score_windows_only(ckpt, held).items()})
        else:
            row.update(score(ckpt, held, a.scripts))
        results.append(row)
        print(line(row), flush=True)
    if a.json:
        print(json.dumps({"operator": a.operator, "tune": a.tune, "results": results}))
    return 0


def score_windows_only(checkpoint: Path | None, held: Path) -> dict[str, Any]:
    from services.recognizer.checkpoint import load_checkpoint
    from services.recognizer.training.dataset import WindowSet, load_sessions
    from services.recognizer.training.evaluate import predict_windows

    ck = load_checkpoint(checkpoint)
    ws = WindowSet(load_sessions(held / "clips"), ck.window_size, ck.classes, ck.preprocess, ck.onset_frames)
    rows = np.arange(0, len(ws), STRIDE)
    pred = predict_windows(ck.model, ws, rows).argmax(1)
    return {"window_accuracy": float((pred == ws.labels[rows]).mean()), "windows": len(rows)}


def line(r: dict[str, Any]) -> str:
    text = f"shots {r['shots']}: window accuracy {100 * r['window_accuracy']:5.1f} %"
    if "adapt_s" in r:
        text += f"  (adapt {r['adapt_s']:.0f} s, {r['steps']} steps)"
    if "action_windows_passing_gate" in r:
        text += (
            f"  gate passes {100 * r['action_windows_passing_gate']:.0f} % of actions, "
            f"non-action counted {100 * r['non_action_counted_as_action']:.0f} %"
        )
    for key in ("fsm_gate_off", "fsm_gate_on"):
        if key in r:
            f = r[key]
            text += (
                f"\n    {key}: right {f['segments_right']}/{f['segments']}, false {f['false_commands']} "
                f"in {f['idle_minutes']:.1f} min idle, non-action starts {f['non_action_starts']} "
                f"in {f['non_action_minutes']:.1f} min"
            )
    return text


if __name__ == "__main__":
    raise SystemExit(main())
