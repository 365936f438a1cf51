"""The executor: turns the recognizer's level-triggered ActionCommands into preset motions on the sim.

No network here: feed it `ActionCommand`s, peer events and the time, call `tick()` to step the
sim, read `RobotState`s from `state()`. `service.py` wires it to Zenoh.

    ex = Executor(SawyerSim(realtime=False), ExecutorConfig(), clock=lambda: t0 + sim.sim_time)
    ex.on_command(ActionCommand(session="s", command_id=1, action="cut", issued_time=now))
    for _ in range(240): ex.tick()

Rules:
- Commands repeat the desired action with monotonic ids per run (`epoch`) of each origin. A
  repeated id is a duplicate and a lower one out of order: both are ignored. A higher epoch
  restarts the id count (a new run); a lower epoch is ignored while the run followed is alive, and
  followed once that run is lost (none of its commands applied for watchdog_s; for the recognizer
  also the watchdog or its liveliness; never for the operator's console). A command older than its
  ttl_s is refused as stale, one stamped more than ttl_s ahead of the robot's clock as future.
  Each verdict is counted in `counters`, and each refusal logged (at most every 5 s per kind).
- Origins are the wire contract's closed set (`COMMAND_ORIGINS`), one track each, so the table
  stays three entries whatever arrives. Each has its channel: `on_command` (robot/command) takes
  the recognizer's and clients', `on_control` (operator/control) the operator's; any other is
  refused as `bad_origin` before it touches a track (a recognizer-key "operator resume" released
  the console's latched stop, and an "operator" command naming another origin moved its epoch).
- The commanded action's preset runs and repeats while that action stays commanded (re-solved
  relative to the sponge's pose at each repeat). A different action preempts at once: the new plan
  starts from the controller's current setpoint and velocity (no jump), lifts the fork to a safe
  height if it is low, then enters the new preset. `hold` decelerates and holds in place; `stop`
  decelerates, lifts the fork clear of the sponge and holds there. The operator's console
  (origin "operator", stream operator/control) latches a `stop` that only its `resume` releases
  (a recognizer's `resume` does not), that is obeyed however old it is, and that refuses and
  halts API motions while it holds.
- Watchdog: once armed by a first valid command, losing the recognizer for more than `watchdog_s`
  (no valid command, liveliness token gone, or heartbeats silent) decelerates the arm and holds
  it (mode "watchdog"); nothing new starts until a valid command arrives again.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from shared.logs import RateLimitedLog
from shared.schemas import COMMAND_ORIGINS, ActionCommand, RobotState

from . import interp
from .backend import RobotBackend
from .intera.limb import API_TAG
from .kinematics import IKError, matrix_to_quat
from .sim import FORK_TOOL
from .trajectories import ACTIONS, SAFE_HEIGHT, PresetLibrary, PresetUnreachable, sponge_frame

log = logging.getLogger(__name__)

PRESET_TAG = "preset"
COUNTER_NAMES = (
    "applied",
    "duplicate",
    "out_of_order",
    "old_epoch",
    "stale",
    "future",
    "bad_origin",
    "preempted",
    "cycles",
    "watchdog",
    "unreachable",
    "collision",
    "off_board",
    "control",
)


REFUSALS = ("duplicate", "out_of_order", "old_epoch", "stale", "future", "bad_origin")  # counted verdicts
#: which origins each entry point takes: the channel a command came on decides, not its claim
COMMAND_CHANNEL_ORIGINS = frozenset(o for o in COMMAND_ORIGINS if o != "operator")  # robot/command
CONTROL_CHANNEL_ORIGINS = frozenset(("operator",))  # operator/control


@dataclass
class _Track:
    """What the executor follows of one origin's commands."""

    epoch: int = -1
    last_id: int = -1
    applied_at: float | None = None  # executor clock of its last applied command


@dataclass
class ExecutorConfig:
    session: str = "default"
    watchdog_s: float = 1.0
    heartbeat_timeout_s: float = 1.5  # heartbeats at 2 Hz: three missed ones
    speed_ratio: float = 0.6  # presets' joint speed ratio; each segment scales it by its own factor
    transition_speed: float = 0.6  # factor for the moves between presets
    retry_unreachable_s: float = 1.0


@dataclass
class _Plan:
    action: str | None
    motion: object
    started_time: float  # unix
    kind: str  # "preset" | "hold" | "stop" | "watchdog"


