"""The executor as a plain class fed a scripted command stream (no network)."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_side.executor import Executor, ExecutorConfig
from shared.schemas import ActionCommand

T0 = 1_700_000_000.0


class Script:
    """An executor on a fast sim, its clock = T0 + sim time, and a command factory."""

    def __init__(self, sim, **cfg) -> None:
        self.sim = sim
        self.ex = Executor(sim, ExecutorConfig(session="t", **cfg), clock=lambda: T0 + sim.sim_time)
        self.next_id = 0

    def cmd(
        self,
        action: str,
        *,
        cid: int | None = None,
        age: float = 0.0,
        ttl: float = 0.5,
        epoch: int = 1,
        origin: str = "recognizer",
    ) -> ActionCommand:
        if cid is None:
            cid = self.next_id
            self.next_id += 1
        return ActionCommand(
            session="t",
            command_id=cid,
            action=action,
            issued_time=self.ex.clock() - age,
            ttl_s=ttl,
            epoch=epoch,
            origin=origin,
        )

    def send(self, action: str, **kw) -> str:
        """On the channel its origin sends on: the console's operator/control, else robot/command."""
        cmd = self.cmd(action, **kw)
        return (self.ex.on_control if cmd.origin == "operator" else self.ex.on_command)(cmd)

    def run(self, seconds: float, action: str | None = None, hz: float = 10.0, watch=None) -> None:
        """Tick for `seconds` of sim time, re-sending `action` at `hz` (level-triggered)."""
        every = max(1, round(1 / (hz * self.sim.dt)))
        for i in range(round(seconds / self.sim.dt)):
            if action is not None and i % every == 0:
                self.send(action)
            self.ex.tick()
            if watch is not None:
                watch()


@pytest.fixture
def script(sim) -> Script:
    return Script(sim)


def test_duplicates_out_of_order_and_stale_are_ignored_and_counted(script) -> None:
    assert script.send("cut", cid=5) == "applied"
    assert script.send("stab", cid=5) == "duplicate"
    assert script.send("stab", cid=3) == "out_of_order"
    assert script.send("stab", cid=6, age=0.8) == "stale"
    assert script.ex.desired == "cut" and script.ex.last_id == 5
    assert script.send("stab", cid=7, age=0.2) == "applied"
    c = script.ex.counters
    assert (c["applied"], c["duplicate"], c["out_of_order"], c["stale"]) == (2, 1, 1, 1)
    # A new recognizer run (higher epoch) restarts the ids; an older epoch is ignored.
    assert script.send("push", cid=0, epoch=2) == "applied"
    assert script.send("cut", cid=9, epoch=1) == "old_epoch"
    assert script.ex.desired == "push" and script.ex.last_id == 0
    state = script.ex.state()
    assert state.last_command_id == 0 and state.counters["old_epoch"] == 1


def test_executes_and_repeats_while_commanded(script) -> None:
    script.run(0.3, "stab")
    st = script.ex.state()
    assert (
        st.mode == "executing" and st.executing == "stab" and st.started_time == pytest.approx(T0, abs=0.05)
    )
    assert 0.0 < st.progress < 1.0
    script.run(6.0, "stab")
    assert script.ex.counters["cycles"] >= 2 and script.ex.state().executing == "stab"


def test_preemption_is_smooth_and_replans_from_the_current_state(script) -> None:
    sim = script.sim
    vmax = sim.kin.velocity
    worst_cmd = worst_meas = 0.0
    prev_cmd, prev_meas = sim.setpoint()[0], sim.joint_state().positions

    def watch() -> None:
        nonlocal worst_cmd, worst_meas, prev_cmd, prev_meas
        q, m = sim.setpoint()[0], sim.joint_state().positions
        worst_cmd = max(worst_cmd, float(np.max(np.abs(q - prev_cmd) / vmax)))
        worst_meas = max(worst_meas, float(np.max(np.abs(m - prev_meas) / vmax)))
        prev_cmd, prev_meas = q, m

    script.run(1.5, "cut", watch=watch)
    moving = np.linalg.norm(sim.setpoint()[1])
    assert moving > 0.05  # preempt while the arm moves
    script.run(0.05, "push", watch=watch)
    assert script.ex.state().executing == "push" and script.ex.counters["preempted"] == 1
    script.run(2.0, "flip", watch=watch)
    script.run(1.0, "stab", watch=watch)
    dt = sim.dt
    assert worst_cmd <= dt * 1.001  # no joint's setpoint moves faster than its limit, ever
    assert worst_meas <= dt * 1.5
    assert script.ex.counters["preempted"] == 3


