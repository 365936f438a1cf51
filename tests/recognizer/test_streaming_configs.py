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
