"""The structured window aggregation equals PyG's GCNConv; batching does not mix windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.recognizer.model import forward_windows
from services.recognizer.preprocess import PreprocessConfig, preprocess_windows
from services.recognizer.training.dataset import batch_graph
from services.recognizer.window_graph import window_norm
from shared.layout import FRAME_LAYOUT
from tests.helpers import random_model

F = PreprocessConfig().n_features


@pytest.mark.parametrize("pool", ["mean", "position"])
@pytest.mark.parametrize("n_w", [1, 2, 3, 10, 40])
def test_structured_forward_equals_pyg(n_w: int, pool: str) -> None:
    model = random_model(position_window=n_w if pool == "position" else 0)
    x = torch.randn(4, n_w, 8, F)
    ei, batch = batch_graph(n_w, 4)
    with torch.no_grad():
        ref = model(x.reshape(-1, F), ei, batch, 4)
        got = forward_windows(model, x)
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)


def test_window_norm_equals_gcn_norm() -> None:
    from torch_geometric.nn.conv.gcn_conv import gcn_norm
    from torch_geometric.utils import to_dense_adj

    n_w = 5
    ei = torch.from_numpy(FRAME_LAYOUT.edge_index(n_w))
    ei2, w = gcn_norm(ei, None, 8 * n_w)
    dense = to_dense_adj(ei2, edge_attr=w, max_num_nodes=8 * n_w)[0].T  # [target, source]
    z = torch.randn(n_w, 8, 4)
    ours = window_norm(n_w).aggregate(z.clone())
    torch.testing.assert_close(ours.reshape(-1, 4), dense @ z.reshape(-1, 4), atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("pool", ["mean", "position"])
def test_batch_of_n_equals_n_batches_of_one(demo_nodes: np.ndarray, pool: str) -> None:
    model = random_model(position_window=20 if pool == "position" else 0)
    wins = np.stack([demo_nodes[s : s + 20] for s in range(0, 100, 20)])
    x = torch.from_numpy(preprocess_windows(wins).x)
    ei, batch = batch_graph(20, len(wins))
    with torch.no_grad():
        together = model(x.reshape(-1, F), ei, batch, len(wins))
        apart = torch.cat([model(x[i].reshape(-1, F), *batch_graph(20, 1), 1) for i in range(len(wins))])
    torch.testing.assert_close(together, apart, atol=1e-5, rtol=1e-5)


def test_paper_architecture() -> None:
    from torch_geometric.nn import GCNConv

    model = random_model(n_classes=4)
    assert [type(c) for c in model.convs] == [GCNConv] * 3
    assert [c.out_channels for c in model.convs] == [128] * 3
    assert model.dropout.p == 0.3
    assert model.head.out_features == 4


def test_position_pool_starts_as_the_mean_pool_and_weighs_positions() -> None:
    mean = random_model()
    pos = random_model(position_window=10)
    with torch.no_grad():
        pos.time_logits.zero_()
    pos.load_state_dict({**mean.state_dict(), "time_logits": pos.time_logits})
    x = torch.randn(3, 10, 8, F)
    with torch.no_grad():
        torch.testing.assert_close(forward_windows(pos, x), forward_windows(mean, x))
        pos.time_logits.copy_(torch.tensor([-30.0] * 9 + [30.0]))  # all weight on the newest frame
        before = forward_windows(pos, x)
        older = x.clone()
        older[:, :5] = torch.randn(3, 5, 8, F)  # beyond the layers' 3-frame reach of the last frame
        torch.testing.assert_close(forward_windows(pos, older), before)
        assert not torch.allclose(forward_windows(mean, older), forward_windows(mean, x))


def test_model_config_refuses_unknown_pool_and_position_without_window() -> None:
    from services.recognizer.model import ModelConfig

    with pytest.raises(ValueError, match="pool must be one of"):
        ModelConfig(pool="max")
    with pytest.raises(ValueError, match="window length"):
        ModelConfig(pool="position")
    with pytest.raises(ValueError, match="integer number of frames"):
        ModelConfig(pool="position", window=40.0)  # type: ignore[arg-type]


def test_position_pool_refuses_graphs_of_another_window_length() -> None:
    model = random_model(position_window=10)
    ei, batch = batch_graph(5, 4)  # four 5-frame windows: as many nodes as two 10-frame ones
    with pytest.raises(ValueError, match="not 4 windows of 10 frames"):
        model(torch.randn(4 * 5 * 8, F), ei, batch, 4)


def test_model_leaves_no_pyg_template_file_behind(tmp_path) -> None:
    """PyG renders GCNConv's propagate into the temp folder and never deletes it: one file per
    process that builds a model. The model module removes it at exit (it is used while running)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, os\n"
        "from services.recognizer.model import SSTGCN, ModelConfig\n"
        "m = SSTGCN(ModelConfig())\n"
        "print(sorted(os.listdir(os.environ['TMPDIR'])))\n"
    )
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    during = out.stdout.strip().splitlines()[-1]
    assert "GCNConv_propagate" in during, during  # PyG still writes it (else this test tests nothing)
    assert [p.name for p in tmp_path.iterdir() if "torch_geometric" in p.name] == []
