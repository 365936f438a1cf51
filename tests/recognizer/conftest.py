"""Small synthetic sessions and a tiny trained checkpoint shared by the recognizer tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from services.operator_side.synthetic import Segment, generate_dataset, synthesize
from shared.schemas import ACTION_CLASSES


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sessions")
    generate_dataset(out, sessions=8, frames=60, idle_sessions=2, scripted_sessions=1, seed=3, progress=False)
    return out


@pytest.fixture()
def demo_nodes() -> np.ndarray:
    script = [Segment(None, 2.0), Segment("stab", 3.0), Segment(None, 2.0), Segment(ACTION_CLASSES[0], 3.0)]
    return synthesize(script, seed=11).nodes