@dataclass
class Executor:
    sim: RobotBackend  # the arm: SawyerSim here, a real Intera backend on a robot (docs/robot.md)
    config: ExecutorConfig = field(default_factory=ExecutorConfig)
    clock: Callable[[], float] = time.time

    def __post_init__(self) -> None:
        self.presets = PresetLibrary(self.sim.kin)
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self.mode = "idle"
        self.desired: str | None = None
        self.epoch = -1
        self.last_id = -1
        self.last_origin = ""
        # one per origin of the closed set, made here: a command never adds an entry
        self._tracks: dict[str, _Track] = {o: _Track() for o in COMMAND_ORIGINS}
        self.operator_stopped = False
        self.armed = False
        self.tripped = False
        self.last_valid: float | None = None
        self.peer_alive: bool | None = None
        self.peer_lost_at: float | None = None
        self.last_heartbeat: float | None = None
        self.plan: _Plan | None = None
        self._unreachable_at: tuple[str, float] | None = None
        self._warn = RateLimitedLog(log, 5.0)
        # one limiter per verdict, so a burst of one kind does not hide the first of another
        self._verdict_log = {v: RateLimitedLog(log, 5.0) for v in REFUSALS}

    # ---------------------------------------------------------------- inputs

    def _judge(self, cmd: ActionCommand, now: float, allowed: frozenset[str]) -> str:
        """Dedup / ordering / TTL verdict for one command, per origin (recognizer, operator, client).

        `allowed`: the origins the channel it came on may carry; any other origin (also one
        outside the wire contract, from a caller that skipped validation) is refused before a
        track is looked at. The origin's track (epoch, last id) changes only when the command is
        applied: a stale command of a lower epoch must not switch the robot over to that epoch's run.
        """
        track = self._tracks.get(cmd.origin) if cmd.origin in allowed else None
        if track is None:
            return self._refuse(
                "bad_origin",
                "command %d (%s) with origin %.40r ignored: this channel takes %s",
                cmd.command_id,
                cmd.action,
                cmd.origin,
                " or ".join(sorted(allowed)),
            )
        if cmd.origin == "operator" and cmd.action == "stop":
            # An operator stop is obeyed whatever its epoch, id or age (or clock skew): a second
            # console (or one restarted after a clock step back) made the first one's STOP an
            # "old_epoch" no-op. Stops are idempotent, so a duplicate is harmless.
            # (still tracked, so a resume sent before this stop cannot release it)
            if cmd.epoch > track.epoch:
                track.epoch, track.last_id = cmd.epoch, cmd.command_id
            elif cmd.epoch == track.epoch:
                track.last_id = max(track.last_id, cmd.command_id)
            self.last_id, self.last_origin = cmd.command_id, cmd.origin
            return "applied"
        last_id, lost = track.last_id, ""
        if cmd.epoch > track.epoch:
            last_id = -1  # a new run: its ids restart
        elif cmd.epoch < track.epoch:
            lost = self._run_lost(cmd.origin, track, now)
            if not lost:
                return self._refuse(
                    "old_epoch",
                    "%s command %d (%s) of epoch %d ignored: the %s run of epoch %d is alive "
                    "(a lower epoch is followed once that run is lost)",
                    cmd.origin,
                    cmd.command_id,
                    cmd.action,
                    cmd.epoch,
                    cmd.origin,
                    track.epoch,
                )
            last_id = -1  # the lost run is replaced: see _run_lost
        if cmd.command_id <= last_id:
            verdict = "duplicate" if cmd.command_id == last_id else "out_of_order"
            return self._refuse(
                verdict,
                "%s command %d (%s) of epoch %d ignored as %s: ids must grow within an epoch "
                "(last applied %d)",
                cmd.origin,
                cmd.command_id,
                cmd.action,
                cmd.epoch,
                verdict,
                last_id,
                quiet=cmd.origin == "operator" and verdict == "duplicate",  # the console repeats each
            )
        age = now - cmd.issued_time  # (an operator stop returned above: never too old)
        if age > cmd.ttl_s:
            return self._refuse(
                "stale",
                "stale command %d (%s): %.3f s old, ttl %.3f s",
                cmd.command_id,
                cmd.action,
                age,
                cmd.ttl_s,
            )
        if -age > cmd.ttl_s:
            # Stamped further ahead of this clock than its ttl: a skewed clock (or a made-up
            # time) would otherwise keep a command fresh for ever.
            return self._refuse(
                "future",
                "command %d (%s) issued %.3f s in the future (more than its ttl %.3f s): "
                "the sender's clock is ahead of the robot's",
                cmd.command_id,
                cmd.action,
                -age,
                cmd.ttl_s,
            )
        if cmd.epoch != track.epoch and track.epoch >= 0:
            why = f" after the old was lost ({lost})" if lost else ""
            log.info("new %s epoch %d (was %d)%s: ids restart", cmd.origin, cmd.epoch, track.epoch, why)
        track.epoch, track.last_id, track.applied_at = cmd.epoch, cmd.command_id, now
        # acknowledged together: RobotState pairs last_command_id with last_command_origin (an
        # operator stop paired the recognizer's last id with origin "operator")
        self.last_id, self.last_origin = cmd.command_id, cmd.origin
        return "applied"

    def _run_lost(self, origin: str, track: _Track, now: float) -> str:
        """Why the run of `origin` the robot follows counts as lost ('' while it is alive).

        A new run of that origin may then count from a lower epoch (a clock behind, or stepped
        back, or a client whose epoch is not a time): the robot follows it instead of ignoring
        it until the old epoch is passed, which for a client that came back with epoch 0 after
        one of time-in-ms was never. A run is lost when none of its commands has been applied
        for more than watchdog_s (what trips the watchdog while the robot follows it); the
        recognizer's also when the watchdog tripped or its liveliness token went away. A run
        that is alive re-sends at its rate, so a stale duplicate of an older epoch is still
        refused. The operator's console is never "lost": its resume releases a latched stop,
        and an older console's must not (its stop gets through whatever its epoch).
        """
        if origin == "operator":
            return ""
        if origin == "recognizer" and self.tripped:
            return "watchdog tripped"
        if origin == "recognizer" and self.peer_alive is False:
            return "liveliness lost"
        w = self.config.watchdog_s
        if track.applied_at is None or now - track.applied_at > w:
            return f"no command of it applied for more than {w:g} s"
        return ""

    def _refuse(self, verdict: str, msg: str, *args: object, quiet: bool = False) -> str:
        """Count a refused command under `verdict` and log why (rate-limited per verdict)."""
        if quiet:
            log.debug(msg, *args)
        else:
            self._verdict_log[verdict].warning(msg, *args)
        return self._count(verdict)

    def on_command(self, cmd: ActionCommand, now: float | None = None) -> str:
        """Judge one robot/command command (the recognizer's or a client's); returns its verdict
        ("applied" or the counter it went to). An "operator" one is refused: the console's stop
        and resume come on operator/control (`on_control`), which only its identity may put on."""
        now = self.clock() if now is None else now
        verdict = self._judge(cmd, now, COMMAND_CHANNEL_ORIGINS)
        if verdict != "applied":
            return verdict
        self.epoch = cmd.epoch
        self.last_valid = now
        self.armed = True
        if self.tripped:
            log.info("commands are back (%s): watchdog released", cmd.action)
            self.tripped = False
        # A valid command is proof of life of its sender.
        self.peer_alive, self.peer_lost_at = True, None
        if self.last_heartbeat is not None:
            self.last_heartbeat = max(self.last_heartbeat, now)
        if cmd.action != "resume":  # only the operator's own resume releases its stop (on_control)
            self.desired = cmd.action
        return self._count("applied")

    def on_control(self, cmd: ActionCommand, now: float | None = None) -> str:
        """The operator's console (operator/control, origin "operator" only): `stop` latches a
        stop that only `resume` releases."""
        now = self.clock() if now is None else now
        verdict = self._judge(cmd, now, CONTROL_CHANNEL_ORIGINS)
        if verdict != "applied":
            return verdict
        if cmd.action == "stop":
            if not self.operator_stopped:
                log.warning("operator stop: halting until resume")
            self.operator_stopped = True
        elif cmd.action == "resume":
            if self.operator_stopped:
                log.info("operator resume")
            self.operator_stopped = False
            if self.mode == "stopped":
                # the next recognizer command decides what comes next; a tripped watchdog still holds
                self.mode = "watchdog" if self.tripped else "hold"
        return self._count("control")

    def latch_stop(self, why: str) -> None:
        """Stop as the operator's console does (latched until its resume), for a stop that comes
        another way (the request/reply API's stop_trajectory) while a commanded action runs: a
        plain stop there was undone by the executor on its next tick."""
        if not self.operator_stopped:
            log.warning("%s: halting until the operator resumes", why)
        self.operator_stopped = True

    def on_peer(self, alive: bool, now: float | None = None) -> None:
        """The recognizer's liveliness token appeared (True) or went away (False)."""
        now = self.clock() if now is None else now
        if alive:
            self.peer_alive, self.peer_lost_at = True, None
        elif self.peer_alive is not False:
            self.peer_alive, self.peer_lost_at = False, now

    def on_heartbeat(self, now: float | None = None) -> None:
        self.last_heartbeat = self.clock() if now is None else now

    def _count(self, name: str) -> str:
        self.counters[name] = self.counters.get(name, 0) + 1
        return name

    # ---------------------------------------------------------------- the loop

    def lost(self, now: float) -> str:
        """Why the recognizer counts as lost now ('' if it does not)."""
        if not self.armed:
            return ""
        w = self.config.watchdog_s
        if self.peer_alive is False and self.peer_lost_at is not None and now - self.peer_lost_at > w:
            return "liveliness lost"
        hb_timeout = max(w, self.config.heartbeat_timeout_s)
        if self.last_heartbeat is not None and now - self.last_heartbeat > hb_timeout:
            return "heartbeats lost"
        if self.last_valid is not None and now - self.last_valid > w:
            return "no valid command"
        return ""

    def tick(self, now: float | None = None, steps: int = 1) -> None:
        """Decide what to do at `now`, then advance the simulation by `steps` physics steps."""
        now = self.clock() if now is None else now
        self.update(now)
        self.sim.step(steps)

    def update(self, now: float) -> None:
        if not self.tripped:
            why = self.lost(now)
            if why:
                self.tripped = True
                self.desired = None
                self._count("watchdog")
                log.warning(
                    "watchdog: %s for more than %.2f s: decelerating and holding", why, self.config.watchdog_s
                )
                self._halt(now, "watchdog")
                return
        if self.operator_stopped:
            # Halt again if anything else took the arm while the stop is latched.
            p = self.plan
            if self.mode != "stopped" or p is None or self.sim.motion is not p.motion:
                self._halt(now, "stop")
            return
        if self.tripped:
            return
        d = self.desired
        if d in ACTIONS:
            p = self.plan
            own = p is not None and self.sim.motion is p.motion
            if p is None or p.action != d or not own:
                if p is not None and p.kind == PRESET_TAG and own and not p.motion.done:
                    self._count("preempted")
                self._start(d, now)
            elif p.motion.done:
                self._count("cycles")
                self._start(d, now)
        elif d == "hold" and self.mode != "hold":
            self._halt(now, "hold")
        elif d == "stop" and self.mode != "stopped":
            self._halt(now, "stop")

    # ---------------------------------------------------------------- planning

    def _velocity(self, factor: float) -> np.ndarray:
        return self.sim.kin.velocity * min(1.0, max(0.01, self.config.speed_ratio * factor))

    @staticmethod
    def _fork_below(tip: np.ndarray, height: float) -> bool:
        """Whether the fork tip (its 4x4 pose) is more than 1 cm below `height`: it needs a lift."""
        return bool(tip[2, 3] < height - 0.01)

    def _lift_waypoint(self, q: np.ndarray, height: float) -> np.ndarray | None:
        """Joint angles with the fork tip straight above where `q` puts it, at `height` (base z)."""
        kin = self.sim.kin
        tip = kin.fk_matrix(q, FORK_TOOL)
        if not self._fork_below(tip, height):
            return None
        try:
            return kin.ik([tip[0, 3], tip[1, 3], height], matrix_to_quat(tip[:3, :3]), seed=q, tool=FORK_TOOL)
        except IKError:
            return None

    def _start(self, action: str, now: float) -> None:
        if (
            self._unreachable_at
            and self._unreachable_at[0] == action
            and now - self._unreachable_at[1] < self.config.retry_unreachable_s
        ):
            return
        try:
            preset = self.presets.for_sim(action, self.sim)
        except PresetUnreachable as exc:
            self._unreachable_at = (action, now)
            self._count("unreachable")
            self._warn.warning("%s is unreachable for the sponge where it is: %s", action, exc)
            self._halt(now, "hold")
            return
        self._unreachable_at = None
        if not self.sim.sponge_on_board():
            # The preset still reaches for the sponge where it lies (it may be pushed back), but
            # an arm swinging through air for minutes with nothing in any log was the soak's find.
            self._count("off_board")
            pos = self.sim.sponge_pose()[0]
            self._warn.warning(
                "the sponge is off the cutting board (at %.2f, %.2f, %.2f): %s reaches for it where "
                "it lies; put it back with the API's reset_sponge",
                *pos[:3],
                action,
            )
        kin = self.sim.kin
        with self.sim.lock:
            q0, v0 = self.sim.setpoint()
            height = preset.frame.origin[2] + SAFE_HEIGHT
            stop = None
            low = self._fork_below(kin.fk_matrix(q0, FORK_TOOL), height)  # (a failed lift IK is low too)
            if np.any(np.abs(v0) > 1e-6) and low:
                # The fork is low and moving (a preemption, e.g. a flip on its way down): a quintic
                # to the lift point from here would carry that motion on first, below where the
                # interrupted action itself goes and into the board. Stop, then lift from rest.
                stop = interp.plan_stop(q0, v0, kin.accel, kin.lower, kin.upper)
                q0, v0 = stop.end, np.zeros_like(v0)
            waypoints, speeds, blend, labels = [], [], [], []
            lift = self._lift_waypoint(q0, height)
            if lift is not None:
                waypoints, speeds, blend, labels = [lift], [self.config.transition_speed], [False], ["lift"]
            waypoints += preset.joints
            speeds += [self.config.transition_speed] + preset.speeds[1:]
            blend += preset.blend
            labels += preset.labels
            traj = interp.plan(
                q0,
                waypoints,
                [self._velocity(s) for s in speeds],
                kin.accel,
                v_start=v0,
                labels=labels,
                blend=blend,
                lower=kin.lower,
                upper=kin.upper,
            )
            if stop is not None:
                lead = len(stop.segments) + traj.lead
                traj = interp.concat(stop, traj)
                traj.lead = lead
            # The same kinematic check the API's motions pass: a preset solved for a sponge in an
            # unusual pose (a corner of the board, turned ~1 rad) could bow the arm into the board.
            collision = self.sim.path_collision(traj)  # from where the arm is, the stop included
            if collision is None:
                motion = self.sim.execute(traj, tag=(PRESET_TAG, action))
        if collision is not None:
            self._unreachable_at = (action, now)
            self._count("collision")
            self._warn.warning("%s refused for the sponge where it is: %s", action, collision)
            self._halt(now, "hold")
            return
        self.plan = _Plan(action, motion, now, PRESET_TAG)
        self.mode = "executing"

    def _halt(self, now: float, kind: str) -> None:
        """Decelerate within the acceleration limits; for `stop` then lift the fork clear and hold."""
        kin = self.sim.kin
        with self.sim.lock:
            q0, v0 = self.sim.setpoint()
            traj = interp.plan_stop(q0, v0, kin.accel, kin.lower, kin.upper)
            if kind == "stop":
                height = sponge_frame(self.sim).origin[2] + SAFE_HEIGHT
                lift = self._lift_waypoint(traj.end, height)
                if lift is not None:
                    traj = interp.concat(
                        traj,
                        interp.plan(
                            traj.end, [lift], self._velocity(self.config.transition_speed), kin.accel
                        ),
                    )
            motion = self.sim.execute(traj, tag=(kind, None))
        self.plan = _Plan(None, motion, now, kind)
        self.mode = {"hold": "hold", "stop": "stopped", "watchdog": "watchdog"}[kind]

    # ---------------------------------------------------------------- API motions

    def busy(self) -> bool:
        """True while a commanded action runs (the request/reply API then refuses motions)."""
        return self.mode == "executing" and self.plan is not None and self.sim.motion is self.plan.motion

    # ---------------------------------------------------------------- output

    def progress(self) -> float:
        p = self.plan
        m = self.sim.motion
        api = isinstance(m.tag, tuple) and m.tag[0] == API_TAG and not m.done
        if not api:  # an API motion's own progress (it was 0.0 while state said "executing")
            if p is None or p.kind != PRESET_TAG or m is not p.motion:
                return 0.0
            m = p.motion
        if m.done:
            return 1.0
        d = m.trajectory.duration
        return 1.0 if d <= 0 else min(1.0, max(0.0, (self.sim.sim_time - m.start) / d))

    def state(self, now: float | None = None) -> RobotState:
        now = self.clock() if now is None else now
        js = self.sim.joint_state()
        p, q, _, _ = self.sim.hand_pose()
        sponge, _ = self.sim.sponge_pose()
        motion = self.sim.motion
        api = isinstance(motion.tag, tuple) and motion.tag[0] == API_TAG and not motion.done
        executing = self.plan.action if (self.plan is not None and self.mode == "executing") else None
        mode = self.mode
        started = self.plan.started_time if (self.plan is not None and executing) else None
        if api:
            executing, mode = "api:" + str(motion.tag[1]), "executing"
            started = now - max(
                0.0, self.sim.sim_time - motion.start
            )  # the API motion's, not the last plan's
        return RobotState(
            session=self.config.session,
            time=now,
            sim_time=self.sim.sim_time,
            joint_names=list(self.sim.joint_names),
            positions=js.positions,
            velocities=js.velocities,
            efforts=js.efforts,
            endpoint_position=p,
            endpoint_orientation=q,
            executing=executing,
            progress=self.progress(),
            started_time=started,
            last_command_id=self.last_id,
            last_command_origin=self.last_origin,
            mode=mode,
            sponge_position=sponge,
            counters=dict(self.counters),
        )