def test_preempting_a_fast_plunge_stays_in_limits_and_above_the_table(script) -> None:
    """Stab's plunge runs at twice the transition speed: a replan from it used to start from a
    velocity the new path may not have, stretch one quintic 80 times and drive the arm into a
    joint limit with the fork below the table top. It now decelerates first."""
    sim, kin = script.sim, script.sim.kin
    for _ in range(round(8.0 / sim.dt)):
        script.run(sim.dt, "stab", hz=240)
        if np.max(np.abs(sim.setpoint()[1]) / kin.velocity) > 0.45:
            break
    else:
        pytest.fail("stab never moved at 0.45 of the velocity limit")
    script.send("cut")
    lowest, worst = np.inf, 0.0

    def watch() -> None:
        nonlocal lowest, worst
        q = sim.setpoint()[0]
        worst = max(worst, float(np.max(np.maximum(q - kin.upper, kin.lower - q))))
        lowest = min(lowest, float(sim.tip_position()[2]))

    script.run(4.0, "cut", watch=watch)
    assert script.ex.state().executing == "cut"
    assert worst <= 1e-6  # the setpoint never leaves the joint limits
    assert lowest > sim.scene.table_top_z and not sim.arm_in_contact()
    assert script.ex.plan.motion.trajectory.duration < 20.0


@pytest.mark.parametrize("second", ["stab", "cut", "push"])
def test_preempting_a_flip_on_its_way_down_keeps_the_fork_off_the_board(script, second) -> None:
    """At 4.5 s the flip's fork is diving to the sponge's edge: a quintic to the lift point from
    that motion carried it on below the flip's own path, into the board (172 N). It now stops
    first and lifts from rest."""
    import pybullet as pb

    sim = script.sim
    script.run(4.5, "flip")
    assert sim.setpoint()[1].any() and script.ex.state().executing == "flip"
    force = 0.0

    def watch() -> None:
        nonlocal force
        cps = pb.getContactPoints(sim.robot, sim.board, physicsClientId=sim.client)
        force = max([force] + [c[9] for c in cps])

    script.run(2.0, second, watch=watch)
    assert script.ex.state().executing == second
    assert force == 0.0


def test_hold_decelerates_and_holds_in_place(script) -> None:
    script.run(1.2, "cut")
    script.run(1.0, "hold")
    st = script.ex.state()
    assert st.mode == "hold" and st.executing is None
    assert np.max(np.abs(st.velocities)) < 0.02
    q = st.positions.copy()
    script.run(1.0, "hold")
    assert np.max(np.abs(script.ex.state().positions - q)) < 1e-3


def test_stop_lifts_the_fork_clear_and_holds(script) -> None:
    script.run(1.6, "stab")
    script.run(3.0, "stop")
    st = script.ex.state()
    assert st.mode == "stopped" and np.max(np.abs(st.velocities)) < 0.02
    top = script.sim.sponge_pose()[0][2] + script.sim.scene.sponge_size[2] / 2
    assert script.sim.tip_position()[2] > top + 0.05


