"""The robot service: the executor on the simulated Sawyer, wired to Zenoh.

    teleop robot                     # or: python -m services.robot_side

Subscribes `robot/command` (the recognizer's ActionCommands, FIFO), `operator/control` (the
console's stop/resume), the recognizer's heartbeat and liveliness; publishes `robot/state`
(RobotState at state_hz of sim time) and `robot/camera` (JPEG CameraFrame at camera_hz); answers
the Intera-style API on `robot/api` (see `RobotApi.METHODS` and `client.RobotClient`).

One thread ("robot-sim") owns the simulation: it drains an inbox of events posted from the event
loop, ticks the executor (one physics step), and publishes state and camera frames itself (zenoh
publishers are thread-safe). Blocking API calls (`move_to_joint_positions`, `send_trajectory`
with wait) run in worker threads and wait on the sim clock (`SawyerSim.wait_until`).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from shared import keys
from shared.logs import RateLimitedLog
from shared.schemas import ActionCommand, CameraFrame, Heartbeat, Reply, Request, RobotState
from shared.service import ServiceContext, print_line

from . import api_models as am
from .backend import RobotBackend
from .executor import Executor, ExecutorConfig
from .intera import CommandRefused, Limb, MotionCommandResult, MotionTrajectory
from .intera.errors import UnknownEndpointError, UnknownJointError
from .intera.limb import ENDPOINTS
from .intera.msgs import PREEMPTED, STOPPED, TIMEOUT
from .kinematics import matrix_to_quat
from .settings import RobotSettings
from .sim import CameraConfig, SawyerSim, check_sponge_position

log = logging.getLogger(__name__)
RECOGNIZER = "recognizer"


class RobotRuntime:
    """The sim thread: executor ticks, state and camera publishing, an inbox for outside events."""

    def __init__(
        self,
        settings: RobotSettings,
        session: str,
        publish_state: Callable[[RobotState], None] | None = None,
        publish_camera: Callable[[CameraFrame], None] | None = None,
        clock: Callable[[], float] = time.time,
        sim: RobotBackend | None = None,
    ) -> None:
        self.settings = settings
        self.session = session
        self.sim = sim or SawyerSim(
            realtime=settings.realtime,
            physics_hz=settings.physics_hz,
            camera=CameraConfig(width=settings.camera_width, height=settings.camera_height),
        )
        self.executor = Executor(
            self.sim,
            ExecutorConfig(
                session=session,
                watchdog_s=settings.watchdog_s,
                heartbeat_timeout_s=settings.heartbeat_timeout_s,
                speed_ratio=settings.speed_ratio,
            ),
            clock=clock,
        )
        self.limb = Limb(self.sim)
        self.publish_state = publish_state
        self.publish_camera = publish_camera
        self.inbox: queue.SimpleQueue[Callable[[], Any]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self.camera_seq = 0
        self.states_published = 0
        self.publish_errors = 0
        self._warn = RateLimitedLog(log, 5.0)
        self.camera_s = 0.0  # wall time spent rendering and encoding
        self.latest_state: RobotState | None = None
        self._next_state = 0.0  # sim times of the next RobotState and camera frame
        self._next_camera = 0.0

    def post(self, fn: Callable[[], Any]) -> None:
        """Run `fn()` on the sim thread before its next tick."""
        self.inbox.put(fn)

    def stop(self) -> None:
        self._stop.set()

    def camera_frame(self) -> CameraFrame:
        import cv2

        s = self.settings
        t0 = time.perf_counter()
        w, h = s.camera_width, s.camera_height
        if s.camera_render_scale < 1.0:
            rw, rh = max(16, int(w * s.camera_render_scale)), max(16, int(h * s.camera_render_scale))
            rgb = cv2.resize(self.sim.render(rw, rh), (w, h), interpolation=cv2.INTER_LINEAR)
        else:
            rgb = self.sim.render(w, h)
        ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, s.camera_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        self.camera_s += time.perf_counter() - t0
        frame = CameraFrame(
            session=self.session,
            seq=self.camera_seq,
            time=self.executor.clock(),
            width=w,
            height=h,
            data=buf.tobytes(),
        )
        self.camera_seq += 1
        return frame

    def run(self, duration_s: float | None = None) -> None:
        """Loop until stop() (or `duration_s` of sim time): events, tick, publish."""
        s = self.settings
        sim = self.sim
        state_dt = 1.0 / s.state_hz
        camera_dt = 1.0 / s.camera_hz if s.camera_hz > 0 else 0.0
        end = None if duration_s is None else sim.sim_time + duration_s
        with sim.driving():
            while not self._stop.is_set() and (end is None or sim.sim_time < end - 1e-9):
                while True:
                    try:
                        fn = self.inbox.get_nowait()
                    except queue.Empty:
                        break
                    try:
                        fn()
                    except Exception:
                        log.exception("robot event failed")
                # A failing tick is not survivable (the controller's state is unknown): it ends
                # this thread, and run_robot turns that into the service failing loudly.
                self.executor.tick()
                now = sim.sim_time
                try:
                    if now >= self._next_state - 1e-9:
                        self._next_state = max(self._next_state + state_dt, now - state_dt)
                        self.latest_state = self.executor.state()
                        self.states_published += 1
                        if self.publish_state is not None:
                            self.publish_state(self.latest_state)
                    if camera_dt and self.publish_camera is not None and now >= self._next_camera - 1e-9:
                        self._next_camera = max(self._next_camera + camera_dt, now - camera_dt)
                        self.publish_camera(self.camera_frame())
                except Exception as exc:  # a lost state or camera frame is not worth the arm stopping
                    self.publish_errors += 1
                    self._warn.warning(
                        "publishing state/camera failed (%d so far): %r", self.publish_errors, exc
                    )

    def close(self) -> None:
        self.sim.close()


def _pose_dict(p: dict[str, Any]) -> dict[str, list[float]]:
    return {k: [float(x) for x in v] for k, v in p.items()}


class RobotApi:
    """Request -> Reply for the Intera-style API over Zenoh. Methods and their args:

    joint_names; joint_angles; joint_velocities; joint_efforts; endpoint_pose; endpoint_velocity;
    state (the latest RobotState as a dict); set_joint_position_speed(speed);
    move_to_joint_positions(positions, timeout=15, threshold=0.0087); move_to_neutral(timeout, speed);
    ik_request(pose, end_point='right_hand', joint_seed=None); fk_request(joint_angles, end_point);
    send_trajectory(trajectory: MotionTrajectory.to_dict(), wait_for_result=True, timeout=None);
    stop_trajectory(); reset_sponge(position=None).

    Motions are refused while a commanded action executes (send hold first) and while the
    operator's stop is latched; a recognizer action command in turn preempts an API motion.
    """

    MOTIONS = {
        "set_joint_positions",
        "move_to_joint_positions",
        "move_to_neutral",
        "send_trajectory",
        "set_joint_velocities",
        "set_joint_torques",
    }
    # Each method's arguments, as a strict pydantic model (api_models.py); a method not listed
    # takes none. Checked before the method runs: a refusal has moved nothing.
    ARGS: dict[str, type[am.Strict]] = {
        "set_joint_position_speed": am.SpeedArgs,
        "set_joint_positions": am.PositionsArgs,
        "move_to_joint_positions": am.MoveArgs,
        "move_to_neutral": am.NeutralArgs,
        "ik_request": am.IkArgs,
        "fk_request": am.FkArgs,
        "send_trajectory": am.SendTrajectoryArgs,
        "reset_sponge": am.SpongeArgs,
        "tip_state": am.TipArgs,
        "set_joint_velocities": am.VelocitiesArgs,
        "set_joint_torques": am.TorquesArgs,
        "set_command_timeout": am.TimeoutArgs,
        "set_head_pan": am.HeadArgs,
    }

    def __init__(self, runtime: RobotRuntime) -> None:
        self.rt = runtime
        self.limb = runtime.limb
        self.requests = 0
        self.refused = 0

    def _reply(self, ok: bool, result: Any = None, error: str = "") -> Reply:
        return Reply(session=self.rt.session, ok=ok, result=result, error=error)

    def check(self, method: str) -> str:
        """Why `method` may not run now ('' when it may): unknown, operator stop, busy."""
        if getattr(self, f"m_{method}", None) is None:
            methods = sorted(n[2:] for n in dir(self) if n.startswith("m_"))
            return f"unknown method {method!r}; methods: {methods}"
        if method in self.MOTIONS and self.rt.executor.operator_stopped:
            return "operator stop latched: resume from the operator console first"
        if method in self.MOTIONS and self.rt.executor.busy():
            return f"busy: executing {self.rt.executor.plan.action!r} (send hold first)"
        return ""

    def run(self, method: str, args: dict[str, Any]) -> Any:
        """Validate `args` (RobotApi.ARGS) and call the method; raises CommandRefused and the like.

        `handle` runs it in a worker thread; `teleop intera-run --sim` calls it directly."""
        model = self.ARGS.get(method, am.NoArgs)
        kwargs = am.api_dump(am.validate(model, args, f"{method}'s arguments"))
        return getattr(self, f"m_{method}")(**kwargs)

    async def handle(self, req: Request) -> Reply:
        self.requests += 1
        why = self.check(req.method)
        if why:
            if not why.startswith("unknown method"):
                self.refused += 1
            return self._reply(False, error=why)
        try:
            result = await asyncio.to_thread(functools.partial(self.run, req.method, req.args))
        except (CommandRefused, TypeError, ValueError) as exc:
            self.refused += 1
            return self._reply(False, error=f"{type(exc).__name__}: {exc}")
        return self._reply(True, result)

    # -- getters
    def m_joint_names(self) -> list[str]:
        return self.limb.joint_names()

    def m_joint_angles(self) -> dict[str, float]:
        return self.limb.joint_angles()

    def m_joint_velocities(self) -> dict[str, float]:
        return self.limb.joint_velocities()

    def m_joint_efforts(self) -> dict[str, float]:
        return self.limb.joint_efforts()

    def m_endpoint_pose(self) -> dict[str, list[float]]:
        return _pose_dict(self.limb.endpoint_pose())

    def m_endpoint_velocity(self) -> dict[str, list[float]]:
        return _pose_dict(self.limb.endpoint_velocity())

    def m_tip_state(self, tip: str = "right_hand") -> dict[str, list[float]]:
        """Pose and twist of an end point (right_hand or utensil_tip) from the joint state."""
        if tip not in ENDPOINTS:
            raise UnknownEndpointError(f"unknown end point {tip!r}; known: {list(ENDPOINTS)}")
        js = self.rt.sim.joint_state()
        jac, m = self.rt.sim.kin.jacobian(js.positions, ENDPOINTS[tip])
        twist = jac @ js.velocities
        return {
            "position": [float(v) for v in m[:3, 3]],
            "orientation": [float(v) for v in matrix_to_quat(m[:3, :3])],
            "linear": [float(v) for v in twist[:3]],
            "angular": [float(v) for v in twist[3:]],
        }

    def m_endpoint_effort(self) -> dict[str, list[float]]:
        """The wrench at right_hand (N, Nm) the joint torques beyond gravity's correspond to."""
        sim = self.rt.sim
        js = sim.joint_state()
        jac, _ = sim.kin.jacobian(js.positions)
        external = js.efforts - sim.gravity_torques(js.positions)
        wrench = np.linalg.pinv(jac.T, rcond=1e-3) @ external
        return {"force": [float(v) for v in wrench[:3]], "torque": [float(v) for v in wrench[3:]]}

    def _indexed(self, values: dict[str, float]) -> dict[int, float]:
        names = self.limb.joint_names()
        unknown = [n for n in values if n not in names]
        if unknown:
            raise UnknownJointError(f"unknown joint names {unknown}; joints are {names}")
        return {names.index(n): v for n, v in values.items()}

    def m_set_joint_velocities(self, velocities: dict[str, float]) -> bool:
        """Velocity mode (rad/s, clipped to each joint's limit) until the command timeout."""
        self.rt.sim.set_joint_velocities(self._indexed(velocities))
        return True

    def m_set_joint_torques(self, torques: dict[str, float]) -> bool:
        """Torque mode (Nm on top of gravity compensation, clipped to the effort limits)."""
        self.rt.sim.set_joint_torques(self._indexed(torques))
        return True

    def m_set_command_timeout(self, timeout: float) -> bool:
        self.rt.sim.set_command_timeout(timeout)
        return True

    def m_exit_control_mode(self) -> str:
        self.rt.sim.exit_control_mode()
        return self.rt.sim.control_mode

    def m_control_mode(self) -> str:
        return self.rt.sim.control_mode

    def m_head_pan(self) -> float:
        return self.rt.sim.head_pan()

    def m_set_head_pan(self, angle: float, speed: float = 1.0) -> float:
        """Turn the head towards `angle` (clipped to its limits) at `speed` rad/s; returns at once."""
        self.rt.sim.set_head_pan(angle, speed)
        return self.rt.sim.head_pan()

    def m_joint_limits(self) -> dict[str, dict[str, float]]:
        """The joint position, velocity, acceleration and effort limits, by name."""
        kin, names = self.rt.sim.kin, self.limb.joint_names()

        def named(values) -> dict[str, float]:
            return {n: float(v) for n, v in zip(names, values, strict=True)}

        return {
            "lower": named(kin.lower),
            "upper": named(kin.upper),
            "velocity": named(kin.velocity),
            "accel": named(kin.accel),
            "effort": named(kin.effort),
        }

    def m_sim_time(self) -> float:
        return self.rt.sim.sim_time

    def m_state(self) -> dict[str, Any] | None:
        st = self.rt.latest_state
        if st is None:
            return None
        d = st.model_dump(mode="python")
        for k, v in list(d.items()):
            if isinstance(v, np.ndarray):
                d[k] = v.tolist()
        return d

    # -- kinematics
    def m_ik_request(
        self,
        pose: dict[str, Any],
        end_point: str = "right_hand",
        joint_seed=None,
        nullspace_goal=None,
        allow_collision: bool = False,
        nullspace_gain: float = 0.4,
    ) -> Any:
        if end_point not in ENDPOINTS:  # ik_request would only say False
            raise UnknownEndpointError(f"unknown end point {end_point!r}; known: {list(ENDPOINTS)}")
        return self.limb.ik_request(
            pose,
            end_point,
            joint_seed=joint_seed,
            nullspace_goal=nullspace_goal,
            nullspace_gain=nullspace_gain,
            allow_collision=bool(allow_collision),
        )

    def m_fk_request(self, joint_angles, end_point: str = "right_hand") -> Any:
        pose, collision = self.limb.forward_kinematics(joint_angles, end_point)
        return {
            "position": list(pose.position),
            "orientation": list(pose.orientation),
            "inCollision": bool(collision),
        }

    # -- motions
    def m_set_joint_position_speed(self, speed: float = 0.3) -> float:
        self.limb.set_joint_position_speed(speed)
        return self.limb.speed_ratio

    def m_set_joint_positions(self, positions: dict[str, float]) -> bool:
        self.limb.set_joint_positions(positions)
        return True

    def m_move_to_joint_positions(
        self, positions: dict[str, float], timeout: float = 15.0, threshold: float = 0.008726646
    ) -> bool:
        return self.limb.move_to_joint_positions(positions, timeout=timeout, threshold=threshold)

    def m_move_to_neutral(self, timeout: float = 15.0, speed: float = 0.3) -> bool:
        return self.limb.move_to_neutral(timeout=timeout, speed=speed)

    def m_send_trajectory(
        self, trajectory: dict[str, Any], wait_for_result: bool = True, timeout: float | None = None
    ) -> dict[str, Any]:
        traj = MotionTrajectory.from_dict(trajectory, self.limb)
        result = traj.send_trajectory(wait_for_result=wait_for_result, timeout=timeout)
        if result is True:
            return {"result": True, "errorId": "", "last_successful_waypoint": -1, "message": "started"}
        return result.to_dict()

    def m_stop_trajectory(self) -> dict[str, Any]:
        ex = self.rt.executor
        if ex.busy():
            # The executor would restart the commanded action on its next tick: latch the stop
            # there instead, as the console's STOP does, and wait for the arm to come to rest.
            latched = threading.Event()

            def latch() -> None:
                ex.latch_stop("stop_trajectory over the API during a commanded action")
                ex.update(ex.clock())
                latched.set()

            self.rt.post(latch)
            if not latched.wait(5.0):
                raise CommandRefused("the simulation did not answer")
            motion = self.rt.sim.motion
            rested = self.rt.sim.wait_until(lambda: motion.done or bool(motion.interrupted), 5.0)
            latched = "latched like the operator's stop: resume from the operator console"
            if rested and not motion.interrupted:
                error_id, message = "", f"stopped the commanded action; {latched}"
            elif motion.interrupted:
                error_id = PREEMPTED
                message = f"the stop was {motion.interrupted} before the arm came to rest; {latched}"
            elif self.rt.sim.released:  # the service is stopping: not a timeout of the stop
                error_id = STOPPED
                message = f"the robot service is stopping: the arm was not at rest yet; {latched}"
            else:
                error_id, message = TIMEOUT, f"the arm was not at rest after 5 s; {latched}"
            return MotionCommandResult(
                not error_id, error_id, 0, message, motion.trajectory.duration
            ).to_dict()
        traj = MotionTrajectory(limb=self.limb)
        return traj.stop_trajectory(wait_for_result=True, timeout=5.0).to_dict()

    def m_reset_sponge(self, position: list[float] | None = None) -> bool:
        if position is not None:
            try:
                position = check_sponge_position(position)
            except ValueError as exc:
                raise CommandRefused(str(exc)) from None
        done = threading.Event()

        def reset() -> None:
            self.rt.sim.reset_sponge(position)
            done.set()

        self.rt.post(reset)
        if not done.wait(5.0):
            raise CommandRefused("the simulation did not answer")
        return True


