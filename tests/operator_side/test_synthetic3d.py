"""The 3D operator, the style families and the non-actions of both generators."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from services.operator_side.styles import NON_ACTIONS, STYLES, excluding, parse_styles
from services.operator_side.synthetic import Segment, generate_dataset, synthesize
from services.operator_side.synthetic3d import Body3D, Camera
from services.operator_side.synthetic3d import synthesize as synthesize3d
from shared.schemas import ACTION_CLASSES, N_NODES
from shared.sessions import load_session

GENERATORS = {"planar": synthesize, "3d": synthesize3d}


@pytest.mark.parametrize("gen", ["planar", "3d"])
@pytest.mark.parametrize("action,style", [(a, s) for a in ACTION_CLASSES for s in STYLES[a]])
def test_every_style_is_a_labelled_session_in_frame(gen: str, action: str, style: str) -> None:
    d = GENERATORS[gen]([Segment(action, 5.0, style)], seed=4)
    assert d.nodes.shape == (100, N_NODES, 2) and d.nodes.dtype == np.float32
    assert (d.labels == ACTION_CLASSES.index(action)).all()
    assert d.meta["generator"] == gen and d.meta["styles"] == [f"{action}:{style}"]
    assert np.isnan(d.nodes[..., 0]).mean() < 0.25  # mostly in view and detected
    ok = d.nodes[~np.isnan(d.nodes[..., 0])]
    assert ((ok >= -0.05) & (ok <= 1.05)).all()


@pytest.mark.parametrize("gen", ["planar", "3d"])
@pytest.mark.parametrize("style", NON_ACTIONS)
def test_non_actions_are_labelled_minus_one_and_leave_the_sponge_nearly_alone(gen: str, style: str) -> None:
    d = GENERATORS[gen]([Segment(None, 6.0, style)], seed=2, **({"clean": True}))
    assert (d.labels == -1).all() and d.meta["kind"] == "non_action"
    obj = d.nodes[:, 7]
    moved = np.nanmax(np.linalg.norm(obj - obj[0], axis=1))
    assert moved < 0.05  # straightening nudges it, nothing carries it off
    tip = d.nodes[:, 5]
    assert np.nanmax(np.linalg.norm(tip - tip[0], axis=1)) > 0.03  # the hand does move


def test_push_moves_the_sponge_with_the_hand_in_both_generators() -> None:
    for gen, synth in GENERATORS.items():
        for style in STYLES["push"]:
            d = synth([Segment("push", 6.0, style)], seed=9, clean=True)
            travel = np.nanmax(np.linalg.norm(d.nodes[:, 7] - d.nodes[0, 7], axis=1))
            assert travel > 0.01, (gen, style, travel)


def test_the_camera_pose_changes_the_image_not_the_labels() -> None:
    script = [Segment("cut", 4.0, "across")]
    body = Body3D()
    front = synthesize3d(script, seed=1, clean=True, body=body, camera=Camera(yaw=0.0))
    side = synthesize3d(script, seed=1, clean=True, body=body, camera=Camera(yaw=35.0))
    np.testing.assert_array_equal(front.labels, side.labels)
    w_front = np.linalg.norm(front.nodes[:, 0] - front.nodes[:, 1], axis=1).mean()
    w_side = np.linalg.norm(side.nodes[:, 0] - side.nodes[:, 1], axis=1).mean()
    assert w_side < 0.9 * w_front  # seen from 35 degrees the shoulders are foreshortened
    # facing the camera, the left shoulder is on the image's right
    assert (front.nodes[:, 0, 0] > front.nodes[:, 1, 0]).all()
    assert side.meta["camera"]["yaw"] == 35.0 and "body" in side.meta


def test_planar_without_styles_keeps_each_actions_first_style() -> None:
    d = synthesize([Segment("push", 3.0), Segment(None, 2.0), Segment("flip", 3.0)], seed=5)
    assert d.meta["styles"] == ["flip:side", "push:sideways"]
    again = synthesize([Segment("push", 3.0), Segment(None, 2.0), Segment("flip", 3.0)], seed=5)
    np.testing.assert_array_equal(d.nodes, again.nodes)


def test_styles_vocabulary_refuses_unknown_names() -> None:
    assert parse_styles("push:edge")["push"] == ("edge",)
    assert parse_styles("push:edge")["cut"] == STYLES["cut"]
    with pytest.raises(ValueError, match="unknown style 'push:sideway'.*push:sideways"):
        parse_styles("push:sideway")
    assert "edge" not in excluding("push:edge")["push"]
    assert Segment(None, 2.0, "wave").style == "wave"
    with pytest.raises(ValueError, match="unknown style 'wav' for a non-action; valid: wave"):
        Segment(None, 2.0, "wav")
    with pytest.raises(ValueError, match="valid: across"):
        Segment("cut", 2.0, "sideways")


def test_generate_dataset_writes_both_generators_with_meta(tmp_path) -> None:
    for gen in ("planar", "3d"):
        paths = generate_dataset(
            tmp_path / gen,
            sessions=4,
            frames=40,
            idle_sessions=1,
            non_action_sessions=2,
            scripted_sessions=1,
            non_action_share=1.0,
            seed=0,
            generator=gen,
            styles=dict(STYLES),
            progress=False,
        )
        assert len(paths) == 8
        kinds = {load_session(p).meta["kind"] for p in paths}
        assert kinds == {"cut", "stab", "flip", "push", "idle", "non_action", "script"}
        script = load_session(tmp_path / gen / "script_0000.npz")
        assert any(s[0] is None and s[2] in NON_ACTIONS for s in script.meta["script"])
        assert load_session(paths[0]).meta["generator"] == gen


def test_teleop_synth_refuses_unknown_generator_and_style(tmp_path) -> None:
    base = [sys.executable, "-m", "services.cli", "synth", "--out", str(tmp_path), "--sessions", "1"]
    r = subprocess.run([*base, "--generator", "4d"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown generator '4d'; valid generators: planar, 3d" in r.stderr
    r = subprocess.run([*base, "--styles", "stab:wobble"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown style 'stab:wobble'" in r.stderr
    assert not list(tmp_path.glob("*.npz"))


def test_body_and_camera_are_plain_records() -> None:
    rng = np.random.default_rng(0)
    cam = Camera.random(rng)
    assert -35 <= cam.yaw <= 35 and -5 <= cam.roll <= 5
    assert dataclasses.asdict(Body3D.random(rng))["upper_arm"] > 0
