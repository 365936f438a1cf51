"""Windows from keypoint sessions: labels, session-level splits and graph batches.

A session of N_f frames gives N_f - N_w + 1 moving windows (so N_v single-action clips give
N_s = N_v (N_f - N_w + 1), paper Section III.C). A window's label is the majority label of its
frames; frames labelled -1 (idle, transitions) count as "idle", which becomes the idle class when
the model has one and drops the window when it has only the paper's four classes.

Beyond the paper, `onset_frames` labels a window with what the operator is doing at its end
(the last frame's action, or idle) as soon as that fills `onset_frames` of it, before it is the
majority. With majority labels the model is taught to call an action only once it fills half the
window (1 s at N_w = 40), the FSM adds its K frames on top, and after the operator stops it is
taught to keep calling the action for another second; in between, around the 50 % crossing, it
flickers, and the flicker is where false commands came from. Onset labels teach it to follow the
operator `onset_frames` behind (`teleop train` uses 6 frames, 0.3 s) instead of 1 s, and give those
transition windows a definite label.

Splits are made over *sessions*, never windows, so overlapping windows of one take never sit on
both sides; they are seeded and stratified by session kind (cut / stab / flip / push / idle /
script). Batches are built directly as one big disjoint graph (features [B*N_w*8, F], a cached
edge_index for B windows, the batch vector), the same graph PyG's `Batch` would build, without
making one `Data` object per window.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from services.recognizer.preprocess import PreprocessConfig, preprocess_windows
from shared.layout import FRAME_LAYOUT
from shared.schemas import ACTION_CLASSES, IDLE
from shared.sessions import SessionData, load_session

log = logging.getLogger(__name__)


@dataclass
class Session:
    name: str
    data: SessionData
    kind: str  # cut | stab | flip | push | idle | script

    @property
    def is_scripted(self) -> bool:
        return self.kind == "script"


def session_kind(data: SessionData) -> str:
    kind = data.meta.get("kind")
    if isinstance(kind, str):
        return kind
    labs = np.unique(data.labels)
    if len(labs) == 1:
        return IDLE if labs[0] < 0 else data.classes[int(labs[0])]
    return "script"


def load_sessions(source: str | Path | Sequence[str | Path]) -> list[Session]:
    """All `.npz` sessions of a directory and its subdirectories (sorted), or the listed files.

    Subdirectories let one training set hold several generators' data side by side
    (`runs/data/mix/planar`, `runs/data/mix/3d`); a session is named by its path below `source`."""
    root: Path | None = None
    if isinstance(source, str | Path):
        src = Path(source)
        if src.is_dir():
            root = src
            paths = sorted(src.rglob("*.npz"))
            if not paths:
                raise FileNotFoundError(f"{src}: no .npz sessions in this directory")
        else:
            paths = [src]
    else:
        paths = [Path(p) for p in source]
    out = []
    for p in paths:
        data = load_session(p)
        if list(data.classes) != list(ACTION_CLASSES):
            raise ValueError(f"{p}: key 'classes' is {data.classes}, expected {list(ACTION_CLASSES)}")
        name = p.relative_to(root).with_suffix("").as_posix() if root is not None else p.stem
        out.append(Session(name, data, session_kind(data)))
    return out


def class_names(idle: bool) -> list[str]:
    return list(ACTION_CLASSES) + ([IDLE] if idle else [])


def window_labels(labels: np.ndarray, n_w: int, n_classes: int, onset_frames: int = 0) -> np.ndarray:
    """Label of every window (N_f - N_w + 1 of them): the majority, -1 frames voting for index
    len(ACTION_CLASSES); with `onset_frames` > 0, the label of the window's last frame (an action
    or idle) once it has at least that many frames in the window."""
    lab = np.where(labels < 0, len(ACTION_CLASSES), labels).astype(np.int64)
    n = len(lab) - n_w + 1
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    onehot = np.zeros((len(lab) + 1, len(ACTION_CLASSES) + 1), dtype=np.int64)
    onehot[1:][np.arange(len(lab)), lab] = 1
    cs = onehot.cumsum(0)
    counts = cs[n_w:] - cs[:-n_w]  # [n, 5]
    out = counts.argmax(1)
    if onset_frames > 0:
        last = lab[n_w - 1 :]
        ongoing = counts[np.arange(n), last] >= onset_frames
        out = np.where(ongoing, last, out)
    return out


@dataclass
class WindowSet:
    """Every (session, start) window of some sessions with its label, for one window size."""

    sessions: list[Session]
    n_w: int
    classes: list[str]
    cfg: PreprocessConfig = field(default_factory=PreprocessConfig)
    onset_frames: int = 0  # see window_labels; 0 = majority labels (the paper)
    index: np.ndarray = field(init=False)  # [n, 3]: session, start, label

    def __post_init__(self) -> None:
        rows = []
        for s_i, s in enumerate(self.sessions):
            y = window_labels(s.data.labels, self.n_w, len(self.classes), self.onset_frames)
            keep = y < len(self.classes)  # 4-class mode drops idle windows
            starts = np.nonzero(keep)[0]
            rows.append(np.stack([np.full(len(starts), s_i), starts, y[keep]], 1))
        self.index = np.concatenate(rows) if rows else np.zeros((0, 3), dtype=np.int64)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def labels(self) -> np.ndarray:
        return self.index[:, 2]

    def raw(self, rows: np.ndarray) -> np.ndarray:
        """Raw node windows [B, N_w, 8, 2] for the given rows of `index`."""
        out = np.empty((len(rows), self.n_w, FRAME_LAYOUT.n_nodes, 2), dtype=np.float32)
        for k, (s_i, start, _) in enumerate(self.index[rows]):
            out[k] = self.sessions[s_i].data.nodes[start : start + self.n_w]
        return out

    def batches(
        self,
        batch_size: int,
        rows: np.ndarray | None = None,
        shuffle: bool = False,
        rng: np.random.Generator | None = None,
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, np.ndarray]]:
        """Yield (x, edge_index, batch, y, rows) graph batches."""
        rows = np.arange(len(self)) if rows is None else rows
        if shuffle:
            rows = (rng or np.random.default_rng()).permutation(rows)
        for i in range(0, len(rows), batch_size):
            r = rows[i : i + batch_size]
            w = preprocess_windows(self.raw(r), self.cfg)
            x = torch.from_numpy(w.x.reshape(-1, w.x.shape[-1]))
            ei, batch = batch_graph(self.n_w, len(r))
            yield x, ei, batch, torch.from_numpy(self.index[r, 2].astype(np.int64)), r


@lru_cache(maxsize=16)
def batch_graph(n_w: int, n_graphs: int) -> tuple[torch.Tensor, torch.Tensor]:
    """edge_index and batch vector of `n_graphs` disjoint window graphs (cached)."""
    ei = torch.from_numpy(FRAME_LAYOUT.edge_index(n_w))
    per = n_w * FRAME_LAYOUT.n_nodes
    offs = torch.arange(n_graphs, dtype=torch.long) * per
    full = (ei[:, None, :] + offs[None, :, None]).reshape(2, -1)
    batch = torch.arange(n_graphs, dtype=torch.long).repeat_interleave(per)
    return full, batch


def split_sessions(
    sessions: Sequence[Session], fractions: tuple[float, float, float] = (0.7, 0.15, 0.15), seed: int = 0
) -> tuple[list[Session], list[Session], list[Session]]:
    """Seeded session-level split, stratified by session kind."""
    if abs(sum(fractions) - 1.0) > 1e-6:
        raise ValueError(f"split fractions must sum to 1, got {fractions}")
    rng = np.random.default_rng(seed)
    parts: tuple[list[Session], list[Session], list[Session]] = ([], [], [])
    kinds = sorted({s.kind for s in sessions})
    for kind in kinds:
        group = [s for s in sessions if s.kind == kind]
        order = rng.permutation(len(group))
        n_tr = int(round(fractions[0] * len(group)))
        n_va = int(round(fractions[1] * len(group)))
        if len(group) >= 3:
            n_tr = min(max(n_tr, 1), len(group) - 2)
            n_va = max(n_va, 1)
        for k, j in enumerate(order):
            parts[0 if k < n_tr else 1 if k < n_tr + n_va else 2].append(group[j])
    return parts
