"""Window-size ablation in the layout of the paper's Table I: N_w, N_s, train, valid, test (all, per class).

One model per window size, each trained by the same recipe (`train.train_on_sessions`) on the same
session split; by default the paper's four classes on single-action clips. Writes `ablation.md`,
`ablation.json` and `ablation.png` under the output directory.

    teleop ablate --data runs/data/train --windows 1,2,5,10,20,40,60,80,150 --epochs 15
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from services.recognizer.training import json_out
from services.recognizer.training.dataset import load_sessions
from services.recognizer.training.train import TrainConfig, train_on_sessions
from shared.files import save_figure
from shared.schemas import ACTION_CLASSES, IDLE

log = logging.getLogger(__name__)
PAPER_ORDER = ("cut", "flip", "stab", "push")


def run_ablation(
    data: Path,
    out: Path,
    windows: list[int],
    epochs: int = 15,
    idle: bool = False,
    seed: int = 0,
    train_stride: int = 8,
    max_minutes: float = 0.0,
) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    kinds = set(ACTION_CLASSES) | ({IDLE} if idle else set())
    sessions = [s for s in load_sessions(data) if s.kind in kinds]
    frames = min(s.data.n_frames for s in sessions)
    rows = []
    for w in windows:
        if w > frames:
            log.warning("N_w=%d is longer than the shortest session (%d frames): skipped", w, frames)
            continue
        per_session = frames - w + 1
        stride = max(1, min(train_stride, per_session // 8))
        cfg = TrainConfig(
            data=data,
            out=out / f"w{w}",
            window=w,
            idle=idle,
            epochs=epochs,
            seed=seed,
            train_stride=stride,
            eval_stride=max(1, stride // 2),
            max_minutes=max_minutes,
            early_stop=max(5, epochs // 3),
            plots=False,
            onset_frames=0,  # the paper's experiment: majority labels at every window size
            pool="mean",  # and the paper's pooling
        )
        cfg.out.mkdir(parents=True, exist_ok=True)
        m = train_on_sessions(cfg, sessions, np.random.default_rng(seed))
        rows.append(
            {
                "N_w": w,
                "N_s": m["n_s"],
                "train": m["train_accuracy"],
                "valid": m["valid_accuracy"],
                "test": m["test"]["accuracy"],
                "per_class": m["test"]["per_class"],
                "epochs": len(m["history"]),
                "train_stride": stride,
            }
        )
        log.info("N_w=%d: test %.3f", w, m["test"]["accuracy"])
    result = {"rows": rows, "epochs": epochs, "idle": idle, "sessions": len(sessions), "seed": seed}
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(json_out.dumps(result, indent=2))
    md = to_markdown(result)
    (out / "ablation.md").write_text(md)
    plot(result, out / "ablation.png")
    print(md)
    print(f"wrote {out}/ablation.md, ablation.json, ablation.png")
    return result


def to_markdown(result: dict[str, Any]) -> str:
    classes = [c for c in PAPER_ORDER] + ([IDLE] if result["idle"] else [])
    head = (
        "| N_w | N_s | Train (%) | Valid (%) | Test all | "
        + " | ".join(c.capitalize() for c in classes)
        + " |\n"
        "|---|---|---|---|---|" + "---|" * len(classes) + "\n"
    )
    lines = []
    for r in result["rows"]:
        ns = f"{r['N_s'] / 1000:.1f}k" if r["N_s"] >= 1000 else str(r["N_s"])
        cells = [str(r["N_w"]), ns] + [f"{100 * r[k]:.1f}" for k in ("train", "valid", "test")]
        cells += [f"{100 * r['per_class'][c]:.1f}" for c in classes]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    if not rows:
        return
    w = [r["N_w"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for key, style in (("train", "-o"), ("valid", "-s"), ("test", "-^")):
        ax.plot(w, [100 * r[key] for r in rows], style, label=key)
    for c in PAPER_ORDER:
        ax.plot(w, [100 * r["per_class"][c] for r in rows], ":", lw=1, label=f"test {c}")
    ax.set_xscale("log")
    ax.set_xticks(w, [str(v) for v in w])
    ax.set_xlabel("window size N_w (frames)")
    ax.set_ylabel("accuracy (%)")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"S-ST-GCN window-size ablation ({result['epochs']} epochs max)", fontsize=9)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)
