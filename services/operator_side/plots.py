"""Plots of keypoint sessions: index finger and object coordinates over time, with the labels.

The same view as the paper's Fig. 6/8 upper panels (x_pos20, y_pos20, x_obj, y_obj), one row per
session, background shaded by the labelled action, so a person can see at a glance what the
synthetic operator (or a recording) does.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from shared.files import save_figure
from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData, load_session

COLORS = {-1: "#eeeeee", 0: "#fde0c5", 1: "#c9e4f6", 2: "#d8f0c8", 3: "#f2cde6"}


def plot_sessions(sessions: Sequence[str | Path | SessionData], out: str | Path, max_rows: int = 6) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    items = [s if isinstance(s, SessionData) else load_session(s) for s in list(sessions)[:max_rows]]
    fig, axes = plt.subplots(len(items), 1, figsize=(9, 1.9 * len(items)), squeeze=False)
    for ax, d in zip(axes[:, 0], items, strict=True):
        t = np.arange(d.n_frames) / d.fps
        start = 0
        for i in range(1, d.n_frames + 1):
            if i == d.n_frames or d.labels[i] != d.labels[start]:
                ax.axvspan(t[start], t[min(i, d.n_frames - 1)], color=COLORS[int(d.labels[start])], lw=0)
                start = i
        ax.plot(t, d.nodes[:, 5, 0], lw=1, label="x index (20)")
        ax.plot(t, d.nodes[:, 5, 1], lw=1, label="y index (20)")
        ax.plot(t, d.nodes[:, 7, 0], lw=1, ls="--", label="x object")
        ax.plot(t, d.nodes[:, 7, 1], lw=1, ls="--", label="y object")
        kind = d.meta.get("kind", "")
        ax.set_ylabel("norm. coord.", fontsize=7)
        ax.set_title(f"{kind}  (seed {d.meta.get('seed', '?')}, NaN = dropout gaps)", fontsize=8, loc="left")
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("time (s)")
    handles = axes[0, 0].get_legend_handles_labels()[0]
    handles += [Patch(color=COLORS[i], label=ACTION_CLASSES[i]) for i in range(4)] + [
        Patch(color=COLORS[-1], label="idle")
    ]
    fig.legend(handles=handles, loc="upper center", ncol=9, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        save_figure(fig, out, dpi=110)
    finally:
        plt.close(fig)
    return out
