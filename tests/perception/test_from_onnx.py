"""`train --model X.onnx`: the shipped export rebuilt as a trainable ultralytics model (training/from_onnx.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from services.recognizer.perception.settings import DEFAULT_WEIGHTS
from services.recognizer.perception.training.dataset import render
from services.recognizer.perception.training.from_onnx import FromOnnxError, onnx_to_pt


def test_the_rebuilt_model_computes_what_the_export_does_and_has_real_batch_norms(tmp_path: Path) -> None:
    import torch

    images = [cv2.imdecode(np.frombuffer(render(k, 9)[0], np.uint8), cv2.IMREAD_COLOR) for k in range(4)]
    out = onnx_to_pt(DEFAULT_WEIGHTS, tmp_path / "from_onnx.pt", images)  # raises if outputs differ
    ckpt = torch.load(out, map_location="cpu", weights_only=False)
    model = ckpt["model"]
    assert model.names == {0: "sponge"}
    bn = model.model[0].bn
    # measured moments, not identity batch norms (which the first training step would renormalise)
    assert not torch.allclose(bn.running_mean, torch.zeros_like(bn.running_mean))
    assert torch.allclose(bn.weight, torch.sqrt(bn.running_var + bn.eps), atol=1e-5)


def test_an_onnx_file_that_is_not_the_yolo11n_export_is_refused(tmp_path: Path) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"no model")
    with pytest.raises(FromOnnxError, match="not an ONNX model"):
        onnx_to_pt(junk, tmp_path / "x.pt", [])