async def run_robot(ctx: ServiceContext, s: RobotSettings) -> None:
    t = ctx.transport
    state_pub = t.publisher(keys.STATE)
    cam_pub = t.publisher(keys.CAMERA)
    runtime = await asyncio.to_thread(RobotRuntime, s, t.session_id, state_pub.put, cam_pub.put)
    ex = runtime.executor
    commands = t.subscribe(keys.COMMAND, ActionCommand, policy="fifo")
    control = t.subscribe(keys.OPERATOR_CONTROL, ActionCommand, policy="fifo")
    heartbeats = t.subscribe(keys.HEARTBEAT.format(service=RECOGNIZER), Heartbeat, policy="latest")

    def on_peer(service: str, alive: bool) -> None:
        if service == RECOGNIZER:
            runtime.post(functools.partial(ex.on_peer, alive))

    t.watch_peers(on_peer)
    if RECOGNIZER in t.peers:
        on_peer(RECOGNIZER, True)
    api = RobotApi(runtime)
    if s.api:
        t.queryable(keys.ROBOT_API, api.handle)

    async def pump(sub, handler) -> None:
        async for msg in sub:
            runtime.post(functools.partial(handler, msg))

    async def report() -> None:
        while not await ctx.sleep(1.0):
            ctx.counters.update(ex.counters)
            ctx.counters["states_published"] = runtime.states_published
            ctx.counters["camera_frames"] = runtime.camera_seq
            ctx.counters["api_requests"] = api.requests
            ctx.counters["api_refused"] = api.refused
            ctx.counters["publish_errors"] = runtime.publish_errors
            ctx.status = ex.mode

    def sim_thread() -> None:
        try:
            runtime.run()
        except Exception:
            log.exception("the simulation thread failed")

    thread = threading.Thread(target=sim_thread, name="robot-sim", daemon=True)
    thread.start()
    tasks = [
        asyncio.create_task(pump(commands, ex.on_command)),
        asyncio.create_task(pump(control, ex.on_control)),
        asyncio.create_task(pump(heartbeats, lambda _hb: ex.on_heartbeat())),
        asyncio.create_task(report()),
    ]
    # Everything from here on is inside the try: the sim thread publishes until runtime.stop(),
    # and a failure before the loop (it was the ready line) left it publishing into the
    # transport being closed.
    try:
        log.info(
            "robot ready: commands on %s, state on %s (%g Hz), camera on %s (%g Hz), api on %s",
            t.key(keys.COMMAND),
            t.key(keys.STATE),
            s.state_hz,
            t.key(keys.CAMERA),
            s.camera_hz,
            t.key(keys.ROBOT_API) if s.api else "-",
        )
        print_line("robot ready")
        while not await ctx.sleep(0.2):
            if not thread.is_alive():  # the sim thread died: fail, never heartbeat "ok" over a dead arm
                raise RuntimeError("the simulation thread stopped (its error is logged above)")
    finally:
        runtime.stop()
        for task in tasks:
            task.cancel()
        with contextlib.suppress(BaseException):
            await asyncio.gather(*tasks, return_exceptions=True)
        await asyncio.to_thread(thread.join, 5.0)
        runtime.close()
