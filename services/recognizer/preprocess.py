"""Window preprocessing shared by training, evaluation and live inference (one code path, no skew).

The chain, for a window of raw nodes [N_w, 8, 2] (normalised image x, y; NaN = not detected):

0. `sanitize_nodes`: a coordinate beyond `MAX_COORDINATE` counts as not detected, and so does
   the right shoulder of a frame where it (nearly) sits on the left one (`MIN_SHOULDER_WIDTH`).
1. `fill_missing`: each node carries its last valid value forward *within the window*; a gap at
   the window's start takes the node's first valid value. A node never seen in the window is
   placed on the centre node (feature 0, 0). A per-node `present` flag (1 detected, 0 imputed)
   is kept, so the model can tell a real position from an imputed one.
2. `classifiable`: a window whose centre node (left shoulder) is missing in more than
   `max_center_missing` of its frames is not classified (reason "left shoulder missing"); with
   `scale` on, neither is one whose scale node (right shoulder) is missing in every frame
   (reason "right shoulder missing"): it would be placed on the left shoulder, the width would
   be the 0.02 floor and every feature some 30 times its usual size.
3. `center`: subtract the (filled) left shoulder of the same frame (paper, Section II.B).
4. `scale` (optional, on by default): divide by that frame's shoulder width, so operators of
   different size and distance from the camera give the same features.
5. `velocity` (optional, on by default): append each node's change since the previous frame of
   the window (0 in the first frame), or with `velocity_lag` k > 1 its change over k frames
   divided by k (frames before the k-th look back to the window's first), times
   `velocity_gain`; `slow_velocity_lag` > 0 appends a second one over that many frames. GCN aggregation is a positive weighted average, a low-pass
   filter, so frame-to-frame differences are hard for three layers to form from positions alone;
   with them the model separates sawing from stabbing in a few epochs.
6. `object_relative` (optional, off in older files): append each node's position minus the
   object node's, scaled like the positions.
7. features per node: (dx, dy[, vx, vy[, slow vx, slow vy]][, rx, ry][, present]), float32.

The paper's features are (dx, dy) only: `PreprocessConfig(scale=False, velocity=False,
present_feature=False)` reproduces them. Every step is frame-local or looks one frame back, so
a frame's features change when the window slides only where imputation drew on the frame that
left: this is what lets the streaming recognizer cache per-frame results.

Everything is vectorised over a leading batch axis: `preprocess_windows(nodes[B, N_w, 8, 2])`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from shared.layout import FRAME_LAYOUT

REASON_CENTER_MISSING = "left shoulder missing"
REASON_SCALE_MISSING = "right shoulder missing"


@dataclass(frozen=True)
class PreprocessConfig:
    """Settings of the chain; stored in every checkpoint so live inference repeats them exactly."""

    center_node: int = FRAME_LAYOUT.center
    present_feature: bool = True
    max_center_missing: float = 0.5
    scale: bool = True
    velocity: bool = True
    scale_node: int = 1  # right shoulder: scale = |right shoulder - left shoulder| of the frame
    min_scale: float = 0.02
    #: Velocity features are multiplied by this. At 20 fps a node moves ~0.04 shoulder widths a
    #: frame, positions spread ~0.4: at gain 1 the first layer's weights on velocity learn ten
    #: times slower than those on position (docs/model.md, *Feature scale*). 1 in older files.
    velocity_gain: float = 1.0
    #: Velocity is the displacement over this many frames (divided by it): at 20 fps landmark
    #: jitter is as large as a hand's motion between two frames, over 5 frames (0.25 s) the motion
    #: is some five times the jitter (docs/model.md, *Feature scale*). 1 in older files.
    velocity_lag: int = 1
    #: With velocity on, a second velocity over this many frames (0 = none; 0 in older files):
    #: a push moves the sponge ~0.1 shoulder widths in 15 frames, about three times its
    #: detector jitter, and less than that in 5 (docs/model.md, *Feature scale*).
    slow_velocity_lag: int = 0
    #: Append each node's position relative to the object node (frame-local). What an action is
    #: defined by (the hand on, above or beside the object; the object moving with it) without
    #: where the camera put the object relative to the shoulder. False in older files.
    object_relative: bool = False
    object_node: int = len(FRAME_LAYOUT.nodes) - 1

    def __post_init__(self) -> None:
        # Checked here, not on the 40th frame: a checkpoint with center_node 9 loaded, reported
        # ready, and died in a numpy broadcast error once its window was full.
        n = len(FRAME_LAYOUT.nodes)
        for name in ("center_node", "scale_node", "object_node"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v < n:
                raise ValueError(f"{name} must be a node index in [0, {n}), got {v!r}")
        if not 0.0 <= self.max_center_missing <= 1.0:
            raise ValueError(f"max_center_missing must be in [0, 1], got {self.max_center_missing!r}")
        if not self.min_scale > 0:
            raise ValueError(f"min_scale must be > 0, got {self.min_scale!r}")
        if (
            isinstance(self.velocity_lag, bool)
            or not isinstance(self.velocity_lag, int)
            or self.velocity_lag < 1
        ):
            raise ValueError(f"velocity_lag must be an integer >= 1, got {self.velocity_lag!r}")
        if (
            isinstance(self.slow_velocity_lag, bool)
            or not isinstance(self.slow_velocity_lag, int)
            or self.slow_velocity_lag < 0
        ):
            raise ValueError(f"slow_velocity_lag must be an integer >= 0, got {self.slow_velocity_lag!r}")
        if not (isinstance(self.velocity_gain, int | float) and self.velocity_gain > 0):
            raise ValueError(f"velocity_gain must be > 0, got {self.velocity_gain!r}")

    @property
    def n_features(self) -> int:
        velocities = int(self.velocity) * (1 + int(self.slow_velocity_lag > 0))
        return 2 + 2 * velocities + 2 * int(self.object_relative) + int(self.present_feature)

    @property
    def lookback(self) -> int:
        """How many frames back a frame's features reach (what streaming must recompute)."""
        return max(self.velocity_lag, self.slow_velocity_lag) if self.velocity else 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Windows:
    """Preprocessed windows: features [B, N_w, 8, F], whether each is classifiable, and why not."""

    x: np.ndarray
    ok: np.ndarray  # bool [B]
    present: np.ndarray  # bool [B, N_w, 8]

    scale_missing: np.ndarray | None = None  # bool [B]: not classifiable for want of the scale node

    def reasons(self) -> list[str]:
        scale = self.scale_missing if self.scale_missing is not None else np.zeros(len(self.ok), bool)
        return [
            "" if k else (REASON_SCALE_MISSING if s else REASON_CENTER_MISSING)
            for k, s in zip(self.ok, scale, strict=True)
        ]


