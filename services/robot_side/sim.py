"""The simulated Sawyer: PyBullet (DIRECT mode, no display) with the arm on its pedestal, a table,
a cutting board, a sponge (the food proxy) and a fork fixed in the hand.

    >>> from services.robot_side.sim import SawyerSim
    >>> sim = SawyerSim(realtime=False)      # as fast as possible; the default paces to real time
    >>> sim.run_for(0.5)                     # 0.5 s of simulated time
    >>> sim.sim_time
    0.5

The simulation clock drives everything: physics steps at `physics_hz`, and at every step the joint
controller samples its current trajectory (a `JointTrajectory` of `interp.py`) and sends position
and velocity targets to PyBullet's joint motors. With `realtime=True` each step sleeps until the
wall clock catches up with the sim clock, so the arm moves at real speed.

Threads: one thread at a time steps the simulation. A script at a prompt steps it from its own
thread through the blocking calls of `intera.Limb`; a service that owns the loop wraps it in
`with sim.driving():`, after which blocking calls from other threads wait on the sim clock instead
of stepping (see `wait_until`). Every PyBullet call goes through `self.lock`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb

from shared.logs import RateLimitedLog

from .backend import RobotBackend
from .interp import JointTrajectory, hold_trajectory, plan_stop
from .kinematics import JOINT_NAMES, NEUTRAL, URDF_PATH, default_kinematics, quat_to_matrix, transform

#: Seconds without a velocity or torque command before the arm holds in position (intera_interface's
#: Limb uses 0.2 s for its joint command timeout).
DEFAULT_COMMAND_TIMEOUT = 0.2
LIMIT_GUARD = 0.02  # rad from a joint limit where velocity and torque modes stop pushing outward
HEAD_PAN_LIMITS = (-5.0952, 0.9064)  # rad, the head_pan joint of the URDF
CONTROL_MODES = ("position", "velocity", "torque")

FLOOR_Z = -0.93  # the base frame sits 0.93 m above the floor, on the pedestal (sawyer_world.launch)

# The fork, fixed in the hand along the hand's z axis (straight down at the neutral pose).
FORK_HANDLE_LEN = 0.10
FORK_HEAD_LEN = 0.05
FORK_LENGTH = FORK_HANDLE_LEN + FORK_HEAD_LEN  # right_hand origin -> tine tips, m
FORK_TOOL = transform((0.0, 0.0, FORK_LENGTH))  # right_hand -> utensil_tip
LINK_RADIUS = 0.06  # m around the wrist and forearm joint frames, for the kinematic clearance check

_FORK_URDF = f"""
  <joint name="utensil_mount" type="fixed">
    <parent link="right_hand"/>
    <child link="utensil"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="utensil">
    <inertial><origin xyz="0 0 0.08" rpy="0 0 0"/><mass value="0.04"/>
      <inertia ixx="4e-05" ixy="0" ixz="0" iyy="4e-05" iyz="0" izz="1e-06"/></inertial>
    <visual><origin xyz="0 0 {FORK_HANDLE_LEN / 2}" rpy="0 0 0"/><geometry><box size="0.012 0.005 {FORK_HANDLE_LEN}"/></geometry>
      <material name="silver"><color rgba="0.75 0.75 0.78 1"/></material></visual>
    <collision><origin xyz="0 0 {FORK_HANDLE_LEN / 2}" rpy="0 0 0"/><geometry><box size="0.012 0.005 {FORK_HANDLE_LEN}"/></geometry></collision>
    <visual><origin xyz="0 0 {FORK_HANDLE_LEN + FORK_HEAD_LEN / 2}" rpy="0 0 0"/><geometry><box size="0.026 0.003 {FORK_HEAD_LEN}"/></geometry>
      <material name="silver"><color rgba="0.75 0.75 0.78 1"/></material></visual>
    <collision><origin xyz="0 0 {FORK_HANDLE_LEN + FORK_HEAD_LEN / 2}" rpy="0 0 0"/><geometry><box size="0.026 0.003 {FORK_HEAD_LEN}"/></geometry></collision>
  </link>
  <joint name="utensil_tip_fixed" type="fixed">
    <parent link="utensil"/>
    <child link="utensil_tip"/>
    <origin xyz="0 0 {FORK_LENGTH}" rpy="0 0 0"/>
  </joint>
  <link name="utensil_tip">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1e-08"/>
      <inertia ixx="1e-08" ixy="0" ixz="0" iyy="1e-08" iyz="0" izz="1e-08"/></inertial>
  </link>
