"""Preset trajectories: limits, sponge-relative targets reached, real physics effects, caching."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_side import interp
from services.robot_side.sim import FORK_TOOL
from services.robot_side.trajectories import (
    ACTIONS,
    FK_TOLERANCE,
    PresetLibrary,
    PresetUnreachable,
    sponge_frame,
)

RATIO = 0.6


def _run(sim, preset):
    """Execute a preset from the current setpoint; returns (trajectory, tip at each waypoint time,
    lowest tip z, sponge displacement)."""
    k = sim.kin
    q0, v0 = sim.setpoint()
    tr = interp.plan(
        q0,
        preset.joints,
        [k.velocity * min(1.0, RATIO * s) for s in preset.speeds],
        k.accel,
        blend=preset.blend,
        lower=k.lower,
        upper=k.upper,
    )
    s0 = sim.sponge_pose()[0]
    motion = sim.execute(tr)
    times, tips, lowest = tr.waypoint_times, [], np.inf
    while not motion.done:
        sim.step()
        tip = sim.tip_position()
        lowest = min(lowest, tip[2])
        while len(tips) < len(times) and sim.sim_time - motion.start >= times[len(tips)] - 1e-9:
            tips.append(tip)
    sim.run_for(0.5)
    return tr, np.array(tips), lowest, sim.sponge_pose()[0] - s0


@pytest.mark.parametrize("action", ACTIONS)
def test_preset_within_limits_and_checked_by_fk(sim, action) -> None:
    lib = PresetLibrary(sim.kin)
    preset = lib.for_sim(action, sim)
    k = sim.kin
    for q, target in zip(preset.joints, preset.tip_targets, strict=True):
        assert k.within_limits(q)
        assert np.linalg.norm(k.fk_matrix(q, FORK_TOOL)[:3, 3] - target) < FK_TOLERANCE
    assert max(preset.fk_errors) < FK_TOLERANCE
    tr = interp.plan(
        sim.setpoint()[0],
        preset.joints,
        [k.velocity * min(1.0, RATIO * s) for s in preset.speeds],
        k.accel,
        blend=preset.blend,
        lower=k.lower,
        upper=k.upper,
    )
    v, a = tr.peaks()
    assert np.all(v <= k.velocity * 1.001) and np.all(a <= k.accel * 1.001)
    ts = np.linspace(0, tr.duration, 400)
    qs = np.array([tr.sample(t)[0] for t in ts])
    assert np.all(qs >= k.lower - 1e-6) and np.all(qs <= k.upper + 1e-6)
    # the kinematic check that refuses API motions into the table passes every preset
    assert sim.path_clearance(tr, 0.02) > 0.0


@pytest.mark.parametrize("action", ["cut", "stab", "push"])
def test_preset_reaches_its_sponge_relative_targets(sim, action) -> None:
    preset = PresetLibrary(sim.kin).for_sim(action, sim)
    _, tips, _, _ = _run(sim, preset)
    errors = np.linalg.norm(tips - np.array(preset.tip_targets), axis=1)
    # free-space waypoints within tracking error; contact ones may be stopped by the sponge
    assert np.median(errors) < 0.005 and errors.max() < 0.02


def test_stab_tip_reaches_the_top_surface(sim) -> None:
    preset = PresetLibrary(sim.kin).for_sim("stab", sim)
    top = preset.frame.origin[2]
    _, _, lowest, moved = _run(sim, preset)
    assert abs(lowest - top) < 0.005
    assert np.linalg.norm(moved[:2]) < 0.01  # a stab does not shove the sponge


def test_cut_saws_across_without_dragging_the_sponge(sim) -> None:
    preset = PresetLibrary(sim.kin).for_sim("cut", sim)
    top = preset.frame.origin[2]
    _, _, lowest, moved = _run(sim, preset)
    assert abs(lowest - top) < 0.006
    assert np.linalg.norm(moved) < 0.01


def test_push_moves_the_sponge_at_least_5_cm_and_the_next_push_comes_back(sim) -> None:
    lib = PresetLibrary(sim.kin)
    first = lib.for_sim("push", sim)
    _, _, _, moved = _run(sim, first)
    assert np.linalg.norm(moved[:2]) >= 0.05
    assert abs(moved[2]) < 0.005  # slid along the board, not lifted or tipped
    second = lib.for_sim("push", sim)  # re-solved for the new pose, towards the board's centre
    assert not np.allclose(second.frame.origin, first.frame.origin)
    _, _, _, back = _run(sim, second)
    assert np.linalg.norm(back[:2]) >= 0.05 and float(np.dot(back[:2], moved[:2])) < 0


def test_presets_follow_the_sponge_and_are_cached(sim) -> None:
    lib = PresetLibrary(sim.kin)
    a = lib.for_sim("stab", sim)
    assert lib.for_sim("stab", sim) is a and lib.hits == 1
    home = np.array(sim.scene.sponge_home)
    sim.reset_sponge(home + [0.06, -0.05, 0.0], yaw=0.4)
    sim.run_for(0.2)
    b = lib.for_sim("stab", sim)
    assert b is not a and lib.misses == 2
    assert np.allclose(b.tip_targets[1][:2] - a.tip_targets[1][:2], [0.06, -0.05], atol=2e-3)
    assert sponge_frame(sim).yaw == pytest.approx(0.4, abs=1e-3)


def test_sponge_out_of_reach_is_reported(sim) -> None:
    sim.reset_sponge([1.3, 0.1, 0.2])
    with pytest.raises(PresetUnreachable):
        PresetLibrary(sim.kin).for_sim("cut", sim)


@pytest.mark.parametrize("dx", [0.06, -0.06])
def test_a_push_brings_a_sponge_off_centre_along_its_long_axis_back(sim, dx) -> None:
    # flips shove the sponge ~2 cm away from the robot each; a push along S x corrects it
    sim.reset_sponge(np.array(sim.scene.sponge_home) + [dx, 0.0, 0.0])
    sim.run_for(0.2)
    preset = PresetLibrary(sim.kin).for_sim("push", sim)
    k = sim.kin
    tr, _, _, moved = _run(sim, preset)
    assert sim.path_clearance(tr, 0.02) > 0.0
    assert all(k.within_limits(q) for q in preset.joints)
    assert moved[0] * dx < 0 and abs(moved[0]) >= 0.04 and abs(moved[1]) < 0.01
    assert abs(moved[2]) < 0.005  # slid, not lifted or tipped
    assert abs(sim.sponge_pose()[0][0] - sim.scene.board_center[0]) < 0.025


def _footprint_to_edge(sim) -> float:
    """The smallest distance (m) from a corner of the sponge's footprint to the board's edge."""
    f = sponge_frame(sim)
    sc = sim.scene
    corners = [
        f.to_base([sx * f.size[0] / 2, sy * f.size[1] / 2, 0.0])[:2] for sx in (-1, 1) for sy in (-1, 1)
    ]
    off = np.abs(np.array(corners) - sc.board_center)
    return float(np.min(np.asarray(sc.board_size[:2]) / 2 - off))


def test_a_push_stops_short_of_the_board_s_edge(sim) -> None:
    # turned 57 degrees, 2.5 cm off the centre along its long axis (within the slack): a full 10 cm
    # push along its short axis would carry it to 3.5 mm from the board's far edge
    yaw = -1.0
    sx = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    sy = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    sim.reset_sponge(np.array(sim.scene.sponge_home) + 0.025 * sx - 0.001 * sy, yaw=yaw)
    sim.run_for(0.2)
    _, _, _, moved = _run(sim, PresetLibrary(sim.kin).for_sim("push", sim))
    assert np.linalg.norm(moved[:2]) >= 0.05
    assert _footprint_to_edge(sim) > 0.007  # the edge margin is 1 cm


@pytest.mark.parametrize(("dx", "dy", "yaw"), [(0.14, 0.17, -0.5), (0.14, -0.085, -1.0)])
def test_a_flip_at_a_corner_of_the_board_stays_above_it(sim, dx, dy, yaw) -> None:
    """One joint-space quintic from the flip's edge point to under the sponge bowed the tip 23 mm
    (13 mm) into the board at these poses; the moves near the board are now sampled sweeps."""
    home = np.array(sim.scene.sponge_home)
    sim.reset_sponge(home + [dx, dy, 0.0], yaw=yaw)
    sim.run_for(0.2)
    preset = PresetLibrary(sim.kin).for_sim("flip", sim)
    k = sim.kin
    tr = interp.plan(
        preset.joints[0],
        preset.joints[1:],
        [k.velocity * s for s in preset.speeds[1:]],
        k.accel,
        blend=preset.blend[1:],
        lower=k.lower,
        upper=k.upper,
    )
    assert sim.path_clearance(tr, 0.01) > 0.0
    assert "under" in preset.labels and preset.labels.count("turn") > 1  # the turn is sampled too