def unclassifiable(
    center_present: np.ndarray, scale_present: np.ndarray, n_frames: int, cfg: PreprocessConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(centre missing, scale node missing) for windows with these counts of frames holding the
    centre and the scale node; the second only where the first is not. preprocess_windows and the
    streaming recognizer both use it."""
    center_bad = 1.0 - np.asarray(center_present) / n_frames > cfg.max_center_missing
    scale_bad = np.logical_and(cfg.scale, np.asarray(scale_present) == 0) & ~center_bad
    return center_bad, scale_bad


def classify_reason(center_present: int, scale_present: int, n_frames: int, cfg: PreprocessConfig) -> str:
    """Why one window cannot be classified ("" when it can), from `unclassifiable`."""
    center_bad, scale_bad = unclassifiable(
        np.asarray(center_present), np.asarray(scale_present), n_frames, cfg
    )
    return REASON_CENTER_MISSING if center_bad else (REASON_SCALE_MISSING if scale_bad else "")


def fill_missing(nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward-fill NaN nodes along the window axis (axis 1); returns filled, present, ever-present."""
    present = ~np.isnan(nodes).any(-1)  # [B, T, V]
    b, t, v = present.shape
    t_idx = np.arange(t)[None, :, None]
    last = np.maximum.accumulate(np.where(present, t_idx, -1), axis=1)
    first = present.argmax(axis=1)  # [B, V]; 0 when never present
    src = np.where(last >= 0, last, first[:, None, :])
    filled = np.take_along_axis(nodes, src[..., None].repeat(2, -1), axis=1)
    ever = present.any(axis=1)  # [B, V]
    return filled, present, ever


def features_from_centred(x: np.ndarray, present: np.ndarray, cfg: PreprocessConfig) -> np.ndarray:
    """Steps 4-6 on centred positions x [B, T, 8, 2] and present flags [B, T, 8]: features [B, T, 8, F].

    Frame-local except velocity, which looks `cfg.lookback` frames back (k), clamped to the first
    frame given (0 there): run on frames [a-k, b) of a window, rows k: equal those of the whole
    window (the streaming recognizer recomputes only the frames that changed this way).
    """
    if cfg.scale:
        width = np.linalg.norm(x[:, :, cfg.scale_node, :], axis=-1)  # [B, T]
        x = x / np.maximum(width, cfg.min_scale)[:, :, None, None]
    parts = [x]
    if cfg.velocity:
        lags = (cfg.velocity_lag, cfg.slow_velocity_lag) if cfg.slow_velocity_lag else (cfg.velocity_lag,)
        for k in lags:  # frames before the k-th look back to the first one given (0 in the first)
            v = (x - x[:, np.maximum(np.arange(x.shape[1]) - k, 0)]) / np.float32(k)
            parts.append(v * np.float32(cfg.velocity_gain) if cfg.velocity_gain != 1 else v)
    if cfg.object_relative:
        parts.append(x - x[:, :, cfg.object_node : cfg.object_node + 1, :])
    if cfg.present_feature:
        parts.append(present[..., None].astype(np.float32))
    x = np.concatenate(parts, axis=-1) if len(parts) > 1 else x
    return x.astype(np.float32, copy=False)


#: |normalised coordinate| beyond which a node counts as not detected: a finite 1e36 made every
#: probability NaN. Applied here and by the streaming recognizer, so training, evaluation and
#: live inference see the same frames.
MAX_COORDINATE = 10.0

#: A frame whose shoulders are closer than this (normalised image units) has its scale node
#: taken as not detected, so the window carries the last plausible width forward. One glitched
#: landmark on the other shoulder (or an operator turned side-on) divided that frame by the 0.02
#: floor: features 10-70 times their size in 40 windows, and an idle operator's window read as
#: push or stab at probability 1.0. The narrowest synthetic operator is ~0.17 wide; an adult
#: 4 m from a 60-degree camera ~0.09.
MIN_SHOULDER_WIDTH = 0.05


def sanitize_nodes(nodes: np.ndarray, cfg: PreprocessConfig | None = None) -> np.ndarray:
    """Nodes far outside the image as NaN (not detected), and with `cfg.scale` on, the scale node
    of a frame whose shoulders (nearly) coincide. NaN stays NaN (every test is False). Frame-local,
    so the streaming recognizer's per-frame cache stays exact. Never modifies `nodes`."""
    cfg = cfg or PreprocessConfig()
    far = ~(np.abs(nodes) <= MAX_COORDINATE) & ~np.isnan(nodes)
    out = np.where(far, np.float32(np.nan), nodes) if far.any() else nodes
    if cfg.scale:
        d = out[..., cfg.scale_node, :] - out[..., cfg.center_node, :]
        narrow = (d[..., 0] ** 2 + d[..., 1] ** 2) < MIN_SHOULDER_WIDTH**2  # NaN: False
        if np.any(narrow):
            out = out.copy() if out is nodes else out
            out[..., cfg.scale_node, :] = np.where(
                narrow[..., None], np.float32(np.nan), out[..., cfg.scale_node, :]
            )
    return out


def preprocess_windows(nodes: np.ndarray, cfg: PreprocessConfig | None = None) -> Windows:
    """Run the chain on raw windows [B, N_w, 8, 2] (or one window [N_w, 8, 2])."""
    cfg = cfg or PreprocessConfig()
    nodes = np.asarray(nodes, dtype=np.float32)
    single = nodes.ndim == 3
    if single:
        nodes = nodes[None]
    if nodes.ndim != 4 or nodes.shape[2:] != (FRAME_LAYOUT.n_nodes, 2):
        raise ValueError(f"windows must be [B, N_w, {FRAME_LAYOUT.n_nodes}, 2], got {nodes.shape}")
    nodes = sanitize_nodes(nodes, cfg)
    c = cfg.center_node
    present = ~np.isnan(nodes).any(-1)
    scale_missing = None
    if present.all():  # nothing to impute: the same result as the general branch, much cheaper
        ok = np.ones(nodes.shape[0], dtype=bool)
        x = nodes - nodes[:, :, c : c + 1, :]
    else:
        filled, present, ever = fill_missing(nodes)
        centre_missing, scale_missing = unclassifiable(
            present[:, :, c].sum(axis=1), present[:, :, cfg.scale_node].sum(axis=1), nodes.shape[1], cfg
        )
        ok = ~(centre_missing | scale_missing)
        x = filled - filled[:, :, c : c + 1, :]
        x = np.where(ever[:, None, :, None], x, 0.0)
        x = np.nan_to_num(x, nan=0.0)  # windows with no centre at all: not classifiable anyway
    x = features_from_centred(x, present, cfg)
    if single:
        return Windows(x[0:1], ok[0:1], present[0:1], None if scale_missing is None else scale_missing[0:1])
    return Windows(x, ok, present, scale_missing)
