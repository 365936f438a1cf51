"""The demo script's actions, repeated, keep the sponge on the board and within the fork's reach.

Every flip that reaches the sponge wedges under its near edge and shoves it ~2 cm away from the
robot. Before pushes corrected the sponge's long axis too, 15-20 loops of the demo script (with
the recognizer's action lengths varying, which sets where each flip is cut off) walked it over the
board's far edge; after that every action swung through empty air.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_side.executor import Executor, ExecutorConfig
from services.robot_side.trajectories import LONG_AXIS_SLACK, preset_targets, sponge_frame
from shared.schemas import ActionCommand

T0 = 1_000_000.0
DEMO_ORDER = ("stab", "cut", "push", "flip")
COMMAND_PERIOD = 0.1  # s, the recognizer's re-send rate


class Demo:
    """An executor on a fast sim fed the demo script's actions at the recognizer's rate."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.ex = Executor(sim, ExecutorConfig(), clock=lambda: T0 + sim.sim_time)
        self.next_id = 0

    def run(self, action: str, seconds: float) -> bool:
        """Command `action` for `seconds`; returns whether the arm touched the sponge meanwhile."""
        steps = round(COMMAND_PERIOD / self.sim.dt)
        touched = False
        for _ in range(round(seconds / COMMAND_PERIOD)):
            now = T0 + self.sim.sim_time
            self.ex.on_command(
                ActionCommand(
                    session="default", command_id=self.next_id, action=action, issued_time=now, epoch=1
                )
            )
            self.ex.on_heartbeat(now)
            self.next_id += 1
            self.ex.tick(steps=1)
            self.sim.step(steps - 1)
            touched |= self.sim.contact_with_sponge()
        return touched


def well_inside(sim, margin: float = 0.03) -> bool:
    """Whether the sponge's centre lies at least `margin` inside the board's edges."""
    sc = sim.scene
    off = np.abs(sim.sponge_pose()[0][:2] - np.asarray(sc.board_center))
    return bool(np.all(off <= np.asarray(sc.board_size[:2]) / 2 - margin))


def test_a_push_corrects_the_long_axis_once_the_sponge_is_off_centre_along_it(sim) -> None:
    home = np.array(sim.scene.sponge_home)
    sim.reset_sponge(home + [0.05, 0.0, 0.0])
    sim.run_for(0.1)
    push = [t for t in preset_targets("push", sponge_frame(sim)) if t.label == "push"]
    stroke = push[-1].position - push[0].position
    assert stroke[0] < -0.04 and abs(stroke[1]) < 0.005  # towards the robot, along the long axis
    sim.reset_sponge(home + [LONG_AXIS_SLACK / 2, 0.0, 0.0])
    sim.run_for(0.1)
    push = [t for t in preset_targets("push", sponge_frame(sim)) if t.label == "push"]
    stroke = push[-1].position - push[0].position
    assert abs(stroke[0]) < 0.005 and abs(stroke[1]) > 0.09  # within the slack: the short axis, as before


def test_sponge_on_board_reports_a_sponge_off_the_board(sim) -> None:
    sc = sim.scene
    assert sim.sponge_on_board()
    sim.reset_sponge([sc.board_center[0] + sc.board_size[0] / 2 + 0.06, sc.board_center[1], -0.15])
    sim.run_for(0.5)  # slid off the far edge: lies on the table
    assert not sim.sponge_on_board()
    sim.reset_sponge()
    sim.run_for(0.2)
    assert sim.sponge_on_board()


@pytest.mark.slow  # ~35 s: the drift needs many loops to show
def test_the_demo_script_keeps_the_sponge_on_the_board(sim) -> None:
    rng = np.random.default_rng(1)  # before the fix: off the far edge in loop 17, x 0.788 in loop 13
    demo = Demo(sim)
    touched = {a: 0 for a in DEMO_ORDER}
    loops = 20
    for loop in range(loops):
        for action in DEMO_ORDER:
            demo.run("hold", 3.5)
            # the recognizer's actions last 4-5.5 s: that is where a 9 s flip gets cut off
            touched[action] += demo.run(action, 4.75 + rng.uniform(-0.75, 0.75))
            where = f"loop {loop + 1}, after {action}: sponge at {sim.sponge_pose()[0].round(3)}"
            assert sim.sponge_on_board() and well_inside(sim), where
    assert touched["push"] == loops  # every push still reaches it
    assert touched["stab"] >= loops - 2 and touched["flip"] >= loops // 4
    assert demo.ex.counters.get("unreachable", 0) == 0
