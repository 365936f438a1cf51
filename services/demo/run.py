"""One demo run: start the fleet, record what the demo's own client hears, stop the fleet.

Nothing is printed here but progress; the verdict is reported by the CLI (`services/demo`) once
the event loop is gone (see `Outcome`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from services.demo.fleet import Fleet, free_port, last_line, router_up
from services.demo.outcome import Outcome
from services.demo.output import Output
from services.demo.recording import RECORDED, live_line, truth

if TYPE_CHECKING:
    from services.demo.settings import DemoSettings
    from shared.transport import Subscription, Transport

log = logging.getLogger("teleop.demo")


async def run(args: DemoSettings, o: Output, outcome: Outcome, log_dir: Path) -> None:
    """Start the fleet, record the run into outcome.recording, stop the fleet."""
    await DemoRun(args, o, outcome, log_dir).run()


class DemoRun:
    """The steps of one run, sharing the fleet, the endpoint and the connect-retry stop."""

    def __init__(self, args: DemoSettings, o: Output, outcome: Outcome, log_dir: Path) -> None:
        from shared.settings import NetworkSettings

        self.args, self.o, self.outcome, self.log_dir = args, o, outcome, log_dir
        port = args.port or free_port()
        self.endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
        self.session = args.session_id
        env = {"TELEOP_NET_CONNECT": self.endpoint, "TELEOP_NET_SESSION_ID": self.session}
        if args.impair:
            env["TELEOP_NET_IMPAIR"] = args.impair
        secure: dict[str, object] = {}
        self.tls_tmp: tempfile.TemporaryDirectory | None = None
        if args.secure:  # docs/protocol.md, Security: each service presents its own certificate
            from shared.tls import make_certs

            self.tls_tmp = tempfile.TemporaryDirectory(prefix="teleop-demo-certs-")
            make_certs(Path(self.tls_tmp.name), days=1)
            env["TELEOP_NET_TLS_DIR"] = env["TELEOP_ROUTER_TLS_DIR"] = self.tls_tmp.name
            # the demo's own observer reads commands, states and recognitions: the recorder's rights
            secure = {"tls_dir": Path(self.tls_tmp.name), "tls_identity": "recorder"}
        self.fleet = Fleet(log_dir, env)
        self.net = NetworkSettings(connect=[self.endpoint], session_id=self.session, **secure)
        # Ends the connect-retry thread when the router cannot come up (or the demo stops): without
        # it the demo would retry for ever, and asyncio.run would wait for that thread at exit.
        self.connect_stop = threading.Event()
        self.connected = asyncio.Event()

    async def run(self) -> None:
        watcher = None
        try:
            router = self.fleet.start("router", ["router", "--listen", self.endpoint])
            problem = await router_up(
                router,
                self.log_dir / "router.log",
                self.endpoint,
                self.args.startup_timeout,
                bool(self.args.port),
            )
            if problem is not None:
                return self.outcome.fail(*problem)
            watcher = asyncio.create_task(self._watch_router_start())
            async with contextlib.AsyncExitStack() as stack:
                t = await self._connect(stack, router)
                if t is None:
                    return
                self.connected.set()
                t.watch_peers()
                subs = self._subscribe(t)
                self._start_services()
                if not await self._services_up(t):
                    return
                await asyncio.sleep(0.5)  # let the recognizer's subscriptions propagate
                operator = self._start_operator()
                if not await self._record(subs, operator):
                    return
                self.outcome.record_ended()  # the verdict is this recording's, whatever happens next
                for sub in subs.values():
                    sub.close()
        finally:
            self.connect_stop.set()
            if watcher is not None:
                watcher.cancel()
            self.fleet.stop_all()
            if self.tls_tmp is not None:
                self.tls_tmp.cleanup()

    async def _watch_router_start(self) -> None:
        give_up = time.monotonic() + self.args.startup_timeout
        while not self.connected.is_set() and not self.connect_stop.is_set():
            if self.fleet.procs["router"].poll() is not None or time.monotonic() > give_up:
                self.connect_stop.set()
            await asyncio.sleep(0.1)

    async def _connect(self, stack: contextlib.AsyncExitStack, router: subprocess.Popen) -> Transport | None:
        """The demo's own transport, or None (the failure settled) when the router never answered."""
        from shared.transport import open_transport

        try:
            return await stack.enter_async_context(
                open_transport(self.net, "demo", stop=self.connect_stop, alive=False)
            )
        except asyncio.CancelledError:
            if not self.connect_stop.is_set():
                raise  # Ctrl-C
            rc = router.poll()
            why = (
                f"exited with {rc}"
                if rc is not None
                else f"was not reachable within {self.args.startup_timeout:.0f} s"
            )
            self.outcome.fail(f"demo: the router {why}; see {self.log_dir / 'router.log'}")
            return None

    def _subscribe(self, t: Transport) -> dict[str, Subscription]:
        from shared import keys
        from shared.schemas import ActionCommand, Heartbeat, Observation, Recognition, RobotState

        return {
            "obs": t.subscribe(keys.OBSERVATION, Observation, policy="fifo", maxsize=100_000),
            "rec": t.subscribe(keys.RECOGNITION, Recognition, policy="fifo", maxsize=100_000),
            "state": t.subscribe(keys.STATE, RobotState, policy="fifo", maxsize=200_000),
            "cmd": t.subscribe(keys.COMMAND, ActionCommand, policy="fifo", maxsize=100_000),
            "hb": t.subscribe(keys.HEARTBEAT.format(service="operator"), Heartbeat, policy="latest"),
        }

    def _start_services(self) -> None:
        args = self.args
        if args.record:  # first, so that it records the others from their start
            self.fleet.start("recorder", ["record", "--out", args.record])
            self.o.say(f"demo: recording into {args.record} (closed when the demo stops)")
        speed = [] if args.speed_ratio is None else ["--speed-ratio", str(args.speed_ratio)]
        robot_args = ["robot", *speed]  # 0 goes through, to be refused by the robot's settings
        self.fleet.start("robot", robot_args)
        rec_args = ["recognizer", "--k", str(args.k)]
        if args.checkpoint:
            rec_args += ["--checkpoint", args.checkpoint]
        self.fleet.start("recognizer", rec_args)

    async def _services_up(self, t: Transport) -> bool:
        """Wait for the robot and the recognizer to announce themselves; False (the failure
        settled) when one exits or they are not up within --startup-timeout."""
        deadline = time.monotonic() + self.args.startup_timeout
        wanted = {"robot", "recognizer"} | ({"recorder"} if self.args.record else set())
        while wanted - t.peers:
            for name in ("router", *sorted(wanted)):
                rc = self.fleet.procs[name].poll()
                if rc is not None:
                    # a service refusing its input (exit 2: a corrupt --checkpoint, say) is
                    # the demo's bad input too: exit 2, with the service's own last words
                    why = last_line(self.log_dir / (name + ".log"))
                    self.outcome.fail(
                        f"demo: the {name} exited with {rc} during start-up"
                        + (f" ({why})" if why else "")
                        + f"; see {self.log_dir / (name + '.log')}",
                        2 if rc == 2 else 1,
                    )
                    return False
            if time.monotonic() > deadline:
                self.outcome.fail(
                    f"demo: services not up after {self.args.startup_timeout:.0f} s: missing "
                    f"{sorted(wanted - t.peers)}; logs in {self.log_dir}"
                )
                return False
            await asyncio.sleep(0.1)
        return True

    def _start_operator(self) -> subprocess.Popen:
        args = self.args
        op_args = ["operator", "--wait-for", "recognizer,robot", "--linger-s", "0"]
        if args.session:
            op_args += ["--source", "session", "--input", args.session]
        else:
            op_args += ["--source", "synthetic", "--script", args.script, "--seed", str(args.seed)]
        if args.console:
            console_port = args.console_port or free_port()
            op_args += ["--console", "--console-port", str(console_port)]
        operator = self.fleet.start("operator", op_args)
        if args.console:
            self.o.say(f"operator console: http://127.0.0.1:{console_port}/")
        self.o.say(f"demo: router {self.endpoint}, session {self.session}, logs in {self.log_dir}")
        return operator

    async def _record(self, subs: dict[str, Subscription], operator: subprocess.Popen) -> bool:
        """Record until the operator's source has ended and --tail-s passed (or --max-duration);
        print the live line once a second. False (the failure settled) when a service fails."""
        args, o, rec, fleet, log_dir = self.args, self.o, self.outcome.recording, self.fleet, self.log_dir
        last: dict = dict.fromkeys(RECORDED)  # each stream's latest message, for the live line
        t_start = time.monotonic()
        next_line = t_start + 1.0
        ended_at: float | None = None  # when the operator's source ended (its script, its file)
        while True:
            for key in RECORDED:
                items = subs[key].drain()
                rec.add(key, items)
                if items:
                    last[key] = items[-1]
            now = time.monotonic()
            if now >= next_line and not o.json and not o.out_closed:
                o.out(live_line(now - t_start, last["rec"], last["state"], truth(last["obs"])))
                next_line += 1.0
            beat = subs["hb"].get_nowait()
            if operator.poll() not in (None, 0):
                self.outcome.fail(
                    f"demo: the operator failed (exit {operator.returncode}); see {log_dir / 'operator.log'}"
                )
                return False
            source_done = operator.poll() is not None or (beat is not None and beat.status == "done")
            if ended_at is None and source_done:  # sticky: the "done" heartbeat comes at 2 Hz
                ended_at = now
            if ended_at is not None and now - ended_at > args.tail_s:
                if not args.keep_console:
                    return True
                if not rec.closed:  # scored as without --keep-console: the script and its tail
                    rec.close()
                    o.say(
                        "demo: the operator's script has ended and is recorded (scored when "
                        "--max-duration ends the run); the services keep running"
                    )
            if now - t_start > args.max_duration:
                log.warning("demo stopped after --max-duration %.0f s", args.max_duration)
                rec.cut_short = ended_at is None
                return True
            for name in ("robot", "recognizer", "router"):
                if fleet.procs[name].poll() is not None:
                    self.outcome.fail(
                        f"demo: the {name} died (exit {fleet.procs[name].returncode}); see "
                        f"{log_dir / (name + '.log')}"
                    )
                    return False
            await asyncio.sleep(0.05)