def test_operator_stop_latches_until_resume(script) -> None:
    script.run(0.5, "cut")
    assert script.ex.on_control(script.cmd("stop", cid=0, epoch=7, origin="operator")) == "control"
    script.run(2.0, "cut")  # the recognizer still asks for cut
    assert script.ex.state().mode == "stopped"
    script.ex.on_control(script.cmd("resume", cid=1, epoch=7, origin="operator"))
    script.run(0.3, "cut")
    assert script.ex.state().executing == "cut"


def test_only_the_operator_releases_its_stop(script) -> None:
    script.run(0.5, "cut")
    script.ex.on_control(script.cmd("stop", cid=0, epoch=7, origin="operator"))
    assert script.send("resume") == "applied"  # a recognizer's resume is not the operator's
    script.run(1.0, "cut")
    assert script.ex.operator_stopped and script.ex.state().mode == "stopped"


def test_a_late_operator_stop_is_still_obeyed(script) -> None:
    script.run(0.5, "cut")
    late = script.cmd("stop", cid=0, epoch=7, origin="operator", age=5.0, ttl=2.0)  # e.g. clock skew
    assert script.ex.on_control(late) == "control"
    script.run(1.5, "cut")
    assert script.ex.state().mode == "stopped"
    # ... while a late resume is stale like any other command
    late_resume = script.cmd("resume", cid=1, epoch=7, origin="operator", age=5.0, ttl=2.0)
    assert script.ex.on_control(late_resume) == "stale" and script.ex.operator_stopped


def test_an_api_motion_during_the_operator_stop_is_halted(script) -> None:
    from services.robot_side.intera.limb import Limb

    script.run(0.5, "stab")
    script.ex.on_control(script.cmd("stop", cid=0, epoch=7, origin="operator"))
    script.run(2.5)
    q_stopped = script.ex.state().positions.copy()
    limb = Limb(script.sim)
    far = {n: float(q) + 0.4 for n, q in zip(limb.joint_names(), q_stopped, strict=True)}
    limb.set_joint_positions(far)  # bypassing the service's refusal
    script.run(1.0)
    st = script.ex.state()
    assert st.mode == "stopped" and np.max(np.abs(st.velocities)) < 0.02
    assert np.max(np.abs(st.positions - q_stopped)) < 0.1  # halted within its deceleration


def test_watchdog_when_commands_stop_then_resume(script) -> None:
    script.run(1.0, "push")
    script.run(0.9)  # silence shorter than watchdog_s: keeps going
    assert script.ex.state().mode == "executing"
    script.run(0.4)
    st = script.ex.state()
    assert st.mode == "watchdog" and st.executing is None and st.counters["watchdog"] == 1
    script.run(1.0)
    assert np.max(np.abs(script.ex.state().velocities)) < 0.02  # decelerated and holding
    script.run(0.3, "push")  # commands return
    st = script.ex.state()
    assert st.mode == "executing" and st.executing == "push"


def test_watchdog_on_lost_liveliness_or_heartbeat(sim) -> None:
    s = Script(sim, heartbeat_timeout_s=1.0)
    s.ex.on_peer(True)
    s.ex.on_heartbeat()
    s.run(0.5, "cut")
    s.ex.on_peer(False)  # the recognizer's token is gone (and its commands with it)
    s.run(0.9)
    assert s.ex.state().mode == "executing"  # not yet longer than watchdog_s
    s.run(0.2)
    assert s.ex.state().mode == "watchdog" and s.ex.lost(s.ex.clock()) == "liveliness lost"
    s.ex.on_peer(True)
    s.run(0.2, "cut")
    assert s.ex.state().mode == "executing"
    # Commands flowing count as signs of life; heartbeats silent *and* no commands trip it.
    s.run(1.5, "cut")
    assert s.ex.state().mode == "executing"
    s.run(1.05)
    assert s.ex.state().mode == "watchdog" and s.ex.lost(s.ex.clock()) == "heartbeats lost"


def test_nothing_moves_before_the_first_command(script) -> None:
    q = script.sim.setpoint()[0]
    script.run(3.0)
    st = script.ex.state()
    assert st.mode == "idle" and st.counters["watchdog"] == 0
    assert np.allclose(script.sim.setpoint()[0], q)


