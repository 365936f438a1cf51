"""Checkpoint files: weights plus everything needed to run them (layout, window, classes, preprocessing).

A checkpoint is a plain dict saved with `torch.save` and read back with `weights_only=True`
(no pickled classes), so it is small and safe to load:

    {"format": "teleop.sstgcn/1", "state_dict": ..., "model": ModelConfig fields,
     "layout": {"name", "nodes", "edges", "center"}, "window_size": 40, "fps": 20.0,
     "classes": ["cut", "stab", "flip", "push", "idle"], "preprocess": PreprocessConfig fields,
     "metrics": {...}, "train": {...}, "gate": {...} (the unfamiliar-motion gate; may be absent)}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from services.recognizer.gate import FamiliarityGate
from services.recognizer.model import SSTGCN, ModelConfig
from services.recognizer.preprocess import PreprocessConfig
from shared.files import atomic_write_with
from shared.layout import LAYOUTS, FrameLayout
from shared.schemas import ACTION_CLASSES, IDLE

FORMAT = "teleop.sstgcn/1"
SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "sstgcn_w40.pt"


class CheckpointError(ValueError):
    """A checkpoint file is missing or does not hold what a recognizer needs."""


@dataclass
class Checkpoint:
    model: SSTGCN
    layout: FrameLayout
    window_size: int
    classes: list[str]
    preprocess: PreprocessConfig
    fps: float = 20.0
    metrics: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    gate: dict[str, Any] = field(default_factory=dict)  # gate.FamiliarityGate fields; {} = none fitted

    @property
    def onset_frames(self) -> int:
        """The window-label rule it was trained with (dataset.window_labels); 0 = majority."""
        return int(self.train.get("onset_frames", 0) or 0)


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Write `ckpt` to `path`: the complete new file, or the old one if interrupted, never a cut-off
    one (a Ctrl-C just after an epoch left a checkpoint.pt that no longer loaded)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lay = ckpt.layout
    blob = {
        "format": FORMAT,
        "state_dict": {k: v.detach().cpu().clone() for k, v in ckpt.model.state_dict().items()},
        "model": ckpt.model.cfg.to_dict(),
        "layout": {
            "name": lay.name,
            "nodes": list(lay.nodes),
            "edges": [list(e) for e in lay.edges],
            "center": lay.center,
        },
        "window_size": int(ckpt.window_size),
        "fps": float(ckpt.fps),
        "classes": list(ckpt.classes),
        "preprocess": ckpt.preprocess.to_dict(),
        "metrics": ckpt.metrics,
        "train": ckpt.train,
        "gate": ckpt.gate,
    }
    return atomic_write_with(path, lambda fh: torch.save(blob, fh))


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _train_table_problem(train: dict[str, Any]) -> str:
    """What is wrong with the training settings a checkpoint records ("" when nothing)."""
    for key in ("seed", "onset_frames", "eval_stride"):
        if key in train and not (_is_int(train[key]) and train[key] >= 0):
            return f"{key} must be a whole number >= 0, got {train[key]!r}"
    tempo = train.get("tempo_augment")
    if tempo is not None and not (
        isinstance(tempo, list | tuple) and len(tempo) == 2 and all(_is_number(v) and v > 0 for v in tempo)
    ):
        return f"tempo_augment must be [low, high] (two numbers > 0), got {tempo!r}"
    split = train.get("split")
    if split is not None and not (
        isinstance(split, list | tuple) and len(split) == 3 and all(_is_number(v) and v >= 0 for v in split)
    ):
        return f"split must be three fractions, got {split!r}"
    return ""


def load_checkpoint(path: str | Path | None = None) -> Checkpoint:
    """Load a checkpoint (None = the shipped one) into an eval-mode model."""
    path = Path(path) if path is not None else SHIPPED_CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        # torch's own message can be a bare number (a KeyError on a text file): name the type
        raise CheckpointError(
            f"{path}: not a readable torch checkpoint (corrupt or another kind of file: "
            f"{type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: key 'format' must be {FORMAT!r}")
    for key in ("state_dict", "model", "layout", "window_size", "classes", "preprocess"):
        if key not in blob:
            raise CheckpointError(f"{path}: key '{key}' missing")

    def bad(key: str, why: str) -> CheckpointError:
        return CheckpointError(f"{path}: key '{key}' {why}")

    lay = blob["layout"]
    layout = LAYOUTS.get(lay.get("name")) if isinstance(lay, dict) else None
    if (
        layout is None
        or [list(e) for e in layout.edges] != lay.get("edges")
        or list(layout.nodes) != lay.get("nodes")
    ):
        name = lay.get("name") if isinstance(lay, dict) else lay
        raise bad("layout", f"does not match a known layout ({name!r})")
    classes = blob["classes"]
    if not isinstance(classes, list | tuple) or not all(isinstance(c, str) for c in classes):
        raise bad("classes", f"must be a list of class names, got {classes!r}")
    unknown = [c for c in classes if c not in (*ACTION_CLASSES, IDLE)]
    if unknown or len(set(classes)) != len(classes):
        raise bad("classes", f"must be distinct names among {[*ACTION_CLASSES, IDLE]}, got {list(classes)}")
    window_size = blob["window_size"]
    if not _is_int(window_size):  # 40.9 was cut to 40
        raise bad("window_size", f"must be an integer, got {window_size!r}")
    if window_size < 1:
        raise bad("window_size", f"must be >= 1, got {window_size}")
    built: dict[str, Any] = {}
    for key, make in (("model", ModelConfig), ("preprocess", PreprocessConfig)):
        if not isinstance(blob[key], dict):
            raise bad(key, f"must be a table of settings, got {type(blob[key]).__name__}")
        try:
            built[key] = make(**blob[key])
        except (TypeError, ValueError) as exc:
            raise bad(key, f"does not fit {make.__name__} ({exc})") from None
    cfg = built["model"]
    if cfg.n_classes != len(classes):
        raise bad("classes", f"has {len(classes)} names, model has {cfg.n_classes} outputs")
    if cfg.pool == "position" and cfg.window != window_size:
        raise bad("window_size", f"is {window_size}, the model pools {cfg.window} frame positions")
    n_features = built["preprocess"].n_features
    if cfg.in_channels != n_features:
        raise bad(
            "preprocess",
            f"makes {n_features} features per node, the model takes {cfg.in_channels} (model.in_channels)",
        )
    try:
        model = SSTGCN(cfg)
    except (RuntimeError, TypeError, ValueError) as exc:  # e.g. a negative hidden size
        raise bad("model", f"does not build an S-ST-GCN ({exc})") from None
    try:
        model.load_state_dict(blob["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise bad("state_dict", f"does not fit the model ({exc})") from None
    model.eval()
    fps = blob.get("fps", 20.0)
    if not _is_number(fps) or not 0 < fps <= 1000:
        raise bad("fps", f"must be a frame rate in (0, 1000], got {fps!r}")
    extras = {}
    for key in ("metrics", "train"):
        value = blob.get(key, {})
        if not isinstance(value, dict):
            raise bad(key, f"must be a table, got {type(value).__name__}")
        extras[key] = dict(value)
    why = _train_table_problem(extras["train"])
    if why:  # read later by eval / calibrate, which crashed on them without naming the file
        raise bad("train", why)
    gate = blob.get("gate") or {}
    if not isinstance(gate, dict):
        raise bad("gate", f"must be a table, got {type(gate).__name__}")
    try:
        FamiliarityGate.from_dict(gate)
    except (TypeError, ValueError) as exc:
        raise bad("gate", f"does not fit the familiarity gate ({exc})") from None
    return Checkpoint(
        model=model,
        layout=layout,
        window_size=window_size,
        classes=list(classes),
        preprocess=built["preprocess"],
        fps=float(fps),
        metrics=extras["metrics"],
        train=extras["train"],
        path=path,
        gate=dict(gate),
    )
