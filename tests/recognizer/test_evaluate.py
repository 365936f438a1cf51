"""Segmental F1 by MS-TCN's definition (eval.py), and what scripted_metrics scores."""

from __future__ import annotations

import numpy as np
import pytest

from services.recognizer.preprocess import PreprocessConfig
from services.recognizer.training import evaluate
from services.recognizer.training.dataset import Session
from services.recognizer.training.evaluate import f1_from_counts, segment_counts, segmental_f1
from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData

IDLE = 4


def seq(*runs: tuple[int, int]) -> np.ndarray:
    return np.concatenate([np.full(n, c) for c, n in runs])


@pytest.mark.parametrize(
    ("truth", "pred", "th", "want"),
    [
        # the third predicted cut overlaps the first truth cut best, already hit: a false
        # positive (searching only unhit truth segments matched it to the short one: 0.8)
        (seq((0, 10), (IDLE, 1), (0, 2)), seq((0, 4), (1, 1), (0, 8)), 0.1, 0.4),
        (seq((0, 10), (IDLE, 1), (0, 2)), seq((0, 4), (1, 1), (0, 8)), 0.5, 0.0),
        (seq((IDLE, 5), (0, 10), (IDLE, 5), (1, 10)), seq((IDLE, 5), (0, 10), (IDLE, 5), (1, 10)), 0.5, 1.0),
        (seq((0, 20)), seq((0, 8), (2, 1), (0, 11)), 0.25, 0.5),
        (seq((IDLE, 10)), seq((IDLE, 10)), 0.1, 0.0),  # nothing to find: 0 as in MS-TCN (was 1.0)
    ],
)
def test_segmental_f1_matches_ms_tcn(truth: np.ndarray, pred: np.ndarray, th: float, want: float) -> None:
    assert segmental_f1(truth, pred, th, ignore=IDLE) == pytest.approx(want)


def test_counts_pool_over_sessions() -> None:
    """One action found of one, none of five: pooled 0.286 (the mean of per-session F1s said 0.5)."""
    a = (seq((IDLE, 5), (0, 10), (IDLE, 5)),) * 2
    b_truth = seq(*[(c, 10) for c in (0, IDLE, 1, IDLE, 2, IDLE, 3, IDLE, 0)])
    b = (b_truth, seq((IDLE, 90)))
    counts = np.sum([segment_counts(t, p, 0.1, ignore=IDLE) for t, p in (a, b)], axis=0)
    assert tuple(counts) == (1, 0, 5)
    assert f1_from_counts(*counts) == pytest.approx(2 / 7)


def test_a_four_class_model_is_segmented_on_its_own_predictions(monkeypatch: pytest.MonkeyPatch) -> None:
    """Frames on idle truth were overwritten with idle before segmenting, so a 4-class model's
    segments ended where the truth's did: one answering 'cut' everywhere scored 0.5 at F1@50."""
    labels = seq((-1, 30), (0, 30), (-1, 30), (1, 30), (-1, 30)).astype(np.int16)
    data = SessionData(nodes=np.zeros((len(labels), 8, 2), np.float32), labels=labels)

    def all_cut(model, nodes, n_w, cfg):  # the model's output; the scoring under test is real
        return np.zeros(len(nodes), np.int64), np.ones(len(nodes), bool)

    monkeypatch.setattr(evaluate, "frame_predictions", all_cut)
    m = evaluate.scripted_metrics(
        None, [Session("s", data, "script")], 1, list(ACTION_CLASSES), PreprocessConfig()
    )
    want = f1_from_counts(
        *segment_counts(np.where(labels < 0, IDLE, labels), np.zeros(len(labels)), 0.5, IDLE)
    )
    assert m["f1"]["F1@50"] == pytest.approx(want) == 0.0
    assert m["f1"]["F1@10"] == pytest.approx(2 / 3)
