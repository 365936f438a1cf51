"""The robot backend contract (backend.py) and the API's strict argument models (api_models.py)."""

from __future__ import annotations

import asyncio
import dataclasses
import inspect

import numpy as np
import pytest

from services.robot_side import api_models as am
from services.robot_side.backend import RobotBackend
from services.robot_side.executor import Executor, ExecutorConfig
from services.robot_side.intera import CommandRefused, InvalidValueError, Limb, MotionWaypointOptions
from services.robot_side.intera.motion import TrajectoryOptions
from services.robot_side.sim import SawyerSim
from shared.schemas import ActionCommand, Request


class Forwarding(RobotBackend):
    """A backend that has only the contract: every abstract member forwards to a SawyerSim, and
    nothing else exists on it, so a caller reaching past the contract fails with AttributeError."""

    def __init__(self, sim: SawyerSim) -> None:
        self._sim = sim
        self.joint_names, self.kin, self.lock, self.dt = sim.joint_names, sim.kin, sim.lock, sim.dt
        self.scene, self.camera = sim.scene, sim.camera
        self.used: set[str] = set()

    def __getattribute__(self, name: str):
        if name in RobotBackend.__abstractmethods__:
            object.__getattribute__(self, "used").add(name)
            return getattr(object.__getattribute__(self, "_sim"), name)
        return object.__getattribute__(self, name)


for _name in RobotBackend.__abstractmethods__:  # concrete placeholders: __getattribute__ forwards
    setattr(Forwarding, _name, None)
Forwarding.__abstractmethods__ = frozenset()


def test_sawyer_sim_is_a_backend_and_a_partial_one_is_refused_when_built() -> None:
    assert issubclass(SawyerSim, RobotBackend)

    class Half(RobotBackend):
        def step(self, n: int = 1) -> None: ...

    with pytest.raises(TypeError, match="abstract"):
        Half()


def test_limb_and_executor_need_nothing_beyond_the_contract(sim) -> None:
    backend = Forwarding(sim)
    limb = Limb(backend)
    assert limb.move_to_joint_positions({"right_j0": 0.2}, timeout=10) is True
    assert limb.ik_request(limb.endpoint_pose())
    ex = Executor(backend, ExecutorConfig(session="s"), clock=lambda: 1000.0 + sim.sim_time)
    ex.on_command(ActionCommand(session="s", command_id=1, action="stab", issued_time=1000.0 + sim.sim_time))
    for _ in range(240):
        ex.tick()
    assert ex.mode == "executing" and ex.state().executing
    assert {"execute", "setpoint", "path_collision", "joint_state", "sponge_pose"} <= backend.used


def test_the_models_follow_the_constructors_they_feed() -> None:
    """A new option on MotionWaypointOptions / TrajectoryOptions must be a model field too, or a
    trajectory dict carrying it is refused as an unknown key."""
    assert set(am.OptionsModel.model_fields) == set(inspect.signature(MotionWaypointOptions).parameters)
    assert set(am.TrajectoryOptionsModel.model_fields) == {
        f.name for f in dataclasses.fields(TrajectoryOptions)
    }


@pytest.mark.parametrize(
    "model,data,err,text",
    [
        (am.MoveArgs, {"positions": {"right_j0": 0.1}, "timeot": 3}, CommandRefused, "unknown key 'timeot'"),
        (am.MoveArgs, {"positions": {"right_j0": "0.1"}}, InvalidValueError, "must be a number"),
        (am.MoveArgs, {"positions": {"right_j0": 0.1}, "timeout": float("inf")}, InvalidValueError, "finite"),
        (
            am.IkArgs,
            {"pose": {"position": [0.5, 0, 0.2]}, "allow_collision": "yes"},
            CommandRefused,
            "true or false",
        ),
        (am.SpongeArgs, {"position": [0.6, True, 0.0]}, InvalidValueError, "position[1] must be a number"),
        (am.MoveArgs, {}, CommandRefused, "missing argument 'positions'"),
    ],
)
def test_strict_arguments_are_refused_with_the_projects_errors(model, data, err, text) -> None:
    with pytest.raises(err) as info:
        am.validate(model, data)
    assert text in str(info.value)


def test_an_int_is_a_number_for_the_models() -> None:
    assert am.validate(am.SpongeArgs, {"position": [1, 0, 0]}).position == [1.0, 0.0, 0.0]


def test_the_api_refuses_an_unknown_argument_naming_it_and_moves_nothing(sim) -> None:
    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from tests.helpers import snapshot, unchanged

    api = RobotApi(RobotRuntime(RobotSettings(realtime=False, camera_hz=0), "t", sim=sim))
    snap = snapshot(sim)
    args = {"positions": {"right_j0": 0.5}, "timeot": 3}
    reply = asyncio.run(api.handle(Request(session="t", method="move_to_joint_positions", args=args)))
    assert not reply.ok and "unknown key 'timeot' in move_to_joint_positions's arguments" in reply.error
    assert unchanged(sim, snap) and api.refused == 1
    reply = asyncio.run(api.handle(Request(session="t", method="joint_names", args={"x": 1})))
    assert not reply.ok and "unknown key 'x'" in reply.error


def test_velocity_mode_moves_and_times_out_into_a_hold(sim) -> None:
    sim.set_command_timeout(0.5)
    q0 = sim.joint_state().positions[0]
    for _ in range(120):
        sim.set_joint_velocities({0: 0.4})
        sim.step()
    assert sim.control_mode == "velocity"
    assert sim.joint_state().positions[0] - q0 == pytest.approx(0.2, abs=0.02)
    sim.run_for(1.5)  # no command for longer than the timeout: back to position mode, at rest
    assert sim.control_mode == "position"
    assert np.all(np.abs(sim.joint_state().velocities) < 0.01)


def test_torque_mode_holds_against_gravity_with_zero_torque(sim) -> None:
    q0 = sim.joint_state().positions.copy()
    for _ in range(240):
        sim.set_joint_torques({})
        sim.step()
    assert sim.control_mode == "torque"
    assert np.abs(sim.joint_state().positions - q0).max() < 0.01
