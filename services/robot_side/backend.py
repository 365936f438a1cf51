"""The robot backend contract: what the executor, the Intera-style API and the robot service need
from an arm, so that the simulated Sawyer is one implementation and a real one can plug in.

    >>> from services.robot_side.backend import RobotBackend
    >>> from services.robot_side.sim import SawyerSim
    >>> isinstance(SawyerSim(realtime=False), RobotBackend)
    True

`Executor`, `intera.Limb` and `RobotRuntime` take a `RobotBackend`; only `SawyerSim` (PyBullet)
implements it today. docs/robot.md ("A real Intera backend") says how each part maps onto a
real Sawyer's Intera interfaces. The parts:

- **joints**: `joint_names`, `kin` (the arm's kinematic model and its joint position, velocity,
  acceleration and effort limits: `kin.lower`, `kin.upper`, `kin.velocity`, `kin.accel`,
  `kin.effort`, plus FK / Jacobian / IK), `joint_state()`;
- **commands**: `setpoint()` (where a new plan must start), `execute(trajectory)` (a planned
  `interp.JointTrajectory` replaces the current motion, starting now), `motion` (the one running),
  and the raw modes `set_joint_velocities` / `set_joint_torques` / `exit_control_mode`;
- **time**: `sim_time`, `dt`, `step(n)`, `run_for(s)`, `wait_until(pred, timeout)`, `driving()`,
  `released`, `add_step_hook(fn)`, `lock` (an RLock every reader and writer holds);
- **frames**: `hand_pose()`, `link_pose(link)`, `tip_position()`;
- **safety**: `clearance(q)` and `path_collision(trajectory, start)` (the kinematic check run
  before anything moves), `arm_in_contact()`, `fork_on_fixed_scene()`;
- **scene**: `scene` (where the table, board and sponge are), `sponge_pose()`,
  `sponge_on_board()`, `reset_sponge()` (a real robot reads these from its perception);
- **camera**: `render(width, height)` (an RGB array) for the robot-side camera stream;
- `close()`.

Why an ABC, not a Protocol: a backend that forgets a method fails when it is built, naming the
method, instead of half-way through a motion.
"""

from __future__ import annotations

import abc
import contextlib
import threading
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .interp import JointTrajectory
    from .kinematics import SawyerKinematics


