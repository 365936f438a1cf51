"""BatchNorm recalibration: recompute each BatchNorm's statistics with dropout off, after training.

The paper's block is GCNConv -> BatchNorm -> LeakyReLU -> Dropout, so the next layer's BatchNorm
learns its running variance from dropped-out inputs during training but sees full inputs at test
time (the "variance shift" between dropout and BatchNorm). Re-estimating the running mean and
variance on training windows with dropout disabled, weights untouched, removes the mismatch: on
the shipped model's validation windows it moved accuracy from about 75 % to 90 % at an
intermediate epoch. `train` runs it at the end of every training run (it keeps whichever of the
two statistics scores better on validation); `teleop calibrate` applies it to an existing checkpoint.

    teleop calibrate --checkpoint runs/train/w40/checkpoint.pt --data runs/data/train
"""

from __future__ import annotations

import numpy as np
import torch

from services.recognizer.model import SSTGCN, forward_windows
from services.recognizer.preprocess import preprocess_windows
from services.recognizer.training.dataset import WindowSet

CALIBRATION_WINDOWS = 4096


@torch.no_grad()
def recalibrate_batchnorm(
    model: SSTGCN, ws: WindowSet, n_windows: int = CALIBRATION_WINDOWS, seed: int = 0, batch_size: int = 128
) -> int:
    """Replace every BatchNorm's running statistics by their average over training windows, dropout off."""
    rows = np.random.default_rng(seed).permutation(len(ws))[:n_windows]
    p = model.dropout.p
    for bn in model.norms:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the calibration batches
    model.train()
    model.dropout.p = 0.0
    try:
        for i in range(0, len(rows), batch_size):
            x = torch.from_numpy(preprocess_windows(ws.raw(rows[i : i + batch_size]), ws.cfg).x)
            forward_windows(model, x)
    finally:
        model.dropout.p = p
        for bn in model.norms:
            bn.momentum = 0.1
        model.eval()
    return len(rows)
