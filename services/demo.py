"""`teleop demo` (= `make demo`): the whole system on loopback, driven by a scripted operator.

    teleop demo                               # synthetic operator: idle, stab, cut, push, flip
    teleop demo --session runs/data/test/script_0000.npz --json
    teleop demo --impair 'robot/command=latency:150ms,jitter:30ms,loss:0.05'
    teleop demo --no-console                  # without the operator console web page
    teleop demo --keep-console                # keep serving the console after the run
    teleop demo --secure                      # mutual TLS + the router's ACL, certificates in a temporary folder

Starts the embedded router and the robot, recognizer and operator services as separate
processes (their logs go to --log-dir), prints one live line a second, and at the end a table
of each scripted segment with the expected action, the executed action and the delay from its
onset, plus a timeline figure like the paper's. Exit code 0 only when every action segment was
executed as the right action and nothing was executed during idle stretches.

A new run removes the previous run's summary.json, timeline and service logs from --log-dir.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from services.cli import DIE_WITH_PARENT_ENV
from shared.files import atomic_write_text
from shared.logs import silence_stream

if TYPE_CHECKING:
    from services.demo_report import ObservationSample, RecognitionSample, Report, StateSample

log = logging.getLogger("teleop.demo")

EXIT_CODES = """\
exit codes:
  0    every action segment executed as the right action, nothing executed during idle stretches
  1    the run failed: a wrong or missing action, a command during an idle stretch, a run
       cut short by --max-duration, a service that died or did not come up
  2    bad input, refused before any service starts: --session, --script, --impair or
       --checkpoint unusable, a --log-dir that cannot be created or written to, a --port or
       --console-port already in use (or a --port the router then finds taken), or a service
       refusing its input at start-up (a corrupt --checkpoint: its reason is quoted)
  130  interrupted (Ctrl-C, SIGTERM) before the run ended: services stopped, no score. Once the
       run has ended it is scored and reported; a Ctrl-C then only skips the timeline figure.
"""

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Fleet:
    """The service processes of one run, started with `python -m services.cli`, logs to files."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = log_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: list = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        out = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - closed in stop_all
        self._files.append(out)
        env = {
            **os.environ,
            **self.env,
            "TELEOP_LOG_NAME": name,
            "PYTHONUNBUFFERED": "1",
            # the child asks the kernel for SIGTERM when the demo dies, even by SIGKILL (which no
            # `finally` survives: the services were orphaned): services/cli.py, die_with_parent
            DIE_WITH_PARENT_ENV: str(os.getpid()),
        }
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", *args],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )
        self.procs[name] = proc
        log.info("started %s (pid %d): teleop %s", name, proc.pid, " ".join(args))
        return proc

    def stop(self, name: str, timeout: float = 5.0) -> int | None:
        proc = self.procs.get(name)
        if proc is None:
            return None
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", name, timeout)
                proc.kill()
                proc.wait()
        return proc.returncode

    def stop_all(self) -> None:
        # A second Ctrl-C while stopping must not leave the remaining children running.
        ignored = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                ignored[sig] = signal.signal(sig, signal.SIG_IGN)
            except ValueError:  # not the main thread: nothing to guard
                pass
        try:
            for name in reversed(list(self.procs)):
                self.stop(name)
            for f in self._files:
                f.close()
        finally:
            for sig, handler in ignored.items():
                signal.signal(sig, handler)


