"""The kinematic clearance check over the cutting board and along the arm, not only at the fork tip."""

from __future__ import annotations

import numpy as np

from services.robot_side.kinematics import NEUTRAL, matrix_to_quat
from services.robot_side.sim import FORK_TOOL


def test_a_fork_tip_inside_the_board_but_above_the_table_is_a_collision(sim) -> None:
    sc = sim.scene
    down = sim.kin.fk_matrix(NEUTRAL, FORK_TOOL)[:3, :3]
    target = [sc.board_center[0], sc.board_center[1], sc.board_top_z - 0.008]  # 8 mm into the 15 mm board
    q = sim.kin.ik(target, matrix_to_quat(down), seed=np.asarray(NEUTRAL), tool=FORK_TOOL)
    assert sc.table_top_z < sim.kin.fk_matrix(q, FORK_TOOL)[2, 3] < sc.board_top_z
    assert sim.clearance(q) < 0


def test_the_hand_counts_as_a_ball_not_a_point(sim) -> None:
    sc = sim.scene
    # the fork horizontal, the hand 3 cm above the table (off the board): tip clear, hand ball not
    hand = sim.kin.fk_matrix(NEUTRAL)
    rot = hand[:3, :3] @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # hand z turned horizontal
    target = [0.45, -0.35, sc.table_top_z + 0.03]
    q = sim.kin.ik(target, matrix_to_quat(rot), seed=np.asarray(NEUTRAL))
    h = sim.kin.fk_matrix(q)
    tip = h @ FORK_TOOL
    assert abs(h[2, 3] - target[2]) < 2e-3 and tip[2, 3] - sc.table_top_z > 0.02  # tip alone: clear
    assert sim.clearance(q) < 0


def test_a_realtime_sim_that_falls_behind_says_so(caplog) -> None:
    """A camera too costly for the machine (1920x1080 at 60 Hz) ran the realtime sim at 0.04x
    real time, every motion in slow motion, and nothing said so."""
    import logging
    import time

    from services.robot_side.sim import SawyerSim

    sim = SawyerSim(realtime=True)
    try:
        sim.step(2)
        assert sim.behind_resets == 0
        sim.add_step_hook(lambda: time.sleep(0.3))  # a step that costs 0.3 s of wall time
        with caplog.at_level(logging.WARNING, logger="services.robot_side.sim"):
            sim.step(3)
        assert sim.behind_resets >= 2
        warned = [r.getMessage() for r in caplog.records if "behind real time" in r.getMessage()]
        assert len(warned) == 1 and "--camera-hz" in warned[0], warned  # rate-limited: once
    finally:
        sim.close()