"""


@dataclass(frozen=True)
class SceneConfig:
    """Where things are, in the robot's base frame (m)."""

    table_center: tuple[float, float] = (0.68, 0.10)
    table_size: tuple[float, float] = (0.70, 1.10)
    table_top_z: float = -0.18
    board_center: tuple[float, float] = (0.65, 0.10)
    board_size: tuple[float, float, float] = (0.30, 0.40, 0.015)
    sponge_size: tuple[float, float, float] = (0.09, 0.06, 0.04)
    sponge_mass: float = 0.08
    sponge_friction: float = 0.6
    board_friction: float = 0.5

    @property
    def board_top_z(self) -> float:
        return self.table_top_z + self.board_size[2]

    @property
    def sponge_home(self) -> tuple[float, float, float]:
        return (self.board_center[0], self.board_center[1], self.board_top_z + self.sponge_size[2] / 2)


@dataclass(frozen=True)
class CameraConfig:
    """The robot-side camera: looks at the arm and the board from the front-left."""

    width: int = 320
    height: int = 240
    eye: tuple[float, float, float] = (1.45, -0.6, 0.5)
    target: tuple[float, float, float] = (0.4, 0.1, 0.1)
    fov_deg: float = 60.0


@dataclass
class JointState:
    """One reading of the arm's joints (arrays in JOINT_NAMES order)."""

    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray


@dataclass
class Motion:
    trajectory: JointTrajectory
    start: float  # sim time
    on_done: Callable[[], None] | None = None
    done: bool = False
    tag: object = field(default=None)
    interrupted: str = ""  # "preempted" or "stopped" when replaced before it finished
    interrupted_at: float | None = None  # sim time it was, for the waypoint it had reached

    def interrupt(self, why: str, sim_time: float) -> None:
        if not self.done and not self.interrupted:
            self.interrupted, self.interrupted_at = why, sim_time