def _session_id(text: str) -> str:
    from shared import keys

    try:
        return keys.check_session(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _port_number(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number, 0 to 65535, got {value}")
    return value


def _absolute(path: str | None) -> str | None:
    """A path flag as the user meant it: relative to the demo's working directory, since the
    services run with the repository root as theirs."""
    return None if path is None else str(Path(path).expanduser().resolve())


def _check_inputs(args: argparse.Namespace) -> str | None:
    """What is wrong with --session / --script / --impair / --checkpoint, or None: checked before
    any process starts (a bad one used to surface as a service dying after the router was up)."""
    from services.operator_side.settings import OperatorSettings
    from services.operator_side.sources import open_source, parse_script
    from shared.impairment import parse_spec

    def session() -> None:
        open_source(OperatorSettings(source="session", input=args.session), False).close()

    checks: list[tuple[str, Callable[[], object]]] = [
        ("--session", session) if args.session else ("--script", lambda: parse_script(args.script))
    ]
    if args.impair:
        checks.append(("--impair", lambda: parse_spec(args.impair)))
    for flag, check in checks:
        try:
            check()
        except ValueError as exc:  # SourceError, SessionFileError, ImpairmentSpecError
            return f"{flag}: {exc}"
    if args.checkpoint and not Path(args.checkpoint).is_file():
        return f"--checkpoint: {args.checkpoint} is not a file"
    return None


class _Output:
    """The demo's stdout and stderr, looked up at each write (a test's capture replaces them).

    A reader that goes away (`teleop demo | head -c 10`) made the next live line raise
    BrokenPipeError: a traceback, exit 1 and no score. Now that stream is silenced and the run
    goes on to be scored (summary.json is written all the same)."""

    def __init__(self, json_mode: bool) -> None:
        self.json = json_mode
        self.closed: set[str] = set()

    def out(self, text: str = "") -> None:
        self._write("stdout", text)

    def err(self, text: str) -> None:
        self._write("stderr", text)

    def say(self, text: str) -> None:
        """A progress line: stdout, or stderr with --json (stdout then carries the summary only)."""
        self._write("stderr" if self.json else "stdout", text)

    @property
    def out_closed(self) -> bool:
        return "stdout" in self.closed

    def _write(self, name: str, text: str) -> None:
        if name in self.closed:
            return
        stream = getattr(sys, name)
        try:
            print(text, file=stream, flush=True)
        except BrokenPipeError:
            self.closed.add(name)
            silence_stream(stream)


def _fail(o: _Output, message: str, rc: int = 1) -> int:
    """Report a run that produced no score: the message on stderr and, with --json, a summary
    with ok false and the error, so stdout is one JSON object whatever happened."""
    o.err(message)
    if o.json:
        o.out(json.dumps({"segments": [], "false_commands": 0, "ok": False, "error": message}))
    return rc


def _port_problem(flag: str, port: int) -> str | None:
    """Why `port` cannot be listened on at 127.0.0.1 (taken, privileged), or None: checked before
    anything starts. A taken --port had the services join whoever listened there, and a taken
    --console-port printed the URL of someone else's server; both failed ~10 s later."""
    with socket.socket() as s:
        # as the router and the console bind: a port in TIME_WAIT is free, one listened on is not
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            return f"{flag} {port}: cannot listen on 127.0.0.1:{port} ({exc.strerror or exc})"
    return None


def _check_ports(args: argparse.Namespace) -> str | None:
    if args.port and args.console and args.port == args.console_port:
        return f"--port and --console-port are both {args.port}"
    flags = [("--port", args.port), ("--console-port", args.console_port if args.console else 0)]
    for flag, port in flags:
        problem = _port_problem(flag, port) if port else None  # 0: a free one, picked later
        if problem is not None:
            return problem
    return None


#: What the demo writes into --log-dir; a run removes the previous run's (see _prepare_outputs).
SERVICE_LOGS = ("router.log", "robot.log", "recognizer.log", "operator.log")


def _prepare_outputs(args: argparse.Namespace) -> tuple[Path, Path] | str:
    """The log folder (created) and the timeline path, or what is wrong with them (exit 2).

    The previous run's summary.json, timeline and service logs are removed here: a run
    interrupted (or failing) before writing its own left them beside its logs, as if they were
    its results. A folder that cannot be created or written to was a traceback."""
    log_dir = Path(args.log_dir).expanduser()
    timeline = Path(args.timeline).expanduser() if args.timeline else log_dir / "timeline.png"
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return f"--log-dir {log_dir}: exists and is not a folder"
    except OSError as exc:
        return f"--log-dir {log_dir}: cannot create it ({exc.strerror or exc})"
    try:
        with tempfile.TemporaryFile(dir=log_dir):
            pass
    except OSError as exc:
        return f"--log-dir {log_dir}: cannot write into it ({exc.strerror or exc})"
    for stale in (log_dir / "summary.json", timeline, *(log_dir / name for name in SERVICE_LOGS)):
        if stale.is_dir():
            return f"{stale} is a folder; the demo writes a file there"
        try:
            stale.unlink(missing_ok=True)
        except NotADirectoryError:  # --timeline under a file: reported when the figure is drawn
            pass
        except OSError as exc:
            return f"cannot remove the previous run's {stale} ({exc.strerror or exc})"
    return log_dir, timeline


def run_json(args: list[str], timeout: float = 900.0) -> tuple[dict | None, subprocess.CompletedProcess]:
    """`teleop demo --json ARGS` in a child process: its summary (None if it printed none) and the run.

    On `timeout` the demo gets SIGTERM first, so it stops its router and services (a SIGKILL, as
    `subprocess.run` sends, left the whole fleet running), then TimeoutExpired is raised."""
    cmd = [sys.executable, "-m", "services.cli", "-q", "demo", "--json", *args]
    with subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.communicate(timeout=20.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
            raise
    out = subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)
    lines = out.stdout.strip().splitlines()
    try:
        return json.loads(lines[-1]), out
    except (IndexError, json.JSONDecodeError):
        return None, out


def _truth(obs) -> str:
    """The scripted action of the operator's latest frame, for the live line."""
    from shared.schemas import ACTION_CLASSES

    if obs is None or obs.truth is None:
        return "-"
    return ACTION_CLASSES[obs.truth] if obs.truth >= 0 else "idle"


def _live_line(elapsed: float, rec, state, truth: str) -> str:
    from services.operator_side.service import fsm_text, recognition_text

    r, fsm = recognition_text(rec), fsm_text(rec)
    robot = "-" if state is None else f"{state.mode}{' ' + state.executing if state.executing else ''}"
    lat = f"{(rec.time - rec.frame_time) * 1e3:5.1f} ms" if rec is not None else "-"
    return f"t={elapsed:5.1f}s operator={truth:5s} | {r} | fsm {fsm} | robot {robot} | capture->recognition {lat}"


#: The demo's subscriptions whose messages are recorded, by their key in `_run`'s `subs`.
RECORDED = ("obs", "rec", "state", "cmd")


@dataclass
class Recording:
    """What the demo's own client received during a run, scored once the fleet has stopped.

    Only what scoring, the timeline figure and the summary read is kept, as small samples built
    on receipt (services/demo_report.py: StateSample...); commands are only counted. Keeping every
    decoded message grew the demo by ~19 MB a minute (a RobotState is ~4.3 kB decoded, at the
    robot's state rate). `close()` ends the recording while messages keep coming (--keep-console
    after the script's end): they are counted, no longer kept."""

    observations: list[ObservationSample] = field(default_factory=list)
    recognitions: list[RecognitionSample] = field(default_factory=list)
    states: list[StateSample] = field(default_factory=list)
    seen: dict[str, int] = field(default_factory=lambda: dict.fromkeys(RECORDED, 0))
    cut_short: bool = False  # --max-duration ended the run before the operator's source did
    closed: bool = False

    def add(self, key: str, messages: list) -> None:
        """Record the messages just drained from the `key` subscription (see RECORDED)."""
        from services.demo_report import observation_sample, recognition_sample, state_sample

        self.seen[key] += len(messages)
        if self.closed or key == "cmd":
            return
        if key == "obs":
            self.observations.extend(map(observation_sample, messages))
        elif key == "rec":
            self.recognitions.extend(map(recognition_sample, messages))
        elif key == "state":
            self.states.extend(map(state_sample, messages))
        else:
            raise KeyError(key)

    def close(self) -> None:
        self.closed = True


class _LateSignals:
    """SIGINT and SIGTERM once the run's outcome is settled (see _Outcome).

    They no longer cancel anything: while `abortable()` runs (the timeline figure, a by-product)
    one raises KeyboardInterrupt to skip it; elsewhere (stopping the fleet, scoring, printing,
    summary.json: all short) it is ignored, so the verdict is printed once and stands."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self._original = {sig: signal.getsignal(sig) for sig in self.SIGNALS}
        self._abortable = False
        self._active = False
        self.received = 0

    def take_over(self) -> None:
        if self._active or threading.current_thread() is not threading.main_thread():
            return
        # inside the event loop the demo's SIGTERM handler cancels the run; the loop's own
        # removal (at its close) would reset SIGTERM to the default, a silent death
        with contextlib.suppress(RuntimeError):  # no running loop
            asyncio.get_running_loop().remove_signal_handler(signal.SIGTERM)
        for sig, original in self._original.items():
            if original is not signal.SIG_IGN:  # `nohup`, a background job: left ignored
                signal.signal(sig, self._handle)
        self._active = True

    def restore(self) -> None:
        if not self._active:
            return
        for sig, original in self._original.items():
            if original is not None:
                signal.signal(sig, original)
        self._active = False

    def _handle(self, signum: int, frame: object) -> None:
        self.received += 1
        if self._abortable:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def abortable(self) -> Iterator[None]:
        self._abortable = True
        try:
            yield
        finally:
            self._abortable = False


class _Outcome:
    """How a run ended, settled once inside the event loop and acted on after asyncio.run.

    Scoring, plotting and printing used to happen in the task that asyncio.run's Ctrl-C handling
    cancels: a Ctrl-C during that last step discarded the task's result after the summary was
    printed, and a second verdict ("interrupted", exit 130) followed it; a SIGTERM then was
    ignored. Now the task only records. The first outcome settled here, a failure or the end of
    the recording, is the one reported, and from then on signals are _LateSignals'."""

    def __init__(self) -> None:
        self.recording = Recording()
        self.failure: tuple[str, int] | None = None
        self.recorded = False
        self.signals = _LateSignals()

    @property
    def settled(self) -> bool:
        return self.recorded or self.failure is not None

    def fail(self, message: str, rc: int = 1) -> None:
        if not self.settled:
            self.failure = (message, rc)
        self.signals.take_over()

    def record_ended(self) -> None:
        if not self.settled:
            self.recorded = True
        self.signals.take_over()


def _last_line(path: Path) -> str:
    """A service's last error line from its log ('' if none), to quote in the demo's error."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    errors = [ln.split("] ", 1)[-1].strip() for ln in lines if re.match(r"\S+ E \[", ln)]
    return errors[-1][:200] if errors else ""


async def _router_up(
    proc: subprocess.Popen, log_file: Path, endpoint: str, timeout: float, port_given: bool
) -> tuple[str, int] | None:
    """Wait for the router child's 'router ready on' line (or its exit): None, or (why not, exit
    code). Connecting at once reached whatever already listened on the port: a foreign router
    took the robot and recognizer while the demo's own one died of 'Address already in use'."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(OSError):
            if "router ready on" in log_file.read_text(errors="replace"):
                return None
        if proc.poll() is not None:
            try:
                text = log_file.read_text(errors="replace")
            except OSError:
                text = ""
            if "Address already in use" in text:
                port = endpoint.rsplit(":", 1)[-1]
                return (
                    f"demo: port {port} is already in use: the router could not listen on {endpoint};"
                    " choose another --port, or none for a free one",
                    2 if port_given else 1,  # a free port taken in the meantime is no bad input
                )
            return f"demo: the router exited with {proc.returncode} during start-up; see {log_file}", 1
        if time.monotonic() > deadline:
            return f"demo: the router was not ready within {timeout:.0f} s; see {log_file}", 1
        await asyncio.sleep(0.05)


async def _run(args: argparse.Namespace, o: _Output, outcome: _Outcome, log_dir: Path) -> None:
    """Start the fleet, record the run into outcome.recording, stop the fleet; nothing printed
    but progress: the verdict is reported by _cmd once the event loop is gone."""
    from shared import keys
    from shared.schemas import ActionCommand, Heartbeat, Observation, Recognition, RobotState
    from shared.settings import NetworkSettings
    from shared.transport import open_transport

    port = args.port or _free_port()
    endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
    session = args.session_id
    env = {"TELEOP_NET_CONNECT": endpoint, "TELEOP_NET_SESSION_ID": session}
    if args.impair:
        env["TELEOP_NET_IMPAIR"] = args.impair
    secure: dict[str, object] = {}
    tls_tmp = None
    if args.secure:  # docs/protocol.md, Security: each service presents its own certificate
        from shared.tls import make_certs

        tls_tmp = tempfile.TemporaryDirectory(prefix="teleop-demo-certs-")
        make_certs(Path(tls_tmp.name), days=1)
        env["TELEOP_NET_TLS_DIR"] = env["TELEOP_ROUTER_TLS_DIR"] = tls_tmp.name
        # the demo's own observer reads commands, states and recognitions: the recorder's rights
        secure = {"tls_dir": Path(tls_tmp.name), "tls_identity": "recorder"}
    fleet = Fleet(log_dir, env)
    net = NetworkSettings(connect=[endpoint], session_id=session, **secure)
    rec = outcome.recording
    # Ends the connect-retry thread when the router cannot come up (or the demo stops): without
    # it the demo would retry for ever, and asyncio.run would wait for that thread at exit.
    connect_stop = threading.Event()

    async def watch_router_start() -> None:
        give_up = time.monotonic() + args.startup_timeout
        while not connected.is_set() and not connect_stop.is_set():
            if fleet.procs["router"].poll() is not None or time.monotonic() > give_up:
                connect_stop.set()
            await asyncio.sleep(0.1)

    connected = asyncio.Event()
    watcher = None
    try:
        router = fleet.start("router", ["router", "--listen", endpoint])
        problem = await _router_up(
            router, log_dir / "router.log", endpoint, args.startup_timeout, bool(args.port)
        )
        if problem is not None:
            return outcome.fail(*problem)
        watcher = asyncio.create_task(watch_router_start())
        async with contextlib.AsyncExitStack() as stack:
            try:
                t = await stack.enter_async_context(
                    open_transport(net, "demo", stop=connect_stop, alive=False)
                )
            except asyncio.CancelledError:
                if not connect_stop.is_set():
                    raise  # Ctrl-C
                rc = router.poll()
                why = (
                    f"exited with {rc}"
                    if rc is not None
                    else f"was not reachable within {args.startup_timeout:.0f} s"
                )
                return outcome.fail(f"demo: the router {why}; see {log_dir / 'router.log'}")
            connected.set()
            t.watch_peers()
            subs = {
                "obs": t.subscribe(keys.OBSERVATION, Observation, policy="fifo", maxsize=100_000),
                "rec": t.subscribe(keys.RECOGNITION, Recognition, policy="fifo", maxsize=100_000),
                "state": t.subscribe(keys.STATE, RobotState, policy="fifo", maxsize=200_000),
                "cmd": t.subscribe(keys.COMMAND, ActionCommand, policy="fifo", maxsize=100_000),
                "hb": t.subscribe(keys.HEARTBEAT.format(service="operator"), Heartbeat, policy="latest"),
            }
            speed = [] if args.speed_ratio is None else ["--speed-ratio", str(args.speed_ratio)]
            robot_args = ["robot", *speed]  # 0 goes through, to be refused by the robot's settings
            fleet.start("robot", robot_args)
            rec_args = ["recognizer", "--k", str(args.k)]
            if args.checkpoint:
                rec_args += ["--checkpoint", args.checkpoint]
            fleet.start("recognizer", rec_args)
            deadline = time.monotonic() + args.startup_timeout
            while {"robot", "recognizer"} - t.peers:
                for name in ("router", "robot", "recognizer"):
                    rc = fleet.procs[name].poll()
                    if rc is not None:
                        # a service refusing its input (exit 2: a corrupt --checkpoint, say) is
                        # the demo's bad input too: exit 2, with the service's own last words
                        why = _last_line(log_dir / (name + ".log"))
                        return outcome.fail(
                            f"demo: the {name} exited with {rc} during start-up"
                            + (f" ({why})" if why else "")
                            + f"; see {log_dir / (name + '.log')}",
                            2 if rc == 2 else 1,
                        )
                if time.monotonic() > deadline:
                    return outcome.fail(
                        f"demo: services not up after {args.startup_timeout:.0f} s: missing "
                        f"{sorted({'robot', 'recognizer'} - t.peers)}; logs in {log_dir}"
                    )
                await asyncio.sleep(0.1)
            await asyncio.sleep(0.5)  # let the recognizer's subscriptions propagate
            op_args = ["operator", "--wait-for", "recognizer,robot", "--linger-s", "0"]
            if args.session:
                op_args += ["--source", "session", "--input", args.session]
            else:
                op_args += ["--source", "synthetic", "--script", args.script, "--seed", str(args.seed)]
            if args.console:
                console_port = args.console_port or _free_port()
                op_args += ["--console", "--console-port", str(console_port)]
            operator = fleet.start("operator", op_args)
            if args.console:
                o.say(f"operator console: http://127.0.0.1:{console_port}/")
            o.say(f"demo: router {endpoint}, session {session}, logs in {log_dir}")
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
                    o.out(_live_line(now - t_start, last["rec"], last["state"], _truth(last["obs"])))
                    next_line += 1.0
                beat = subs["hb"].get_nowait()
                if operator.poll() not in (None, 0):
                    return outcome.fail(
                        f"demo: the operator failed (exit {operator.returncode}); see {log_dir / 'operator.log'}"
                    )
                source_done = operator.poll() is not None or (beat is not None and beat.status == "done")
                if ended_at is None and source_done:  # sticky: the "done" heartbeat comes at 2 Hz
                    ended_at = now
                if ended_at is not None and now - ended_at > args.tail_s:
                    if not args.keep_console:
                        break
                    if not rec.closed:  # scored as without --keep-console: the script and its tail
                        rec.close()
                        o.say(
                            "demo: the operator's script has ended and is recorded (scored when "
                            "--max-duration ends the run); the services keep running"
                        )
                if now - t_start > args.max_duration:
                    log.warning("demo stopped after --max-duration %.0f s", args.max_duration)
                    rec.cut_short = ended_at is None
                    break
                for name in ("robot", "recognizer", "router"):
                    if fleet.procs[name].poll() is not None:
                        return outcome.fail(
                            f"demo: the {name} died (exit {fleet.procs[name].returncode}); see "
                            f"{log_dir / (name + '.log')}"
                        )
                await asyncio.sleep(0.05)
            outcome.record_ended()  # the verdict is this recording's, whatever happens next
            for sub in subs.values():
                sub.close()
    finally:
        connect_stop.set()
        if watcher is not None:
            watcher.cancel()
        fleet.stop_all()
        if tls_tmp is not None:
            tls_tmp.cleanup()


def _draw(
    args: argparse.Namespace, timeline: Path, rec: Recording, report: Report, signals: _LateSignals
) -> bool:
    """The timeline figure, a by-product: a failure or a Ctrl-C skips it, never the verdict."""
    from services.demo_report import plot_timeline

    try:
        with signals.abortable():
            timeline.parent.mkdir(parents=True, exist_ok=True)
            plot_timeline(
                str(timeline),
                rec.observations,
                rec.recognitions,
                rec.states,
                report,
                title=f"teleop demo ({args.session or 'synthetic ' + args.script})",
            )
        return True
    except KeyboardInterrupt:
        log.warning("interrupted: no timeline figure (the run is scored all the same)")
    except Exception as exc:
        log.warning("could not draw the timeline: %s", exc)
    return False


def _write_summary(path: Path, summary: dict) -> bool:
    """summary.json, whole or not at all; a failure is a warning (the verdict is printed)."""
    try:
        atomic_write_text(path, json.dumps(summary, indent=2))
    except OSError as exc:
        log.warning("could not write %s: %s", path, exc)
        return False
    return True


def _finish(args: argparse.Namespace, o: _Output, outcome: _Outcome, log_dir: Path, timeline: Path) -> int:
    """Score the recorded run, draw its timeline, print the verdict once, write summary.json."""
    from services.demo_report import score

    rec = outcome.recording
    report = score(rec.observations, rec.states)
    if rec.cut_short:  # the segments not yet played cannot have been executed: never a pass
        report.ok = False
    drawn = _draw(args, timeline, rec, report, outcome.signals)
    summary = report.to_json()
    if rec.cut_short:
        summary["error"] = (
            f"demo: stopped by --max-duration {args.max_duration:g} s before the operator's source "
            "ended; the segments after that were never played"
        )
    if o.json:
        o.out(json.dumps(summary))
    else:
        o.out()
        o.out(report.table())
        o.out(
            f"messages seen: {rec.seen['obs']} observations, {rec.seen['rec']} recognitions, "
            f"{rec.seen['state']} robot states, {rec.seen['cmd']} commands; "
            + (f"timeline figure {timeline}" if drawn else "no timeline figure (see the warning above)")
        )
        if rec.cut_short:
            o.err(summary["error"])
    _write_summary(log_dir / "summary.json", summary)
    return 0 if report.ok else 1


def _cmd(args: argparse.Namespace) -> int:
    o = _Output(args.json)
    args.session, args.checkpoint = _absolute(args.session), _absolute(args.checkpoint)
    problem = _check_inputs(args) or _check_ports(args)
    prepared = _prepare_outputs(args) if problem is None else problem
    if isinstance(prepared, str):
        return _fail(o, f"demo: {prepared}", 2)
    log_dir, timeline = prepared
    outcome = _Outcome()

    async def main() -> None:
        # SIGTERM (a test harness, a supervisor) must stop the services too: cancel the run so
        # its `finally` stops the fleet, exactly as Ctrl-C does (until the outcome is settled).
        task = asyncio.current_task()
        assert task is not None
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
        await _run(args, o, outcome, log_dir)

    try:
        try:
            asyncio.run(main())
        except (asyncio.CancelledError, KeyboardInterrupt):
            outcome.signals.take_over()  # a second Ctrl-C must not cut the report short
        if outcome.failure is not None:
            return _fail(o, *outcome.failure)
        if not outcome.recorded:
            return _fail(o, "demo: interrupted; services stopped", 130)
        return _finish(args, o, outcome, log_dir, timeline)
    finally:
        outcome.signals.restore()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run router, robot, recognizer and a scripted operator; score the run",
        description=__doc__,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--session",
        default=None,
        metavar="FILE.npz",
        help="a recorded keypoint session as the operator (labels from the file)",
    )
    p.add_argument(
        "--script", default="demo", help="synthetic script: demo or 'idle:3,stab:5,...' (default: demo)"
    )
    p.add_argument("--seed", type=_non_negative, default=0, help="synthetic operator seed (default: 0)")
    p.add_argument("--json", action="store_true", help="print only the summary as one JSON object")
    p.add_argument(
        "--impair", default="", help="impairment spec passed to every service (see docs/protocol.md)"
    )
    p.add_argument("--k", type=int, default=5, help="FSM consecutive recognitions (default: 5)")
    p.add_argument("--checkpoint", default=None, help="S-ST-GCN checkpoint (default: the shipped one)")
    p.add_argument("--speed-ratio", type=float, default=None, help="robot joint speed ratio")
    p.add_argument("--port", type=_port_number, default=0, help="router port (default: a free one)")
    p.add_argument(
        "--session-id",
        type=_session_id,
        default="demo",
        help="network session id, [a-z0-9_-]+ (default: demo)",
    )
    p.add_argument(
        "--console",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="serve the operator console during the run and print its URL (default: on)",
    )
    p.add_argument("--console-port", type=_port_number, default=0, help="console port (default: a free one)")
    p.add_argument(
        "--keep-console",
        action="store_true",
        help="keep everything running after the script ends, until Ctrl-C (no score) or "
        "--max-duration (then the script and its --tail-s are scored, as without this flag)",
    )
    p.add_argument(
        "--log-dir", default="runs/demo", help="service logs, timeline and summary (default: runs/demo)"
    )
    p.add_argument("--timeline", default=None, help="timeline PNG path (default: LOG_DIR/timeline.png)")
    p.add_argument("--startup-timeout", type=float, default=120.0, help="seconds to wait for the services")
    p.add_argument(
        "--tail-s", type=float, default=1.5, help="seconds to keep recording after the operator ends"
    )
    p.add_argument("--max-duration", type=float, default=600.0, help="stop the run after this many seconds")
    p.add_argument(
        "--secure",
        action="store_true",
        help="secure mode: certificates in a temporary folder, tls/ router with mutual TLS and its ACL",
    )
    p.set_defaults(func=_cmd)
