"""`teleop robustness` perturbations and table, and `teleop ablate`, on tiny data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.operator_side.synthetic import generate_dataset
from services.recognizer.training.ablate import run_ablation
from services.recognizer.training.dataset import load_sessions
from services.recognizer.training.robustness import (
    PERTURBATIONS,
    landmark_dropout,
    object_bursts,
    operator_scale,
    robustness_table,
    shift,
    tempo,
    to_markdown,
)
from shared.sessions import SessionData


def _session(n: int = 100) -> SessionData:
    rng = np.random.default_rng(0)
    nodes = (0.4 + 0.2 * rng.uniform(size=(n, 8, 2))).astype(np.float32)
    labels = np.repeat(np.array([-1, 2]), n // 2)
    return SessionData(nodes=nodes, labels=labels, classes=["cut", "stab", "flip", "push"], fps=20.0, meta={})


def test_tempo_resamples_time_and_labels() -> None:
    d = _session()
    slow, fast = tempo(0.7)(d, np.random.default_rng(0)), tempo(1.4)(d, np.random.default_rng(0))
    assert len(slow.nodes) == len(np.arange(0, 99, 0.7)) and len(fast.nodes) == len(np.arange(0, 99, 1.4))
    assert len(slow.labels) == len(slow.nodes)
    # the label boundary stays at the same point of the motion
    assert (
        abs(np.argmax(slow.labels == 2) * 0.7 - 50) <= 1
        and abs(np.argmax(fast.labels == 2) * 1.4 - 50) <= 1.4
    )
    np.testing.assert_allclose(slow.nodes[0], d.nodes[0])


def test_shift_moves_nodes_and_blanks_those_pushed_out_of_view() -> None:
    d = _session()
    d.nodes[0, 3] = [1.02, 0.5]
    out = shift(0.05, 0.0)(d, np.random.default_rng(0))
    np.testing.assert_allclose(out.nodes[1], d.nodes[1] + [0.05, 0.0], rtol=0, atol=1e-6)
    assert np.isnan(out.nodes[0, 3]).all(), "a node pushed past the edge must be missing in both coordinates"


def test_operator_scale_keeps_the_body_centre() -> None:
    d = _session()
    out = operator_scale(1.2)(d, np.random.default_rng(0))
    np.testing.assert_allclose(
        np.nanmean(out.nodes[:, :2], (0, 1)), np.nanmean(d.nodes[:, :2], (0, 1)), atol=1e-5
    )


def test_dropouts_hit_only_their_own_nodes() -> None:
    d = _session(2000)
    lm = landmark_dropout(0.10)(d, np.random.default_rng(1))
    missing = np.isnan(lm.nodes[..., 0])
    assert 0.08 < missing[:, :7].mean() < 0.12 and not missing[:, 7].any()
    ob = object_bursts(0.20)(d, np.random.default_rng(1))
    missing = np.isnan(ob.nodes[..., 0])
    assert missing[:, 7].mean() >= 0.20 and not missing[:, :7].any()


def test_robustness_table_on_the_shipped_checkpoint(tiny_data: Path) -> None:
    result = robustness_table(None, load_sessions(tiny_data), seed=0, stride=2)
    rows = result["rows"]
    assert list(rows) == list(PERTURBATIONS)
    assert all(0.0 <= m["accuracy"] <= 1.0 for m in rows.values())
    # features are relative to the shoulder and scaled by its width: these rows equal "none" exactly
    for name in ("camera shift (+0.05, +0.03)", "camera back (zoom 0.93)", "operator scale 0.8"):
        assert rows[name]["accuracy"] == pytest.approx(rows["none"]["accuracy"], abs=1e-9), name
    md = to_markdown(result)
    assert md.count("\n") == len(PERTURBATIONS) + 2 and "| slower operator (0.7x) |" in md


def test_ablation_trains_each_window_and_skips_too_long_ones(tmp_path: Path) -> None:
    data = tmp_path / "clips"
    generate_dataset(data, sessions=20, frames=60, seed=4, progress=False)
    out = tmp_path / "ablate"
    result = run_ablation(data, out, windows=[2, 10, 80], epochs=1, train_stride=4)
    assert [r["N_w"] for r in result["rows"]] == [2, 10]  # 80 > the 60-frame sessions: skipped
    for r in result["rows"]:
        assert r["N_s"] == result["sessions"] * (60 - r["N_w"] + 1)  # the paper's N_s = N_v (N_f - N_w + 1)
        assert 0.0 <= r["test"] <= 1.0 and r["epochs"] == 1
    assert [r["N_w"] for r in json.loads((out / "ablation.json").read_text())["rows"]] == [2, 10]
    assert (out / "ablation.png").stat().st_size > 1000 and "| 10 |" in (out / "ablation.md").read_text()
