"""Continual streaming equals a full recompute with the paper's features too (no velocity), and
non-finite class scores give no label."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.operator_side.synthetic import DEMO_SCRIPT, OperatorProfile, synthesize
from services.recognizer.model import SSTGCN, ModelConfig
from services.recognizer.preprocess import PreprocessConfig
from services.recognizer.streaming import REASON_NONFINITE, StreamingRecognizer
from services.recognizer.training.dataset import class_names
from tests.helpers import random_model


@pytest.mark.parametrize(
    "cfg", [PreprocessConfig(velocity=False), PreprocessConfig(scale=False, velocity=False)]
)
def test_continual_equals_full_recompute_without_velocity(cfg) -> None:
    torch.manual_seed(0)
    model = SSTGCN(ModelConfig(in_channels=cfg.n_features, n_classes=5)).eval()
    nodes = synthesize(DEMO_SCRIPT[:3], seed=5, operator=OperatorProfile(dropout=0.15, burst_rate=0.8)).nodes[
        :200
    ]
    cont = StreamingRecognizer(model, 8, class_names(True), cfg, continual=True)
    full = StreamingRecognizer(model, 8, class_names(True), cfg, continual=False)
    for f in nodes:
        a, b = cont.push(f), full.push(f)
        if a.probabilities is not None:
            np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=0, atol=1e-6)


def test_non_finite_scores_are_no_label() -> None:
    model = random_model()
    with torch.no_grad():
        model.head.bias.fill_(float("nan"))
    rec = StreamingRecognizer(model, 6, class_names(True))
    for f in synthesize(DEMO_SCRIPT[:1], seed=1).nodes[:6]:
        out = rec.push(f)
    assert out.ready and out.label is None and out.reason == REASON_NONFINITE


#: The shipped file's features (docs/model.md, *Feature scale*): velocity over 5 frames, gained,
#: and each node relative to the object.
LAGGED = PreprocessConfig(velocity_lag=5, velocity_gain=10.0, object_relative=True)
SLOW = PreprocessConfig(velocity_lag=5, slow_velocity_lag=15, velocity_gain=10.0, object_relative=True)


@pytest.mark.parametrize("cfg", [LAGGED, SLOW], ids=["lag5", "lag5+15"])
@pytest.mark.parametrize("n_w", [8, 40])
def test_lagged_velocity_and_object_relative_stream_like_a_batch(n_w: int, cfg: PreprocessConfig) -> None:
    """A frame's velocity now looks 5 frames back, so the first 5 frames change at every slide and
    the new frame needs the 5 before it: the continual path must still equal a batch window."""
    from services.recognizer.model import forward_windows
    from services.recognizer.preprocess import preprocess_windows

    torch.manual_seed(0)
    model = SSTGCN(ModelConfig(in_channels=cfg.n_features, n_classes=5)).eval()
    nodes = synthesize(DEMO_SCRIPT[:3], seed=5, operator=OperatorProfile(dropout=0.15, burst_rate=0.8)).nodes[
        :200
    ]
    cont = StreamingRecognizer(model, n_w, class_names(True), cfg, continual=True)
    checked = partial = 0
    for t, f in enumerate(nodes):
        out = cont.push(f)
        if out.probabilities is None:
            continue
        w = preprocess_windows(nodes[t - n_w + 1 : t + 1], cfg)
        with torch.no_grad():
            ref = torch.softmax(forward_windows(model, torch.from_numpy(w.x)), -1).numpy()[0]
        np.testing.assert_allclose(out.probabilities, ref, atol=1e-5)
        checked += 1
        partial += out.recomputed_frames < n_w
    assert checked > 100
    if n_w == 40:
        assert partial > checked // 2  # still continual, not a full recompute every frame


def test_lagged_velocity_looks_k_frames_back() -> None:
    from services.recognizer.preprocess import preprocess_windows

    t = np.arange(12, dtype=np.float32)
    nodes = np.zeros((12, 8, 2), np.float32)
    nodes[:, 1, 0] = 1.0  # shoulder width 1
    nodes[:, 5, 0] = 0.1 * t  # the index finger moves 0.1 a frame
    x = preprocess_windows(
        nodes, PreprocessConfig(velocity_lag=4, velocity_gain=2.0, object_relative=True)
    ).x[0]
    assert x.shape[-1] == 7  # position, velocity, relative to the object, present
    # frame 8 looks back to frame 4: (0.8 - 0.4) / 4 * 2; frame 2 to frame 0: (0.2 - 0) / 4 * 2
    assert x[8, 5, 2] == pytest.approx(0.2) and x[2, 5, 2] == pytest.approx(0.1)
    np.testing.assert_allclose(x[:, 5, 4], x[:, 5, 0] - x[:, 7, 0])
    with pytest.raises(ValueError, match="velocity_lag"):
        PreprocessConfig(velocity_lag=0)
    with pytest.raises(ValueError, match="velocity_gain"):
        PreprocessConfig(velocity_gain=-1.0)
    with pytest.raises(ValueError, match="slow_velocity_lag"):
        PreprocessConfig(slow_velocity_lag=-2)
    y = preprocess_windows(nodes, PreprocessConfig(velocity_lag=4, slow_velocity_lag=8, velocity_gain=2.0)).x[
        0
    ]
    assert y.shape[-1] == 7  # position, velocity, slow velocity, present
    np.testing.assert_allclose(y[..., 2:4], x[..., 2:4])
    assert y[10, 5, 4] == pytest.approx((1.0 - 0.2) / 8 * 2)  # frame 10 looks back to frame 2