def test_the_api_refuses_motions_while_the_operator_stop_holds(sim) -> None:
    import asyncio

    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from shared.schemas import Request

    rt = RobotRuntime(RobotSettings(realtime=False), "t", clock=lambda: T0 + sim.sim_time, sim=sim)
    api = RobotApi(rt)
    stop = ActionCommand(
        session="t", command_id=0, action="stop", issued_time=rt.executor.clock(), origin="operator"
    )
    rt.executor.on_control(stop)
    rt.executor.tick()
    names = rt.limb.joint_names()
    req = Request(session="t", method="set_joint_positions", args={"positions": dict.fromkeys(names, 0.1)})
    reply = asyncio.run(api.handle(req))
    assert not reply.ok and "operator stop" in reply.error and api.refused == 1
    assert asyncio.run(api.handle(Request(session="t", method="joint_names"))).ok  # getters still answer


def test_an_api_stop_during_a_commanded_action_stops_and_latches() -> None:
    """stop_trajectory over the API while the recognizer commands cut: the executor restarted
    cut on its next tick and the reply was a failure with an empty errorId. It now latches like
    the console's STOP, and the arm stays at rest while commands keep coming."""
    import asyncio
    import functools
    import threading
    import time

    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from services.robot_side.sim import SawyerSim
    from shared.schemas import Request

    sim = SawyerSim(realtime=True)
    rt = RobotRuntime(
        RobotSettings(realtime=True, camera_hz=0), "t", clock=lambda: T0 + sim.sim_time, sim=sim
    )
    api = RobotApi(rt)
    loop = threading.Thread(target=rt.run, daemon=True)
    loop.start()
    feeding = threading.Event()
    feeding.set()

    def feed() -> None:
        i = 0
        while feeding.is_set():
            c = ActionCommand(
                session="t", command_id=i, action="cut", issued_time=rt.executor.clock(), epoch=1
            )
            rt.post(functools.partial(rt.executor.on_command, c))
            i += 1
            time.sleep(0.1)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        deadline = time.monotonic() + 10
        while not rt.executor.busy() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rt.executor.busy()
        reply = asyncio.run(api.handle(Request(session="t", method="stop_trajectory")))
        assert reply.ok and reply.result["result"] is True and "latched" in reply.result["message"]
        time.sleep(0.5)
        assert rt.executor.mode == "stopped" and float(np.max(np.abs(sim.joint_state().velocities))) < 1e-3
    finally:
        feeding.clear()
        feeder.join(2)
        rt.stop()
        loop.join(3)
        rt.close()


def test_the_sim_loop_survives_a_failing_publish_but_not_a_failing_tick(sim) -> None:
    from services.robot_side.service import RobotRuntime
    from services.robot_side.settings import RobotSettings

    def broken_publish(_state) -> None:
        raise ConnectionError("link down")

    rt = RobotRuntime(RobotSettings(realtime=False, camera_hz=0), "t", publish_state=broken_publish, sim=sim)
    rt.run(duration_s=0.5)  # returns: the lost states are counted, the arm keeps being driven
    assert rt.publish_errors > 0 and rt.states_published == rt.publish_errors

    def broken_tick(*_a, **_k) -> None:
        raise RuntimeError("controller fault")

    rt.executor.tick = broken_tick  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="controller fault"):
        rt.run(duration_s=0.5)


def test_an_operator_stop_is_obeyed_whatever_its_epoch(script) -> None:
    """Two consoles (or one restarted after a clock step back): the robot kept the newest epoch
    and dropped the older console's STOP as 'old_epoch'."""
    ex = script.ex
    assert script.send("resume", origin="operator", epoch=2000, cid=0) == "control"
    assert script.send("stop", origin="operator", epoch=1000, cid=0) == "control"
    assert ex.operator_stopped
    assert script.send("resume", origin="operator", epoch=2000, cid=1) == "control"
    assert not ex.operator_stopped
    # an old-epoch resume is still ignored: only a stop gets through
    script.send("stop", origin="operator", epoch=2000, cid=2)
    assert script.send("resume", origin="operator", epoch=1000, cid=5) == "old_epoch" and ex.operator_stopped


