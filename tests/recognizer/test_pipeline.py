"""The recognizer's pipeline (streaming S-ST-GCN + FSM) on a scripted synthetic operator, in process:
every action segment is executed as its action, nothing new starts during idle stretches."""

from __future__ import annotations

import numpy as np
import pytest

from services.operator_side.synthetic import Segment, synthesize
from services.recognizer.service import RecognitionPipeline
from services.recognizer.settings import RecognizerSettings
from shared.schemas import ACTION_CLASSES, Observation

SCRIPT = [
    Segment(None, 3.0),
    Segment("flip", 5.5),
    Segment(None, 2.5),
    Segment("cut", 5.5),
    Segment(None, 2.5),
    Segment("stab", 5.5),
    Segment(None, 2.5),
    Segment("push", 6.0),
    Segment(None, 3.0),
]


def _segments(labels: np.ndarray, fps: float) -> list[tuple[int, float, float]]:
    out, start = [], 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            out.append((int(labels[start]), start / fps, i / fps))
            start = i
    return out


@pytest.mark.parametrize("seed", [5, 6])
def test_pipeline_executes_each_scripted_action(seed: int) -> None:
    data = synthesize(SCRIPT, fps=20.0, seed=seed)
    pipe = RecognitionPipeline(RecognizerSettings(), "test")
    recs = []
    for t in range(data.n_frames):
        obs = Observation(
            session="test",
            seq=t,
            frame_time=t / 20.0,
            nodes=data.nodes[t],
            source="synthetic",
            truth=int(data.labels[t]),
        )
        recs.append(pipe.push(obs, now=t / 20.0))
    assert recs[0].label is None and recs[0].window_fill < 0.1
    assert recs[-1].window_fill == 1.0
    segments = _segments(data.labels, 20.0)
    starts = [tr for tr in pipe.fsm.transitions if tr.after in ACTION_CLASSES]
    for label, onset, end in segments:
        if label < 0:
            continue
        name = ACTION_CLASSES[label]
        mine = [tr for tr in starts if onset - 1.0 <= tr.time < end]
        assert mine and mine[0].after == name, (name, onset, [(tr.after, round(tr.time, 2)) for tr in starts])
        assert all(tr.after == name for tr in mine), (name, [(tr.after, round(tr.time, 2)) for tr in mine])
        assert mine[0].time - onset < 3.0
    idle_frames = [r for r, lab in zip(recs, data.labels, strict=True) if lab < 0 and r.label is not None]
    idle_acc = np.mean([r.label == "idle" for r in idle_frames])
    assert idle_acc > 0.8, idle_acc
