"""Tempo augmentation: what a slower or faster operator would have recorded, training copies only."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from services.operator_side.synthetic import Segment, synthesize
from services.recognizer.training.augment import resample_tempo, tempo_copies
from services.recognizer.training.dataset import Session, split_sessions
from services.recognizer.training.robustness import tempo
from services.recognizer.training.train import TrainConfig, train_on_sessions
from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData


def _ramp(t: int = 21) -> SessionData:
    nodes = np.zeros((t, 8, 2), np.float32)
    nodes[:, :, 0] = np.linspace(0.0, 1.0, t)[:, None]  # x moves 0.05 a frame
    nodes[:, :, 1] = 0.5
    labels = np.full(t, -1, np.int16)
    labels[10:] = 2
    conf = np.tile(np.linspace(0, 1, t, dtype=np.float32)[:, None], (1, 8))
    return SessionData(nodes=nodes, labels=labels, confidence=conf)


def test_half_speed_doubles_frames_and_interpolates() -> None:
    d = _ramp()
    slow = resample_tempo(d, 0.5)
    assert slow.n_frames == 41  # source times 0, 0.5, ..., 20: up to the last frame, not past it
    np.testing.assert_allclose(slow.nodes[:, 0, 0], np.arange(41) * 0.025, atol=1e-6)
    assert (slow.nodes[:, :, 1] == 0.5).all()
    # labels from the nearest frame: the action starts at source frame 10 = slow frame 19 (9.5 -> 10)
    assert (slow.labels[:19] == -1).all() and (slow.labels[19:] == 2).all()
    assert slow.confidence is not None and slow.confidence.shape == (41, 8)
    assert slow.fps == d.fps and slow.classes == d.classes


def test_lost_landmark_stays_lost_and_unit_speed_is_identity() -> None:
    d = _ramp()
    d.nodes[5, 3] = np.nan
    slow = resample_tempo(d, 0.5)
    # source times 4.5, 5.0 and 5.5 touch frame 5; 4.0 and 6.0 do not
    assert np.nonzero(np.isnan(slow.nodes[:, 3, 0]))[0].tolist() == [9, 10, 11]
    assert not np.isnan(slow.nodes[:, 2]).any()
    same = resample_tempo(d, 1.0)
    np.testing.assert_array_equal(same.nodes, d.nodes)
    np.testing.assert_array_equal(same.labels, d.labels)
    one = SessionData(nodes=d.nodes[:1], labels=d.labels[:1], confidence=d.confidence[:1])
    assert resample_tempo(one, 0.7).n_frames == 1 and resample_tempo(one, 1.3).n_frames == 1


def test_robustness_rows_use_the_same_resampling() -> None:
    d = _ramp()
    np.testing.assert_array_equal(tempo(0.7)(d, np.random.default_rng(0)).nodes, resample_tempo(d, 0.7).nodes)


@pytest.mark.parametrize("speed", [0.0, -1.0])
def test_bad_speed_is_refused(speed: float) -> None:
    with pytest.raises(ValueError, match="speed"):
        resample_tempo(_ramp(), speed)


def test_tempo_copies_one_per_session_in_range() -> None:
    sessions = [Session(f"s{i}", _ramp(101), "flip") for i in range(20)]
    copies = tempo_copies(sessions, 0.6, 1.0, np.random.default_rng(3))
    assert [c.name.split("@")[0] for c in copies] == [s.name for s in sessions]
    assert all(c.kind == "flip" for c in copies)
    lengths = np.array([c.data.n_frames for c in copies])
    assert (lengths >= 100).all() and (lengths <= 100 / 0.6 + 1).all()
    assert len(set(lengths.tolist())) > 5  # drawn, not one fixed tempo
    again = tempo_copies(sessions, 0.6, 1.0, np.random.default_rng(3))
    assert [c.name for c in again] == [c.name for c in copies]
    with pytest.raises(ValueError, match="tempo range"):
        tempo_copies(sessions, 1.2, 0.8, np.random.default_rng(0))


def test_training_adds_copies_to_the_training_split_only(tmp_path: Path) -> None:
    sessions = [
        Session(f"{a}_{i}", synthesize([Segment(a, 1.5)], seed=300 + i), a)
        for i in range(4)
        for a in ACTION_CLASSES
    ]
    script = [Segment(None, 1.0), Segment("cut", 1.5), Segment(None, 1.0)]
    sessions += [Session(f"script_{i}", synthesize(script, seed=400 + i), "script") for i in range(4)]
    common = dict(
        data=tmp_path, window=10, idle=False, epochs=1, batch_size=16, train_stride=4, eval_stride=4,
        split=(0.5, 0.25, 0.25), progress=False, plots=False, seed=0,
    )  # fmt: skip
    plain = train_on_sessions(
        TrainConfig(out=tmp_path / "plain", **common), sessions, np.random.default_rng(0)
    )
    aug = train_on_sessions(
        TrainConfig(out=tmp_path / "aug", tempo_augment=(0.6, 0.8), **common),
        sessions,
        np.random.default_rng(0),
    )
    train_split = split_sessions(sessions, common["split"], 0)[0]
    assert any(s.is_scripted for s in train_split)
    assert aug["n_sessions"]["train"] == 2 * len(train_split) == 2 * plain["n_sessions"]["train"]
    # slower copies are longer: more than twice the windows
    assert aug["n_windows"]["train"] > 2 * plain["n_windows"]["train"]
    assert aug["n_sessions"]["valid"] == plain["n_sessions"]["valid"]
    assert aug["n_windows"]["test"] == plain["n_windows"]["test"]


def test_window_augmentations_keep_shapes_and_lost_nodes_and_only_move_points_affinely() -> None:
    from services.recognizer.training.augment import augment_windows, parse_augments

    rng = np.random.default_rng(0)
    raw = rng.uniform(0.2, 0.8, (16, 40, 8, 2)).astype(np.float32)
    raw[0, 5, 3] = np.nan
    out = augment_windows(raw, ("rotate", "scale", "shear"), np.random.default_rng(1))
    assert out.shape == raw.shape and out.dtype == np.float32
    assert np.isnan(out[0, 5, 3]).all() and np.isfinite(out[1]).all()
    # one affine map per window: differences between nodes map linearly, the same in every frame
    d_in = (raw[1, :, 2] - raw[1, :, 0]).T  # [2, T]
    d_out = (out[1, :, 2] - out[1, :, 0]).T
    a = d_out @ np.linalg.pinv(d_in)
    np.testing.assert_allclose(a @ d_in, d_out, atol=1e-4)
    rot = augment_windows(raw, ("rotate",), np.random.default_rng(2))
    np.testing.assert_allclose(  # rotation keeps lengths
        np.linalg.norm(rot[:, :, 1] - rot[:, :, 0], axis=-1),
        np.linalg.norm(raw[:, :, 1] - raw[:, :, 0], axis=-1),
        rtol=1e-4,
    )
    dropped = augment_windows(raw, ("dropout",), np.random.default_rng(3))
    assert 0.02 < np.isnan(dropped[..., 0]).mean() < 0.08
    assert augment_windows(raw, (), rng) is raw
    assert parse_augments("all") == (
        "rotate",
        "scale",
        "shear",
        "dropout",
        "hand_tilt",
        "amplitude",
        "offset",
        "free_offset",
    )
    assert parse_augments("none") == ()
    with pytest.raises(ValueError, match="unknown augmentation 'flip'"):
        parse_augments("rotate,flip")


def test_sessions_load_from_subdirectories_named_by_their_path(tmp_path: Path) -> None:
    from services.recognizer.training.dataset import load_sessions
    from shared.sessions import save_session

    for sub in ("planar", "3d"):
        save_session(tmp_path / sub / "cut_0000.npz", synthesize([Segment("cut", 2.5)], seed=1))
    names = sorted(s.name for s in load_sessions(tmp_path))
    assert names == ["3d/cut_0000", "planar/cut_0000"]


def test_hand_tilt_turns_only_the_hand_about_the_wrist_one_rotation_a_window() -> None:
    """hand_tilt: pinky, index and thumb relative to the wrist go through one fixed projected 3D
    rotation per window (a 2x2 map, the same in every frame, never lengthening a vector); the
    other nodes and lost points stay as they were; about half the windows are turned."""
    from services.recognizer.training.augment import augment_windows

    rng = np.random.default_rng(0)
    raw = rng.uniform(0.2, 0.8, (200, 40, 8, 2)).astype(np.float32)
    raw[0, 7, 5] = np.nan
    out = augment_windows(raw, ("hand_tilt",), np.random.default_rng(4))
    others = [0, 1, 2, 3, 7]
    np.testing.assert_array_equal(out[:, :, others], raw[:, :, others])
    assert np.isnan(out[0, 7, 5]).all() and np.isfinite(np.delete(out[0], 7, axis=0)).all()
    turned = ~np.isclose(out, raw).all(axis=(1, 2, 3))
    assert 0.35 < turned.mean() < 0.65
    for w in [w for w in np.nonzero(turned)[0] if w > 0][:5]:  # window 0 has a lost point
        d_in = (raw[w, :, 4:7] - raw[w, :, 3:4]).reshape(-1, 2).T  # [2, T*3]
        d_out = (out[w, :, 4:7] - out[w, :, 3:4]).reshape(-1, 2).T
        m = d_out @ np.linalg.pinv(d_in)
        np.testing.assert_allclose(m @ d_in, d_out, atol=1e-4)
        assert np.linalg.svd(m, compute_uv=False).max() <= 1 + 1e-4  # a projection: nothing longer


def test_amplitude_scales_motion_about_each_nodes_mean_not_the_shoulders() -> None:
    """amplitude: elbow, wrist, fingers and object move about their own window means by one factor
    per axis and window in 0.5-1.5 (the same for all of them: a pushing hand stays on its sponge);
    the shoulders and lost points stay as they were."""
    from services.recognizer.training.augment import augment_windows

    rng = np.random.default_rng(0)
    raw = rng.uniform(0.2, 0.8, (100, 40, 8, 2)).astype(np.float32)
    raw[0, 5:9, 7] = np.nan
    raw[1, :, 4] = np.nan  # a finger lost in the whole window
    out = augment_windows(raw, ("amplitude",), np.random.default_rng(2))
    np.testing.assert_array_equal(out[:, :, :2], raw[:, :, :2])
    np.testing.assert_array_equal(np.isnan(out), np.isnan(raw))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the finger lost in all of window 1
        np.testing.assert_allclose(np.nanmean(out[:, :, 2:], 1), np.nanmean(raw[:, :, 2:], 1), atol=1e-5)
    factors = []
    for w in range(2, 100):
        dev_in = raw[w, :, 2:] - raw[w, :, 2:].mean(0)
        dev_out = out[w, :, 2:] - out[w, :, 2:].mean(0)
        f = (dev_out * dev_in).sum((0, 1)) / (dev_in**2).sum((0, 1))  # least squares, per axis
        np.testing.assert_allclose(dev_out, f * dev_in, atol=1e-5)  # one factor for every node and frame
        factors.append(f)
    factors = np.array(factors)
    assert factors.min() >= 0.5 - 1e-3 and factors.max() <= 1.5 + 1e-3
    assert factors.std() > 0.2 and abs(factors[:, 0] - factors[:, 1]).mean() > 0.1  # x and y apart


def test_offset_moves_only_the_object_by_a_fraction_of_the_shoulder_width() -> None:
    """offset: the object node moves by one vector per window, within OFFSET_RANGE (x, y) of that
    window's shoulder width; every other node and every lost point stays as it was."""
    from services.recognizer.training.augment import OFFSET_RANGE, augment_windows

    rng = np.random.default_rng(0)
    raw = rng.uniform(0.2, 0.8, (200, 40, 8, 2)).astype(np.float32)
    raw[:, :, 1] = raw[:, :, 0] + np.array([0.2, 0.0], np.float32)  # shoulder width 0.2
    raw[0, 3:6, 7] = np.nan
    out = augment_windows(raw, ("offset",), np.random.default_rng(5))
    np.testing.assert_array_equal(out[:, :, :7], raw[:, :, :7])
    np.testing.assert_array_equal(np.isnan(out), np.isnan(raw))
    shift = out[:, :, 7] - raw[:, :, 7]  # [B, T, 2]
    np.testing.assert_allclose(shift[1:], np.broadcast_to(shift[1:, :1], shift[1:].shape), atol=1e-5)
    per_window = shift[1:, 0] / 0.2
    (rx, ry) = OFFSET_RANGE
    assert np.abs(per_window[:, 0]).max() <= rx + 1e-4 and np.abs(per_window[:, 1]).max() <= ry + 1e-4
    assert per_window[:, 0].std() > 0.4 * rx and per_window[:, 1].std() > 0.4 * ry  # uniform: 0.58


def test_free_offset_moves_the_object_only_where_the_class_leaves_it_free() -> None:
    """free_offset: cut and idle windows get the offset; stab, flip and push windows (defined by
    the hand's contact with the item) stay exactly as they were; without labels it refuses."""
    from services.recognizer.training.augment import FREE_OFFSET_CLASSES, augment_windows

    rng = np.random.default_rng(0)
    raw = rng.uniform(0.2, 0.8, (50, 40, 8, 2)).astype(np.float32)
    labels = [("cut", "stab", "flip", "push", "idle")[i % 5] for i in range(50)]
    out = augment_windows(raw, ("free_offset",), np.random.default_rng(6), labels=labels)
    np.testing.assert_array_equal(out[:, :, :7], raw[:, :, :7])
    for i, lab in enumerate(labels):
        moved = not np.array_equal(out[i, :, 7], raw[i, :, 7])
        assert moved == (lab in FREE_OFFSET_CLASSES), (i, lab)
    with pytest.raises(ValueError, match="class label"):
        augment_windows(raw, ("free_offset",), np.random.default_rng(6))