def test_a_recognizer_restarted_with_a_lower_epoch_is_followed_once_the_old_is_lost(script) -> None:
    """A new recognizer run whose clock is behind counted as 'old_epoch' for ever: the watchdog
    never released. A lower epoch is still refused while the run we follow is alive."""
    ex = script.ex
    script.run(0.3, None)
    assert script.send("cut", epoch=5000, cid=0) == "applied"
    assert script.send("stab", epoch=4000, cid=0) == "old_epoch"  # the old run is alive: refused
    script.run(2.0, None)  # silence: the watchdog trips
    assert ex.tripped and ex.mode == "watchdog"
    assert script.send("stab", epoch=4000, cid=0) == "applied"
    assert not ex.tripped and ex.desired == "stab"


def test_resume_while_the_watchdog_holds_says_watchdog(script) -> None:
    ex = script.ex
    script.send("cut")
    script.run(2.0, None)
    assert ex.tripped
    script.send("stop", origin="operator", cid=0)
    script.run(0.2, None)
    script.send("resume", origin="operator", cid=1)
    assert ex.state().mode == "watchdog"  # it said "hold" while the watchdog still held


def test_an_api_motion_reports_its_progress(sim) -> None:
    from services.robot_side.intera import Limb

    ex = Script(sim).ex
    limb = Limb(sim)
    limb.set_joint_position_speed(0.3)
    limb.set_joint_positions({"right_j0": 0.8})
    sim.step(240)
    st = ex.state()
    assert st.executing.startswith("api:") and 0.0 < st.progress < 1.0


def test_the_acknowledged_id_and_origin_belong_to_one_command() -> None:
    """After an operator stop the state paired the recognizer's last id (7) with origin operator."""
    import time

    from services.robot_side.sim import SawyerSim

    sim = SawyerSim(realtime=False)
    now = time.time()
    ex = Executor(sim, ExecutorConfig(), clock=lambda: now)
    ex.on_command(ActionCommand(session="s", command_id=7, action="hold", issued_time=now, epoch=1))
    assert (ex.state(now).last_command_id, ex.state(now).last_command_origin) == (7, "recognizer")
    ex.on_control(
        ActionCommand(session="s", command_id=2, action="stop", issued_time=now, epoch=5, origin="operator")
    )
    assert (ex.state(now).last_command_id, ex.state(now).last_command_origin) == (2, "operator")
    ex.on_command(ActionCommand(session="s", command_id=8, action="hold", issued_time=now, epoch=1))
    assert (ex.state(now).last_command_id, ex.state(now).last_command_origin) == (8, "recognizer")


# Command rules the console and the network exercise: repeated and overtaken operator stops,
# adjacent reordering, preset repeats, liveliness against flowing commands, the watchdog.


def test_a_repeated_operator_stop_keeps_the_latch(script) -> None:
    script.run(0.5, "cut")
    assert script.send("stop", origin="operator", epoch=7, cid=0) == "control"
    assert script.send("stop", origin="operator", epoch=7, cid=1) == "control"  # console pressed twice
    script.run(1.0, "cut")
    assert script.ex.operator_stopped and script.ex.state().mode == "stopped"
    assert script.send("stop", origin="operator", epoch=7, cid=1) == "control"  # a network duplicate
    script.run(0.5, "cut")
    assert script.ex.operator_stopped and script.ex.state().mode == "stopped"


def test_a_resume_sent_before_the_stop_cannot_release_it(script) -> None:
    script.run(0.5, "cut")
    script.send("stop", origin="operator", epoch=7, cid=5)
    assert script.send("resume", origin="operator", epoch=7, cid=4) == "out_of_order"  # overtaken
    assert script.ex.operator_stopped


