"""Training-time augmentation of keypoint sessions: tempo.

The synthetic operator's tempo (0.75-1.35x, `services.operator_side.synthetic`) is what an
operator does at an ordinary pace; a careful or tired caregiver is slower. The robustness table's
0.7x row showed what the model then does: a cut at half a stroke a second reads as flip or push.
Resampling time on the training sessions shows the model those tempi without changing the
generator that every other figure rests on. The robustness table's tempo rows use the same
resampling (`resample_tempo`), on held-out sessions the training never sees.
"""

from __future__ import annotations

import numpy as np

from services.recognizer.training.dataset import Session
from shared.sessions import SessionData


def resample_tempo(d: SessionData, speed: float) -> SessionData:
    """The session as a `speed`-times-as-fast operator would have made it (speed < 1: slower).

    Nodes are interpolated linearly between neighbouring frames (NaN between a lost frame and its
    neighbours: a lost landmark stays lost), labels and confidences come from the nearest frame.
    """
    if not speed > 0:
        raise ValueError(f"tempo speed must be > 0, got {speed}")
    t = d.n_frames
    # source times 0, speed, 2 speed, ... up to and including the last frame (t - 1): at speed 1
    # the session itself (arange's open end used to drop the last frame, and a 1-frame session)
    src = np.arange(int(np.floor((t - 1) / speed + 1e-9)) + 1) * speed
    i = np.floor(src).astype(int)
    w = (src - i)[:, None, None]
    # On a source frame (w == 0) take it alone, so a lost next frame does not take it down too.
    nodes = np.where(w > 0, d.nodes[i] * (1 - w) + d.nodes[np.minimum(i + 1, t - 1)] * w, d.nodes[i])
    nearest = np.rint(src).astype(int)
    conf = None if d.confidence is None else d.confidence[nearest]
    return SessionData(
        nodes=nodes.astype(np.float32),
        labels=d.labels[nearest],
        classes=d.classes,
        fps=d.fps,
        confidence=conf,
        meta=d.meta,
    )


def tempo_copies(sessions: list[Session], low: float, high: float, rng: np.random.Generator) -> list[Session]:
    """One resampled copy of each session at a tempo drawn uniformly from [low, high]."""
    if not 0 < low <= high:
        raise ValueError(f"tempo range must satisfy 0 < low <= high, got {low}, {high}")
    speeds = rng.uniform(low, high, len(sessions))
    return [
        Session(f"{s.name}@tempo{v:.2f}", resample_tempo(s.data, float(v)), s.kind)
        for s, v in zip(sessions, speeds, strict=True)
    ]