class SawyerSim(RobotBackend):
    """One PyBullet world (its own DIRECT client) with the Sawyer scene and a joint controller.

    The `RobotBackend` implementation of this project (see backend.py). Besides the planned
    position motions it has the raw velocity and torque modes of intera_interface's Limb
    (`set_joint_velocities`, `set_joint_torques`), guarded so that they cannot drive a joint
    through its limit or the arm into the table (the arm then holds, with a warning)."""

    def __init__(
        self,
        *,
        realtime: bool = True,
        physics_hz: float = 240.0,
        initial_positions=NEUTRAL,
        scene: SceneConfig | None = None,
        camera: CameraConfig | None = None,
        force_scale: float = 4.0,
    ) -> None:
        self.realtime = realtime
        self.dt = 1.0 / physics_hz
        self.scene = scene or SceneConfig()
        self.camera = camera or CameraConfig()
        self.kin = default_kinematics()
        self.joint_names = JOINT_NAMES
        self.lock = threading.RLock()
        self._tick = threading.Condition(self.lock)
        self._driver: int | None = None
        self._released = False  # a driver thread stepped this sim and has left driving()
        self._steps = 0
        self._wall_origin: float | None = None
        self.behind_resets = 0  # times the realtime pacing fell > 0.25 s behind and re-anchored
        self._behind_log = RateLimitedLog(logging.getLogger(__name__), 30.0)
        self._step_hooks: list[Callable[[], None]] = []
        self._closed = False
        self._mode = "position"
        self._raw_command = np.zeros(7)  # rad/s (velocity mode) or Nm (torque mode)
        self._raw_at = 0.0  # sim time of the last raw command
        self._command_timeout = DEFAULT_COMMAND_TIMEOUT
        self._raw_log = RateLimitedLog(logging.getLogger(__name__), 5.0)
        self._head_target = 0.0
        self._head_speed = 1.0  # rad/s

        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.setTimeStep(self.dt, physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=c)
        self._build_scene()
        self.robot = self._load_robot()
        info = {
            pb.getJointInfo(self.robot, i, physicsClientId=c)[1].decode(): i
            for i in range(pb.getNumJoints(self.robot, physicsClientId=c))
        }
        links = {
            pb.getJointInfo(self.robot, i, physicsClientId=c)[12].decode(): i
            for i in range(pb.getNumJoints(self.robot, physicsClientId=c))
        }
        self.joint_index = [info[n] for n in JOINT_NAMES]
        n_joints = pb.getNumJoints(self.robot, physicsClientId=c)
        self._movable = [
            i
            for i in range(n_joints)
            if pb.getJointInfo(self.robot, i, physicsClientId=c)[2] != pb.JOINT_FIXED
        ]
        self.head_index = info["head_pan"]
        self.hand_link = links["right_hand"]
        self.tip_link = links["utensil_tip"]
        self._tool_links = {links["utensil"], links["utensil_tip"]}
        # Motors: the real arm compensates gravity inside its controller; the position motors here
        # get `force_scale` times the effort limits so that they can hold the arm against gravity.
        self._forces = list(self.kin.effort * force_scale)
        self._kp = [0.6] * 7
        self._kd = [1.0] * 7
        q0 = np.clip(np.asarray(initial_positions, dtype=float), self.kin.lower, self.kin.upper)
        for j, v in zip(self.joint_index, q0, strict=True):
            pb.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=c)
        self._setpoint_q = q0.copy()
        self._setpoint_qd = np.zeros(7)
        self._motion = Motion(hold_trajectory(q0), 0.0)
        self._motion.done = True
        self._state = self._read_joints()
        self._apply_setpoint()

    # ---------------------------------------------------------------- construction

    def _body(self, half_extents, center, rgba, mass=0.0, friction=0.5) -> int:
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half_extents, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba, physicsClientId=c)
        body = pb.createMultiBody(mass, col, vis, basePosition=center, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=c)
        return body

    def _build_scene(self) -> None:
        s = self.scene
        self.floor = self._body([1.5, 1.5, 0.01], [0.2, 0, FLOOR_Z - 0.01], [0.55, 0.55, 0.52, 1])
        tx, ty = s.table_center
        hx, hy = s.table_size[0] / 2, s.table_size[1] / 2
        self.table = self._body([hx, hy, 0.02], [tx, ty, s.table_top_z - 0.02], [0.62, 0.45, 0.28, 1])
        leg_h = (s.table_top_z - 0.04 - FLOOR_Z) / 2
        for dx in (-hx + 0.04, hx - 0.04):
            for dy in (-hy + 0.04, hy - 0.04):
                self._body([0.025, 0.025, leg_h], [tx + dx, ty + dy, FLOOR_Z + leg_h], [0.45, 0.32, 0.2, 1])
        bx, by = s.board_center
        bsx, bsy, bsz = s.board_size
        self.board = self._body(
            [bsx / 2, bsy / 2, bsz / 2],
            [bx, by, s.table_top_z + bsz / 2],
            [0.86, 0.72, 0.5, 1],
            friction=s.board_friction,
        )
        half = [v / 2 for v in s.sponge_size]
        self.sponge = self._body(
            half, list(s.sponge_home), [0.98, 0.85, 0.15, 1], mass=s.sponge_mass, friction=s.sponge_friction
        )
        pb.changeDynamics(
            self.sponge, -1, rollingFriction=0.001, spinningFriction=0.001, physicsClientId=self.client
        )

    def _load_robot(self) -> int:
        text = Path(URDF_PATH).read_text().replace("</robot>", _FORK_URDF + "</robot>")
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="sawyer_fork_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            return pb.loadURDF(
                path,
                basePosition=[0, 0, 0],
                useFixedBase=True,
                flags=pb.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self.client,
            )
        finally:
            os.unlink(path)

    # ---------------------------------------------------------------- clock and stepping

    @property
    def sim_time(self) -> float:
        return round(self._steps * self.dt, 9)

    @property
    def released(self) -> bool:
        """Whether the service loop that stepped this sim has let go of it (the service is
        stopping): waits return at once and nothing moves the arm any more."""
        return self._released

    @contextlib.contextmanager
    def driving(self) -> Iterator[None]:
        """Mark the calling thread as the one that steps the sim (a service loop)."""
        with self.lock:
            self._driver = threading.get_ident()
        try:
            yield
        finally:
            with self.lock:
                self._driver = None
                self._released = True  # no waiter steps it after this (the service is stopping)
                self._tick.notify_all()

    def add_step_hook(self, fn: Callable[[], None]) -> None:
        """Call `fn()` after every physics step (under the lock); used by the API's watchers."""
        self._step_hooks.append(fn)

    def step(self, n: int = 1) -> None:
        """Advance the simulation by `n` physics steps (pacing to the wall clock when realtime)."""
        for _ in range(n):
            with self.lock:
                if self._closed:
                    raise RuntimeError("simulation is closed")
                self._control()
                pb.stepSimulation(physicsClientId=self.client)
                self._steps += 1
                self._state = self._read_joints()
                for hook in self._step_hooks:
                    hook()
                self._tick.notify_all()
            if self.realtime:
                self._pace()

    def _pace(self) -> None:
        now = time.monotonic()
        if self._wall_origin is None:
            self._wall_origin = now - self.sim_time
        ahead = self._wall_origin + self.sim_time - now
        if ahead > 0:
            time.sleep(ahead)
        elif ahead < -0.25:  # fell far behind (a stall): re-anchor instead of racing to catch up
            self._wall_origin = now - self.sim_time
            self.behind_resets += 1
            # Silent, a camera too costly for the machine ran every motion in slow motion
            # (1920x1080 at 60 Hz: 0.04x real time) while the log still said "real time".
            self._behind_log.warning(
                "the simulation fell %.2f s behind real time (%d times so far): motions run slower "
                "than real time; the step hooks (the robot camera: --camera-hz, --camera-width, "
                "--camera-render-scale) or the machine are too slow",
                -ahead,
                self.behind_resets,
            )

    def run_for(self, seconds: float) -> None:
        self.step(max(0, int(round(seconds / self.dt))))

    def wait_until(self, predicate: Callable[[], bool], timeout: float | None) -> bool:
        """Block until `predicate()` holds or `timeout` sim seconds pass (None: no limit).

        Steps the simulation itself unless another thread drives it, in which case it waits for
        that thread's steps. Returns whether the predicate held.
        """
        with self.lock:
            deadline = None if timeout is None else self.sim_time + timeout
            driven = self._driver is not None and self._driver != threading.get_ident()
        while True:
            with self.lock:
                if predicate():
                    return True
                if deadline is not None and self.sim_time >= deadline - 1e-9:
                    return False
                driven = self._driver is not None and self._driver != threading.get_ident()
                if driven:
                    self._tick.wait(timeout=0.5)
                    continue
                if self._released:
                    # The service's loop drove this sim and has let go: a waiting API call must
                    # not step the arm on by itself after the robot service stopped.
                    return False
            self.step()

    # ---------------------------------------------------------------- joint control

    def _control(self) -> None:
        if self._mode != "position":
            self._control_raw()
            return
        m = self._motion
        t = self.sim_time + self.dt - m.start  # the target for the end of this step
        q, qd = m.trajectory.sample(t)
        self._setpoint_q = np.clip(q, self.kin.lower, self.kin.upper)
        # A joint held at its limit gets no velocity feed-forward pushing it further.
        self._setpoint_qd = np.where(self._setpoint_q != q, 0.0, qd)
        self._apply_setpoint()
        if not m.done and t >= m.trajectory.duration:
            m.done = True
            if m.on_done is not None:
                m.on_done()

    def _apply_setpoint(self) -> None:
        self._apply_head()
        pb.setJointMotorControlArray(
            self.robot,
            self.joint_index,
            pb.POSITION_CONTROL,
            targetPositions=list(self._setpoint_q),
            targetVelocities=list(self._setpoint_qd),
            forces=self._forces,
            positionGains=self._kp,
            velocityGains=self._kd,
            physicsClientId=self.client,
        )

    def _apply_head(self) -> None:
        pb.setJointMotorControl2(
            self.robot,
            self.head_index,
            pb.POSITION_CONTROL,
            targetPosition=self._head_target,
            maxVelocity=self._head_speed,
            force=8.0,
            physicsClientId=self.client,
        )

    # ---------------------------------------------------------------- raw velocity / torque modes

    @property
    def control_mode(self) -> str:
        return self._mode

    def set_command_timeout(self, timeout: float) -> None:
        t = float(timeout)
        if not math.isfinite(t) or t <= 0:
            raise ValueError(f"command timeout must be a finite number of seconds > 0, got {timeout!r}")
        self._command_timeout = t

    def _raw(self, mode: str, values: dict[int, float], limit: np.ndarray) -> None:
        with self.lock:
            if self._mode != mode:
                if self._mode == "position":
                    self._motion.interrupt("preempted", self.sim_time)
                    done = Motion(hold_trajectory(self._state.positions), self.sim_time, tag=("raw", mode))
                    done.done = True
                    self._motion = done
                self._raw_command = np.zeros(7)
                self._mode = mode
                if mode == "torque":  # free the motors: torque control drives the joints alone
                    pb.setJointMotorControlArray(
                        self.robot,
                        self.joint_index,
                        pb.VELOCITY_CONTROL,
                        forces=[0.0] * 7,
                        physicsClientId=self.client,
                    )
            for i, v in values.items():
                self._raw_command[i] = float(np.clip(v, -limit[i], limit[i]))
            self._raw_at = self.sim_time

    def set_joint_velocities(self, velocities) -> None:
        self._raw("velocity", dict(velocities), self.kin.velocity)

    def set_joint_torques(self, torques) -> None:
        self._raw("torque", dict(torques), self.kin.effort)

    def exit_control_mode(self, why: str = "") -> None:
        """Back to position mode: decelerate within the acceleration limits and hold."""
        with self.lock:
            if self._mode == "position":
                return
            if why:
                self._raw_log.warning("leaving %s mode: %s", self._mode, why)
            self._mode = "position"
            s = self._state
            self._setpoint_q = np.clip(s.positions, self.kin.lower, self.kin.upper)
            self._setpoint_qd = np.zeros(7)
            v = np.where(np.abs(s.velocities) > 1e-6, s.velocities, 0.0)
            stop = plan_stop(self._setpoint_q, v, self.kin.accel, self.kin.lower, self.kin.upper)
            self._setpoint_qd = stop.sample(0.0)[1]
            self._motion = Motion(stop, self.sim_time, tag=("raw", "exit"))
            self._apply_setpoint()

    def _control_raw(self) -> None:
        s = self._state
        q = s.positions
        self._setpoint_q, self._setpoint_qd = np.clip(q, self.kin.lower, self.kin.upper), np.zeros(7)
        if self.sim_time - self._raw_at > self._command_timeout:
            self.exit_control_mode(
                f"no command for {self._command_timeout:g} s (set_command_timeout): holding"
            )
            return
        if self._steps % 8 == 0 and self.clearance(q) < 0:
            self.exit_control_mode("the arm reached the table or the board: holding")
            return
        cmd = self._raw_command.copy()
        lo, hi = self.kin.lower + LIMIT_GUARD, self.kin.upper - LIMIT_GUARD
        self._apply_head()
        if self._mode == "velocity":
            cmd = np.where(((q >= hi) & (cmd > 0)) | ((q <= lo) & (cmd < 0)), 0.0, cmd)
            pb.setJointMotorControlArray(
                self.robot,
                self.joint_index,
                pb.VELOCITY_CONTROL,
                targetVelocities=list(cmd),
                forces=self._forces,
                physicsClientId=self.client,
            )
            return
        # torque mode: the user's torques on top of gravity compensation (as the real arm's
        # controller adds it); a joint past its guard band gets a damped push back instead
        if np.any((q >= hi) | (q <= lo)):
            self.exit_control_mode("a joint reached its limit in torque mode: holding")
            return
        g = self.gravity_torques(q)
        tau = np.clip(g + cmd, -self.kin.effort * 4, self.kin.effort * 4)
        pb.setJointMotorControlArray(
            self.robot, self.joint_index, pb.TORQUE_CONTROL, forces=list(tau), physicsClientId=self.client
        )

    def gravity_torques(self, q) -> np.ndarray:
        """The joint torques (Nm) holding the arm still against gravity at joint angles `q`."""
        with self.lock:
            states = pb.getJointStates(self.robot, self._movable, physicsClientId=self.client)
            pos = [st[0] for st in states]
            for j, v in zip(self.joint_index, q, strict=True):
                pos[self._movable.index(j)] = float(v)
            zeros = [0.0] * len(pos)
            g = pb.calculateInverseDynamics(self.robot, pos, zeros, zeros, physicsClientId=self.client)
        return np.array([g[self._movable.index(j)] for j in self.joint_index])

    # ---------------------------------------------------------------- head

    def head_pan(self) -> float:
        with self.lock:
            return float(pb.getJointState(self.robot, self.head_index, physicsClientId=self.client)[0])

    def set_head_pan(self, angle: float, speed: float = 1.0) -> None:
        """Turn the head to `angle` (rad, clipped to its limits) at `speed` rad/s."""
        a, v = float(angle), float(speed)
        if not (math.isfinite(a) and math.isfinite(v)) or v <= 0:
            raise ValueError(f"head pan angle and speed must be finite (speed > 0), got {angle!r}, {speed!r}")
        with self.lock:
            self._head_target = min(HEAD_PAN_LIMITS[1], max(HEAD_PAN_LIMITS[0], a))
            self._head_speed = v

    def execute(
        self, trajectory: JointTrajectory, on_done: Callable[[], None] | None = None, tag: object = None
    ) -> Motion:
        """Replace the current motion by `trajectory`, starting now. It must start at the setpoint
        (in a raw velocity or torque mode: where the arm is; the mode ends)."""
        with self.lock:
            if self._mode != "position":
                self._mode = "position"
            self._motion.interrupt("preempted", self.sim_time)
            motion = Motion(trajectory, self.sim_time, on_done, tag=tag)
            self._motion = motion
            return motion

    @property
    def motion(self) -> Motion:
        return self._motion

    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's current target (position, velocity): where a new plan must start."""
        with self.lock:
            return self._setpoint_q.copy(), self._setpoint_qd.copy()

    def _read_joints(self) -> JointState:
        states = pb.getJointStates(self.robot, self.joint_index, physicsClientId=self.client)
        return JointState(
            np.array([s[0] for s in states]),
            np.array([s[1] for s in states]),
            np.array([s[3] for s in states]),
        )

    def joint_state(self) -> JointState:
        with self.lock:
            s = self._state
            return JointState(s.positions.copy(), s.velocities.copy(), s.efforts.copy())

    # ---------------------------------------------------------------- frames and objects

    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position, quaternion xyzw, linear velocity, angular velocity) of a robot link in base."""
        with self.lock:
            s = pb.getLinkState(
                self.robot,
                link,
                computeLinkVelocity=1,
                computeForwardKinematics=1,
                physicsClientId=self.client,
            )
        return np.array(s[4]), np.array(s[5]), np.array(s[6]), np.array(s[7])

    def hand_pose(self):
        return self.link_pose(self.hand_link)

    def tip_position(self) -> np.ndarray:
        return self.link_pose(self.tip_link)[0]

    def sponge_pose(self) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            p, q = pb.getBasePositionAndOrientation(self.sponge, physicsClientId=self.client)
        return np.array(p), np.array(q)

    def sponge_yaw(self) -> float:
        m = quat_to_matrix(self.sponge_pose()[1])
        return math.atan2(m[1, 0], m[0, 0])

    def reset_sponge(self, position=None, yaw: float = 0.0) -> None:
        """Put the sponge back (default: the board's centre), at rest.

        Refuses (ValueError, nothing moved) a position that is not 3 finite numbers within
        `SPONGE_REACH` of the base: a NaN sponge made every later RobotState invalid and the next
        action's preset crash the sim thread."""
        pos = list(self.scene.sponge_home if position is None else check_sponge_position(position))
        quat = pb.getQuaternionFromEuler([0, 0, yaw])
        with self.lock:
            pb.resetBasePositionAndOrientation(self.sponge, pos, quat, physicsClientId=self.client)
            pb.resetBaseVelocity(self.sponge, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def sponge_on_board(self, tolerance: float = 0.005) -> bool:
        """Whether the sponge rests on the cutting board: its centre over the board and its lowest
        corner within `tolerance` of the board's top (on any face: a flip may turn it over).

        False once it has slid over an edge, tipped on one or fallen to the table. The presets then
        reach for it wherever it lies, or swing through empty air; `reset_sponge()` puts it back."""
        pos, quat = self.sponge_pose()
        rot = quat_to_matrix(quat)
        sc = self.scene
        half_height = float(np.abs(rot[2]) @ np.asarray(sc.sponge_size)) / 2
        over = (
            abs(pos[0] - sc.board_center[0]) <= sc.board_size[0] / 2
            and abs(pos[1] - sc.board_center[1]) <= sc.board_size[1] / 2
        )
        return bool(over and abs(pos[2] - half_height - sc.board_top_z) <= tolerance)

    def surface_below(self, x: float, y: float) -> float:
        """Height of the fixed scene's top surface under (x, y): the board, the table, or -inf."""
        sc = self.scene
        if (
            abs(x - sc.board_center[0]) <= sc.board_size[0] / 2
            and abs(y - sc.board_center[1]) <= sc.board_size[1] / 2
        ):
            return sc.board_top_z
        if (
            abs(x - sc.table_center[0]) <= sc.table_size[0] / 2
            and abs(y - sc.table_center[1]) <= sc.table_size[1] / 2
        ):
            return sc.table_top_z
        return -math.inf

    def clearance(self, q) -> float:
        """Smallest height (m) of the arm above the table or board for joint angles `q`.

        The fork tip counts as a point, the wrist and forearm joints as balls of `LINK_RADIUS`
        around their frames: a kinematic check, cheap enough to run along a whole planned path
        before it starts (the sponge is not part of it: the actions touch it on purpose).
        """
        frames, hand = self.kin.frames(q)
        tip = hand @ FORK_TOOL
        points = [(tip[:3, 3], 0.0), (hand[:3, 3], LINK_RADIUS)] + [
            (f[:3, 3], LINK_RADIUS) for f in frames[3:]
        ]
        return min(float(p[2] - r - self.surface_below(p[0], p[1])) for p, r in points)

    def path_clearance(self, trajectory, dt: float = 0.05) -> float:
        """The smallest `clearance` along a planned joint trajectory, sampled every `dt` s."""
        n = max(1, int(math.ceil(trajectory.duration / dt)))
        return min(
            self.clearance(trajectory.sample(min(i * dt, trajectory.duration))[0]) for i in range(n + 1)
        )

    def path_collision(self, trajectory, start=None) -> str | None:
        """Why the planned `trajectory` must not run (it dips into the table or the board), or None.

        From a start already that low (`start`, default the trajectory's own), any path that goes
        no lower than it starts passes: the way out of a low pose must stay allowed."""
        q0 = trajectory.sample(0.0)[0] if start is None else start
        floor = min(0.0, self.clearance(q0)) - 1e-3
        low = self.path_clearance(trajectory)
        if low >= floor:
            return None
        if low < 0:
            return f"the planned path takes the arm {-low * 1000:.0f} mm into the table or board"
        return "the planned path goes lower into the table or board than the arm already is"

    def fork_on_fixed_scene(self) -> bool:
        """Whether the fork touches the table or the board (not the sponge, which it works on)."""
        with self.lock:
            return any(
                pb.getContactPoints(self.robot, body, physicsClientId=self.client)
                for body in (self.table, self.board)
            )

    def arm_in_contact(self) -> bool:
        """Whether a link of the arm other than the fork touches anything."""
        with self.lock:
            contacts = pb.getContactPoints(bodyA=self.robot, physicsClientId=self.client)
        return any(c[3] not in self._tool_links for c in contacts)

    def contact_with_sponge(self) -> bool:
        with self.lock:
            return bool(pb.getContactPoints(self.robot, self.sponge, physicsClientId=self.client))

    # ---------------------------------------------------------------- camera

    def render(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 of the arm and board from the robot-side camera (CPU renderer)."""
        cam = self.camera
        w, h = width or cam.width, height or cam.height
        if not hasattr(self, "_view"):
            self._view = pb.computeViewMatrix(cam.eye, cam.target, [0, 0, 1], physicsClientId=self.client)
        proj = pb.computeProjectionMatrixFOV(cam.fov_deg, w / h, 0.05, 5.0, physicsClientId=self.client)
        with self.lock:
            _, _, rgba, _, _ = pb.getCameraImage(
                w,
                h,
                self._view,
                proj,
                renderer=pb.ER_TINY_RENDERER,
                flags=pb.ER_NO_SEGMENTATION_MASK,
                physicsClientId=self.client,
            )
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]

    def render_jpeg(self, width: int | None = None, height: int | None = None, quality: int = 80) -> bytes:
        import cv2

        rgb = self.render(width, height)
        ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()

    # ---------------------------------------------------------------- life cycle

    def close(self) -> None:
        with self.lock:
            if not self._closed:
                self._closed = True
                pb.disconnect(physicsClientId=self.client)
                self._tick.notify_all()

    def __enter__(self) -> SawyerSim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SawyerSim(sim_time={self.sim_time:.3f}, realtime={self.realtime})"


#: How far from the robot's base a sponge may be placed (m): beyond any table this scene could have.
SPONGE_REACH = 3.0


def check_sponge_position(position: object) -> list[float]:
    """The position as 3 floats, or ValueError naming what is wrong with it."""
    try:
        pos = [float(v) for v in position]  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"sponge position must be 3 numbers [x, y, z] in metres, got {position!r}") from None
    if len(pos) != 3:
        raise ValueError(f"sponge position must be 3 numbers [x, y, z] in metres, got {len(pos)}")
    if not all(math.isfinite(v) for v in pos):
        raise ValueError(f"sponge position must be finite, got {pos}")
    if math.dist(pos, (0.0, 0.0, 0.0)) > SPONGE_REACH:
        raise ValueError(f"sponge position {pos} is more than {SPONGE_REACH} m from the robot's base")
    return pos