def test_a_late_older_stop_does_not_reopen_older_resumes(script) -> None:
    script.send("stop", origin="operator", epoch=7, cid=5)
    script.send("stop", origin="operator", epoch=7, cid=3)  # delayed copy of an older stop
    assert script.send("resume", origin="operator", epoch=7, cid=4) == "out_of_order"
    assert script.ex.operator_stopped


def test_a_command_one_id_behind_is_out_of_order(script) -> None:
    assert script.send("cut", cid=5) == "applied"
    assert script.send("stab", cid=4) == "out_of_order"
    assert script.ex.desired == "cut" and script.ex.last_id == 5


def test_the_preset_really_restarts_at_each_cycle(script) -> None:
    ex = script.ex
    motions = set()
    script.run(8.0, "stab", watch=lambda: motions.add(id(ex.plan.motion)) if ex.plan else None)
    assert ex.counters["cycles"] >= 2
    assert len(motions) >= 3 and not script.sim.motion.done


def test_commands_flowing_count_as_life_after_a_lost_token(sim) -> None:
    s = Script(sim)
    s.ex.on_peer(True)
    s.run(0.5, "cut")
    s.ex.on_peer(False)  # a liveliness glitch, but commands keep arriving
    s.run(2.0, "cut")
    assert s.ex.state().mode == "executing" and s.ex.counters["watchdog"] == 0


def test_an_old_consoles_resume_cannot_release_the_stop_while_the_watchdog_holds(script) -> None:
    script.send("cut")
    script.send("stop", origin="operator", epoch=2000, cid=0)
    script.run(2.0, None)  # recognizer silent: the watchdog trips
    assert script.ex.tripped
    assert script.send("resume", origin="operator", epoch=1000, cid=9) == "old_epoch"
    assert script.ex.operator_stopped


def test_heartbeats_before_the_first_command_do_not_trip_the_watchdog(script) -> None:
    script.ex.on_heartbeat()
    script.ex.on_peer(False)
    script.run(3.0)
    assert script.ex.counters["watchdog"] == 0 and script.ex.state().mode == "idle"


def test_hold_as_the_first_command_reports_hold(script) -> None:
    script.run(0.3, "hold")
    assert script.ex.state().mode == "hold"


def test_an_action_on_a_sponge_off_the_board_is_counted_and_logged(script, caplog) -> None:
    """Over a long soak the sponge walked over the board's edge and push and flip swung through
    empty air for minutes with no counter and no log line."""
    import logging

    sc = script.sim.scene
    beside = sc.board_center[1] + sc.board_size[1] / 2 + 0.05  # beside the board, on the table
    script.run(0.5, "stab")
    assert script.ex.counters["off_board"] == 0  # on the board: nothing said
    script.sim.reset_sponge([sc.board_center[0], beside, sc.table_top_z + sc.sponge_size[2] / 2])
    script.sim.run_for(0.5)
    assert not script.sim.sponge_on_board()
    with caplog.at_level(logging.WARNING):
        script.run(0.5, "push")
    assert script.ex.counters["off_board"] >= 1
    assert any("off the cutting board" in r.getMessage() for r in caplog.records)


def test_a_preset_whose_path_dips_into_the_board_is_refused_before_it_moves(script, caplog) -> None:
    """The executor ran presets without the kinematic check the API's motions pass: at this pose
    (the board's near corner, turned 1 rad) the flip's IK changes branch under the sponge and
    the planned path goes 5 mm into the board."""
    import logging

    home = np.array(script.sim.scene.sponge_home)
    script.sim.reset_sponge(home + [0.08, -0.17, 0.0], yaw=-1.0)
    script.sim.run_for(0.2)
    q0 = script.sim.setpoint()[0].copy()
    with caplog.at_level(logging.WARNING):
        script.run(1.5, "flip")
    assert script.ex.counters["collision"] >= 1
    assert script.ex.state().mode == "hold" and script.ex.state().executing is None
    assert np.allclose(script.sim.setpoint()[0], q0, atol=1e-6)  # nothing moved
    assert any("into the table or board" in r.getMessage() for r in caplog.records)
    # the same sponge pose still takes a stab: the refusal is the flip's, not the robot's
    script.run(1.0, "stab")
    assert script.ex.state().executing == "stab"


