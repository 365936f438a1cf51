"""What a training run of the S-ST-GCN is configured with, kept apart from the trainer.

It lives in its own torch-free module so the CLI can take its flags' defaults from here (one
place for them) without importing torch just to print `teleop train --help`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class TrainConfig:
    data: Path
    out: Path
    window: int = 40
    idle: bool = True
    epochs: int = 40
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-2
    lr_factor: float = 0.5
    lr_patience: int = 10
    schedule: str = "plateau"  # plateau (the paper's) | cosine
    early_stop: int = 12
    seed: int = 0
    train_stride: int = 8
    eval_stride: int = 4
    max_minutes: float = 0.0  # 0 = no time limit
    onset_frames: int = 6  # label a window with its ongoing action once it fills this many frames
    threads: int = 1
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    progress: bool = True
    plots: bool = True
    checkpoint_name: str = "checkpoint.pt"
    init: Path | None = None  # start from this checkpoint's weights (fine-tuning)
    tempo_augment: tuple[float, float] | None = None  # add a copy of each training session at U(lo, hi) tempo
    augment: tuple[str, ...] = ()  # window augmentations drawn per training batch (augment.WINDOW_AUGMENTS)
    pool: str | None = (
        None  # position | mean (the paper's) | None: the --init checkpoint's, else DEFAULT_POOL
    )
    extra: dict[str, Any] = field(default_factory=dict)
