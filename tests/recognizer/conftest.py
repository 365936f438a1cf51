"""Small synthetic sessions and a tiny trained checkpoint shared by the recognizer tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from services.operator_side.synthetic import Segment, generate_dataset, synthesize
from services.recognizer.model import SSTGCN, ModelConfig
from services.recognizer.preprocess import PreprocessConfig
from services.recognizer.training.train_config import TrainConfig
from shared.schemas import ACTION_CLASSES


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def random_model(n_classes: int = 5, seed: int = 0, position_window: int = 0) -> SSTGCN:
    """An eval-mode model with non-trivial BatchNorm statistics (so folding is really tested).

    `position_window` > 0: the position pool over that many frames, with far-from-uniform weights.
    """
    torch.manual_seed(seed)
    pool = {"pool": "position", "window": position_window} if position_window else {}
    m = SSTGCN(ModelConfig(in_channels=PreprocessConfig().n_features, n_classes=n_classes, **pool))
    with torch.no_grad():
        if position_window:
            m.time_logits.normal_(0.0, 1.5)
        for bn in m.norms:
            bn.running_mean.normal_(0.0, 0.1)
            bn.running_var.uniform_(0.5, 2.0)
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.normal_(0.0, 0.1)
    return m.eval()


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sessions")
    generate_dataset(out, sessions=8, frames=60, idle_sessions=2, scripted_sessions=1, seed=3, progress=False)
    return out


@pytest.fixture()
def demo_nodes() -> np.ndarray:
    script = [Segment(None, 2.0), Segment("stab", 3.0), Segment(None, 2.0), Segment(ACTION_CLASSES[0], 3.0)]
    return synthesize(script, seed=11).nodes


def tiny_train_config(out: Path, **overrides: object) -> TrainConfig:
    """Small windows and batches: many cheap steps, so a few seconds of training suffice."""
    base: dict[str, object] = dict(
        data=out,
        out=out,
        window=10,
        idle=False,
        epochs=6,
        batch_size=8,
        train_stride=2,
        eval_stride=2,
        split=(0.5, 0.25, 0.25),
        progress=False,
        plots=True,
        seed=0,
    )
    return TrainConfig(**{**base, **overrides})  # type: ignore[arg-type]
