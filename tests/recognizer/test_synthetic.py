"""The synthetic operator: shapes, labels, scripts, variation and determinism."""

from __future__ import annotations

import numpy as np

from services.operator_side.synthetic import (
    DEMO_SCRIPT,
    OperatorProfile,
    Segment,
    SyntheticOperator,
    synthesize,
)
from shared.schemas import ACTION_CLASSES


def test_demo_script_labels_and_shape() -> None:
    d = synthesize(DEMO_SCRIPT, fps=20.0, seed=0)
    total = sum(s.duration_s for s in DEMO_SCRIPT)
    assert d.nodes.shape == (int(round(total * 20)), 8, 2) and d.nodes.dtype == np.float32
    assert d.labels[: 3 * 20].tolist() == [-1] * 60  # idle start
    seen = [int(v) for v in d.labels if v >= 0]
    order = [seen[0]] + [b for a, b in zip(seen, seen[1:], strict=False) if a != b]
    assert [ACTION_CLASSES[i] for i in order] == ["stab", "cut", "push", "flip"]
    assert d.labels[-40:].tolist() == [-1] * 40  # idle end


def test_single_action_clip_is_fully_labelled() -> None:
    d = synthesize([Segment("push", 7.5)], seed=2)
    assert d.n_frames == 150 and (d.labels == ACTION_CLASSES.index("push")).all()


def test_actions_look_as_described() -> None:
    prof = OperatorProfile()

    def rel(action: str | None) -> np.ndarray:
        return synthesize([Segment(action, 7.5)], seed=4, operator=prof, clean=True).nodes

    cut, stab, push, flip, idle = (rel(a) for a in ("cut", "stab", "push", "flip", None))
    # cut saws horizontally, stab moves vertically, push moves the object sideways, flip lifts it
    assert cut[:, 5, 0].std() > 2 * cut[:, 5, 1].std()
    assert stab[:, 5, 1].std() > 2 * stab[:, 5, 0].std()
    assert push[:, 7, 0].std() > 5 * cut[:, 7, 0].std() + 1e-3
    assert flip[:, 7, 1].std() > 1e-3 and cut[:, 7, 1].std() < 1e-6
    # idle: the hand is further from the object than while acting
    dist = lambda n: np.linalg.norm(n[:, 5] - n[:, 7], axis=1).mean()  # noqa: E731
    assert dist(idle) > 1.5 * max(dist(cut), dist(stab))


def test_dropouts_jitter_and_determinism() -> None:
    prof = OperatorProfile(dropout=0.1, burst_rate=0.5)
    a = synthesize(DEMO_SCRIPT, seed=7, operator=prof)
    b = synthesize(DEMO_SCRIPT, seed=7, operator=prof)
    np.testing.assert_array_equal(a.nodes, b.nodes)
    frac = np.isnan(a.nodes[..., 0]).mean()
    assert 0.05 < frac < 0.4
    c = synthesize(DEMO_SCRIPT, seed=8)
    assert not np.allclose(np.nan_to_num(a.nodes), np.nan_to_num(c.nodes))


def test_random_operators_vary_size_and_position() -> None:
    rng = np.random.default_rng(0)
    profs = [OperatorProfile.random(rng) for _ in range(50)]
    assert np.ptp([p.scale for p in profs]) > 0.08 and np.ptp([p.speed for p in profs]) > 0.4
    assert np.ptp([p.camera_dx for p in profs]) > 0.03


def test_iterator_yields_the_session_frame_by_frame() -> None:
    frames = list(SyntheticOperator(DEMO_SCRIPT, fps=20.0, seed=3).frames())
    d = synthesize(DEMO_SCRIPT, fps=20.0, seed=3)
    assert len(frames) == d.n_frames
    np.testing.assert_array_equal(frames[100][0], d.nodes[100])
    assert frames[100][1] == d.labels[100]


def test_a_very_low_frame_rate_still_ends() -> None:
    """Below 1.25 fps the idle generator's steps rounded to 0 frames and it looped for ever (the
    operator's --fps takes any positive rate)."""
    assert synthesize([Segment(None, 5.0)], fps=0.2).n_frames == 1
    assert synthesize([Segment(None, 60.0), Segment("cut", 30.0)], fps=0.5).n_frames == 45


def test_a_push_keeps_the_sponge_level_whichever_way_it_goes() -> None:
    """Each leftward stroke lifted the sponge 0.02 body units (the 0.01 offset above the hand
    was multiplied by the direction too), and `synthesize` carries the object from segment to
    segment: over a 12-minute scripted take the object climbed ~0.2 of the image and the model
    recognised nothing after ~15 repeats of the demo script."""
    from services.operator_side.synthetic import _push, nominal_operator

    obj0 = np.array([0.3, 0.5])
    for seed in range(6):  # both starting directions, several strokes each
        m = _push(400, 20.0, nominal_operator(), np.random.default_rng(seed), obj0.copy())
        assert np.abs(m.obj[:, 1] - obj0[1]).max() < 1e-9, seed
        assert np.ptp(m.obj[:, 0]) > 0.2  # it does travel sideways