# ------------------------------------------------------------------ origins: a closed set, one channel each


def test_an_origin_outside_the_wire_contract_is_refused_by_the_decoder() -> None:
    """10^4 fresh origins on the wire: every one a CodecError, none an ActionCommand."""
    import msgpack
    from pydantic import ValidationError

    from shared.codec import CodecError, decode, encode

    with pytest.raises(ValidationError, match="origin"):
        ActionCommand(session="t", command_id=0, action="stab", issued_time=T0, origin="attacker")
    body = msgpack.unpackb(encode(ActionCommand(session="t", command_id=0, action="stab", issued_time=T0)))
    assert decode(msgpack.packb(body), ActionCommand).origin == "recognizer"
    refused = 0
    for i in range(10_000):
        body["origin"] = f"fresh-{i}"
        with pytest.raises(CodecError, match="origin"):
            decode(msgpack.packb(body), ActionCommand)
        refused += 1
    assert refused == 10_000


def test_ten_thousand_fresh_origins_keep_the_track_table_bounded_and_never_move_the_arm(script) -> None:
    """A caller that skips validation (model_copy does not validate) still cannot grow the
    per-origin table or move the arm with an origin outside the closed set: the executor kept one
    track per origin it ever saw, and followed each fresh one as a new run."""
    ex, sim = script.ex, script.sim
    q0, set0 = sim.joint_state().positions.copy(), sim.setpoint()[0].copy()
    base = script.cmd("stab", cid=0, epoch=1)
    for i in range(10_000):
        forged = base.model_copy(update={"origin": f"fresh-{i}", "issued_time": ex.clock()})
        handler = ex.on_control if i % 2 else ex.on_command
        assert handler(forged) == "bad_origin"
        if i % 100 == 0:
            ex.tick()
    assert len(ex._tracks) == 3 and set(ex._tracks) == {"recognizer", "operator", "client"}
    assert ex.counters["bad_origin"] == 10_000 and ex.counters["applied"] == 0
    script.run(1.0)
    st = ex.state()
    assert st.mode == "idle" and st.executing is None and not ex.armed and ex.desired is None
    assert np.array_equal(sim.setpoint()[0], set0)  # never commanded anywhere
    assert np.abs(sim.joint_state().positions - q0).max() < 1e-3  # (the physics settles by ~2 urad)
    # the contract's origins are still followed afterwards
    assert script.send("stab") == "applied"


def test_each_channel_takes_only_its_own_origins(script) -> None:
    """An "operator" resume on robot/command (the recognizer's key) cannot release the console's
    latched stop, and a "recognizer" command on operator/control cannot move the recognizer's run."""
    ex = script.ex
    script.run(0.5, "cut")
    assert ex.on_control(script.cmd("stop", cid=0, epoch=7, origin="operator")) == "control"
    sneaky = script.cmd("resume", cid=1, epoch=8, origin="operator")
    assert ex.on_command(sneaky) == "bad_origin" and ex.operator_stopped
    script.run(1.0, "cut")
    assert ex.state().mode == "stopped"
    # a recognizer-origin command on the console's key: its epoch would have locked the real run out
    hijack = script.cmd("stab", cid=0, epoch=10**12, origin="recognizer")
    assert ex.on_control(hijack) == "bad_origin" and ex._tracks["recognizer"].epoch == 1
    assert ex.on_control(script.cmd("resume", cid=2, epoch=7, origin="operator")) == "control"
    script.run(0.3, "cut")
    assert ex.state().executing == "cut" and ex.counters["bad_origin"] == 2
