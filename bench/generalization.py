"""Generalisation, not fit: recognition measured on a generator and on styles the model never trained on.

    .venv/bin/python bench/generalization.py --json > gen.json      # ~30 min on two cores
    .venv/bin/python bench/generalization.py --minutes-per-run 1 --quick   # a smoke run

A figure measured on the generator a model was trained on says how well it fits that generator.
This bench trains small models with the project's own trainer (the shipped recipe: position
pool, onset labels, window augmentation, tempo copies) and reports window accuracy, overall and
per class, where it matters:

- **cross-generator**: trained on the planar operator, tested on the 3D one, and the reverse;
- **leave-one-style-out**: folds that each hold out one style of every action (so every style
  family is held out once), trained on both generators' other styles, tested on the held-out
  styles of both;
- **non-actions**: the share of non-action windows (waving, drinking, ...) of the *other*
  generator that the cross-generator models call one of the four actions;
- **the shipped checkpoint** (or `--checkpoint`) on each generator's test split, with the share of
  non-action windows it calls an action.

Data is synthesised into `--data-dir` once (reused when present). Every model trains under the
same budget: `--epochs`, capped by `--minutes-per-run`. Progress goes to stderr; with `--json`
stdout is one JSON object. Window labels are the checkpoint's (onset labels, 6 frames).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.operator_side.styles import GENERATORS, STYLES  # noqa: E402
from services.operator_side.synthetic import generate_dataset  # noqa: E402

log = logging.getLogger("bench.generalization")


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def ensure_data(root: Path, quick: bool) -> dict[str, dict[str, Path]]:
    """{generator: {"train": dir, "test": dir}}, synthesised when missing (seed 0 train, 1 test)."""
    n = (
        {"clips": 48, "idle": 10, "non": 18, "scripts": 12}
        if quick
        else {"clips": 160, "idle": 30, "non": 48, "scripts": 40}
    )
    t = {"clips": 40, "idle": 8, "non": 18, "scripts": 6}
    out: dict[str, dict[str, Path]] = {}
    for gen in GENERATORS:
        out[gen] = {}
        for split, seed, size in (("train", 0, n), ("test", 1, t)):
            d = root / f"{gen}_{split}{'_quick' if quick and split == 'train' else ''}"
            if not (d / ".complete").is_file():
                _stderr(f"synthesising {gen} {split} -> {d}")
                generate_dataset(
                    d,
                    sessions=size["clips"],
                    idle_sessions=size["idle"],
                    scripted_sessions=size["scripts"],
                    non_action_sessions=size["non"],
                    non_action_share=0.3,
                    seed=seed,
                    generator=gen,
                    styles=STYLES,
                    progress=False,
                )
                (d / ".complete").write_text("ok\n")
            out[gen][split] = d
    return out


def _styles_of(session: Any) -> set[str]:
    return set(session.data.meta.get("styles", []))


def evaluate(
    model: Any, sessions: list, n_w: int, classes: list[str], pre: Any, onset: int, stride: int
) -> dict[str, Any]:
    """Window accuracy (overall, per class) and the share of non-action windows called an action."""
    from services.recognizer.training.dataset import WindowSet
    from services.recognizer.training.evaluate import predict_windows, window_metrics

    out: dict[str, Any] = {}
    actions = [s for s in sessions if s.kind != "non_action"]
    if actions:
        ws = WindowSet(actions, n_w, classes, pre, onset)
        rows = np.arange(0, len(ws), stride)
        pred = predict_windows(model, ws, rows).argmax(1)
        m = window_metrics(ws.labels[rows], pred, classes)
        out.update({"accuracy": m["accuracy"], "per_class": m["per_class"], "n_windows": m["n_windows"]})
    non = [s for s in sessions if s.kind == "non_action"]
    if non:
        ws = WindowSet(non, n_w, classes, pre, onset)
        rows = np.arange(0, len(ws), stride)
        pred = predict_windows(model, ws, rows).argmax(1)
        out["non_action_as_action"] = float((pred < 4).mean()) if len(pred) else float("nan")
        out["non_action_windows"] = int(len(pred))
    return out


def train_model(sessions: list, args: argparse.Namespace, name: str) -> tuple[Any, dict[str, Any]]:
    """A model trained on `sessions` with the shipped recipe and this bench's budget."""
    from services.recognizer.checkpoint import load_checkpoint
    from services.recognizer.training.train import train_on_sessions
    from services.recognizer.training.train_config import TrainConfig

    with tempfile.TemporaryDirectory(prefix=f"gen_{name}_") as tmp:
        cfg = TrainConfig(
            data=Path(name),
            out=Path(tmp),
            window=40,
            epochs=args.epochs,
            batch_size=32,
            early_stop=100,
            train_stride=args.train_stride,
            eval_stride=8,
            schedule="cosine",
            tempo_augment=(0.6, 1.0),
            augment=tuple(args.augment.split(",")) if args.augment else (),
            pool="position",
            onset_frames=6,
            threads=args.threads,
            max_minutes=args.minutes_per_run,
            split=(0.85, 0.15, 0.0),
            progress=False,
            plots=False,
            seed=args.seed,
        )
        t0 = time.monotonic()
        metrics = train_on_sessions(cfg, sessions, np.random.default_rng(args.seed))
        ck = load_checkpoint(Path(tmp) / "checkpoint.pt")
        info = {
            "train_s": round(time.monotonic() - t0, 1),
            "epochs": len(metrics.get("history", [])),
            "valid_accuracy": metrics.get("valid_accuracy"),
            "sessions": len(sessions),
        }
        return ck, info


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "runs" / "data" / "generalization")
    ap.add_argument(
        "--checkpoint", type=Path, default=None, help="checkpoint to report on (default: the shipped one)"
    )
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--minutes-per-run", type=float, default=3.5, help="cap on each model's training time")
    ap.add_argument("--train-stride", type=int, default=16)
    ap.add_argument("--eval-stride", type=int, default=3, help="evaluate every k-th window")
    ap.add_argument(
        "--augment", default="rotate,scale,shear,dropout", help="window augmentations ('' for none)"
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip", default="", help="comma list of parts to skip: cross, loso, shipped")
    ap.add_argument("--quick", action="store_true", help="small training sets (a smoke run, not a figure)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)

    import torch

    from services.recognizer.checkpoint import load_checkpoint
    from services.recognizer.training.dataset import load_sessions

    torch.set_num_threads(args.threads)
    skip = {s for s in args.skip.split(",") if s}
    t_all = time.monotonic()
    data = ensure_data(args.data_dir, args.quick)
    sets = {g: {k: load_sessions(p) for k, p in d.items()} for g, d in data.items()}
    result: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"),
        "budget": {
            k: getattr(args, k) for k in ("epochs", "minutes_per_run", "train_stride", "augment", "threads")
        },
        "data": {g: {k: len(v) for k, v in d.items()} for g, d in sets.items()},
    }

    def ev(ck: Any, sessions: list) -> dict[str, Any]:
        return evaluate(
            ck.model, sessions, ck.window_size, ck.classes, ck.preprocess, ck.onset_frames, args.eval_stride
        )

    if "shipped" not in skip:
        ck = load_checkpoint(args.checkpoint)
        result["shipped"] = {"checkpoint": str(ck.path), **{g: ev(ck, sets[g]["test"]) for g in GENERATORS}}
        _stderr(
            f"shipped: {json.dumps({g: round(result['shipped'][g].get('accuracy', float('nan')), 3) for g in GENERATORS})}"
        )
    if "cross" not in skip:
        result["cross"] = {}
        for tr, te in (("planar", "3d"), ("3d", "planar")):
            _stderr(f"cross: training on {tr} ({len(sets[tr]['train'])} sessions)")
            ck, info = train_model(sets[tr]["train"], args, f"cross_{tr}")
            result["cross"][f"{tr}->{te}"] = {
                "train": info,
                "test_other": ev(ck, sets[te]["test"]),
                "test_same": ev(ck, sets[tr]["test"]),
            }
            r = result["cross"][f"{tr}->{te}"]
            _stderr(
                f"  {tr}->{te}: {r['test_other'].get('accuracy', float('nan')):.3f} (same generator {r['test_same'].get('accuracy', float('nan')):.3f}) in {info['train_s']:.0f} s"
            )
    if "loso" not in skip:
        result["loso"] = {}
        folds = max(len(v) for v in STYLES.values())
        both_train = sets["planar"]["train"] + sets["3d"]["train"]
        both_test = sets["planar"]["test"] + sets["3d"]["test"]
        for k in range(folds):
            held = {f"{a}:{ss[k]}" for a, ss in STYLES.items() if k < len(ss)}
            train_s = [s for s in both_train if not (_styles_of(s) & held)]
            _stderr(f"leave-out fold {k}: {sorted(held)}; training on {len(train_s)} sessions")
            ck, info = train_model(train_s, args, f"loso{k}")
            for style in sorted(held):
                action = style.split(":")[0]
                test = [s for s in both_test if s.kind == action and style in _styles_of(s)]
                m = ev(ck, test)
                result["loso"][style] = {
                    "fold": k,
                    "accuracy": m.get("accuracy"),
                    "per_class": m.get("per_class"),
                    "n_windows": m.get("n_windows"),
                }
                _stderr(f"  {style}: {m.get('accuracy', float('nan')):.3f}")
            result["loso"][f"fold{k}_train"] = info
    result["wall_s"] = round(time.monotonic() - t_all, 1)
    text = json.dumps(result, indent=2, default=float)
    if args.json:
        print(text)
    else:
        _stderr(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
