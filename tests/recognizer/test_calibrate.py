"""BatchNorm recalibration: running statistics become those of dropout-free activations."""

from __future__ import annotations

from pathlib import Path

import torch

from services.recognizer.model import forward_windows
from services.recognizer.preprocess import preprocess_windows
from services.recognizer.training.calibrate import recalibrate_batchnorm
from services.recognizer.training.dataset import WindowSet, class_names, load_sessions
from tests.helpers import random_model


def test_running_stats_equal_dropout_free_batch_statistics(tiny_data: Path) -> None:
    ws = WindowSet(load_sessions(tiny_data), 10, class_names(True))
    model = random_model()
    n = recalibrate_batchnorm(model, ws, n_windows=64, batch_size=64, seed=1)
    assert n == 64 and not model.training and model.dropout.p == 0.3
    import numpy as np

    rows = np.random.default_rng(1).permutation(len(ws))[:64]
    seen: list[torch.Tensor] = []
    hook = model.norms[0].register_forward_pre_hook(lambda mod, inp: seen.append(inp[0]))
    with torch.no_grad():
        forward_windows(model, torch.from_numpy(preprocess_windows(ws.raw(rows), ws.cfg).x))
    hook.remove()
    torch.testing.assert_close(model.norms[0].running_mean, seen[0].mean(0), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(model.norms[0].running_var, seen[0].var(0), atol=1e-5, rtol=1e-3)