class RobotBackend(abc.ABC):
    """One arm (the Sawyer's right arm) behind the executor and the Intera-style API.

    Attributes every backend sets: `joint_names` (7 names, the order of every array here),
    `kin` (the kinematic model with the joint limits), `lock` (a `threading.RLock`), `dt` (the
    control period, s), `scene` (a `sim.SceneConfig`-like object) and `camera` (its
    `CameraConfig`).
    """

    joint_names: tuple[str, ...] | list[str]
    kin: SawyerKinematics
    lock: threading.RLock
    dt: float
    scene: Any
    camera: Any

    # ---------------------------------------------------------------- time

    @property
    @abc.abstractmethod
    def sim_time(self) -> float:
        """The backend's clock (s): sim time, or the robot's monotonic time for a real arm."""

    @property
    @abc.abstractmethod
    def released(self) -> bool:
        """Whether the loop that drove the backend has let go (the service is stopping)."""

    @abc.abstractmethod
    def driving(self) -> contextlib.AbstractContextManager[None]:
        """Mark the calling thread as the one that steps the backend (a service loop)."""

    @abc.abstractmethod
    def step(self, n: int = 1) -> None:
        """Advance by `n` control periods (a real arm: wait for `n` controller cycles)."""

    def run_for(self, seconds: float) -> None:
        self.step(max(0, int(round(seconds / self.dt))))

    @abc.abstractmethod
    def wait_until(self, predicate: Callable[[], bool], timeout: float | None) -> bool:
        """Block until `predicate()` holds (under `lock`) or `timeout` backend seconds pass."""

    @abc.abstractmethod
    def add_step_hook(self, fn: Callable[[], None]) -> None:
        """Call `fn()` after every control period, under the lock."""

    # ---------------------------------------------------------------- joints and commands

    @abc.abstractmethod
    def joint_state(self) -> Any:
        """A copy of the latest reading: `.positions`, `.velocities`, `.efforts` (arrays)."""

    @abc.abstractmethod
    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's current (position, velocity) target: where a new plan starts."""

    @abc.abstractmethod
    def execute(
        self, trajectory: JointTrajectory, on_done: Callable[[], None] | None = None, tag: object = None
    ) -> Any:
        """Replace the current motion by `trajectory` (starting at the setpoint) from now on.

        Returns the motion (`.trajectory`, `.start`, `.done`, `.interrupted`, `.tag`); the one it
        replaced is marked interrupted ("preempted")."""

    @property
    @abc.abstractmethod
    def motion(self) -> Any:
        """The motion the controller follows now."""

    @abc.abstractmethod
    def set_joint_velocities(self, velocities: Mapping[int, float]) -> None:
        """Velocity mode: joint index -> rad/s until the next command, a timeout or a new motion."""

    @abc.abstractmethod
    def set_joint_torques(self, torques: Mapping[int, float]) -> None:
        """Torque mode: joint index -> Nm (on top of gravity compensation), as above."""

    @abc.abstractmethod
    def set_command_timeout(self, timeout: float) -> None:
        """Seconds without a velocity or torque command after which the arm holds in position."""

    @abc.abstractmethod
    def exit_control_mode(self) -> None:
        """Leave velocity or torque mode: hold where the arm is, in position mode."""

    @property
    @abc.abstractmethod
    def control_mode(self) -> str:
        """'position', 'velocity' or 'torque'."""

    @abc.abstractmethod
    def gravity_torques(self, q) -> np.ndarray:
        """The joint torques (Nm) that hold the arm against gravity at `q` (the robot's model)."""

    # ---------------------------------------------------------------- head

    @abc.abstractmethod
    def head_pan(self) -> float:
        """The head's pan angle (rad)."""

    @abc.abstractmethod
    def set_head_pan(self, angle: float, speed: float = 1.0) -> None:
        """Turn the head to `angle` at `speed` rad/s; returns at once."""

    # ---------------------------------------------------------------- frames

    @abc.abstractmethod
    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position, quaternion xyzw, linear velocity, angular velocity) of a link in base."""

    @abc.abstractmethod
    def hand_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`link_pose` of right_hand."""

    @abc.abstractmethod
    def tip_position(self) -> np.ndarray:
        """The tool tip (the fork's tines) in base."""

    # ---------------------------------------------------------------- safety

    @abc.abstractmethod
    def clearance(self, q) -> float:
        """Smallest height (m) of the arm above the table or board for joint angles `q`."""

    @abc.abstractmethod
    def path_collision(self, trajectory: JointTrajectory, start=None) -> str | None:
        """Why a planned trajectory must not run (into the table or board), or None."""

    @abc.abstractmethod
    def arm_in_contact(self) -> bool:
        """Whether an arm link (not the tool) touches anything now."""

    @abc.abstractmethod
    def fork_on_fixed_scene(self) -> bool:
        """Whether the tool touches the table or the board now."""

    # ---------------------------------------------------------------- scene

    @abc.abstractmethod
    def sponge_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, quaternion xyzw) of the workpiece the presets act on."""

    @abc.abstractmethod
    def sponge_on_board(self, tolerance: float = 0.005) -> bool:
        """Whether the workpiece rests on the board."""

    @abc.abstractmethod
    def reset_sponge(self, position=None, yaw: float = 0.0) -> None:
        """Put the workpiece back (a simulation); a real robot refuses."""

    # ---------------------------------------------------------------- camera and life cycle

    @abc.abstractmethod
    def render(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 from the robot-side camera."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the backend (idempotent)."""
