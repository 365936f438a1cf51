"""`teleop demo` (= `make demo`): the whole system on loopback, driven by a scripted operator.

    teleop demo                               # synthetic operator: idle, stab, cut, push, flip
    teleop demo --session runs/data/test/script_0000.npz --json
    teleop demo --impair 'robot/command=latency:150ms,jitter:30ms,loss:0.05'
    teleop demo --no-console                  # without the operator console web page
    teleop demo --keep-console                # keep serving the console after the run

Starts the embedded router and the robot, recognizer and operator services as separate
processes (their logs go to --log-dir), prints one live line a second, and at the end a table
of each scripted segment with the expected action, the executed action and the delay from its
onset, plus a timeline figure like the paper's. Exit code 0 only when every action segment was
executed as the right action and nothing was executed during idle stretches.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from services.cli import DIE_WITH_PARENT_ENV

log = logging.getLogger("teleop.demo")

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


def _say(args: argparse.Namespace, text: str) -> None:
    """A progress line: stdout, or stderr with --json (stdout then carries the summary only)."""
    print(text, file=sys.stderr if args.json else sys.stdout, flush=True)


def _fail(args: argparse.Namespace, message: str, rc: int = 1) -> int:
    """Report a run that produced no score: the message on stderr and, with --json, a summary
    with ok false and the error, so stdout is one JSON object whatever happened."""
    print(message, file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps({"segments": [], "false_commands": 0, "ok": False, "error": message}), flush=True)
    return rc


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


def _live_line(elapsed: float, rec, state, truth: str) -> str:
    from services.operator_side.service import fsm_text, recognition_text

    r, fsm = recognition_text(rec), fsm_text(rec)
    robot = "-" if state is None else f"{state.mode}{' ' + state.executing if state.executing else ''}"
    lat = f"{(rec.time - rec.frame_time) * 1e3:5.1f} ms" if rec is not None else "-"
    return f"t={elapsed:5.1f}s operator={truth:5s} | {r} | fsm {fsm} | robot {robot} | capture->recognition {lat}"


async def _run(args: argparse.Namespace) -> int:
    from services.demo_report import plot_timeline, score
    from shared import keys
    from shared.schemas import ACTION_CLASSES, ActionCommand, Heartbeat, Observation, Recognition, RobotState
    from shared.settings import NetworkSettings
    from shared.transport import open_transport

    args.session, args.checkpoint = _absolute(args.session), _absolute(args.checkpoint)
    problem = _check_inputs(args)
    if problem is not None:
        return _fail(args, f"demo: {problem}", 2)
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    port = args.port or _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = args.session_id
    env = {"TELEOP_NET_CONNECT": endpoint, "TELEOP_NET_SESSION_ID": session}
    if args.impair:
        env["TELEOP_NET_IMPAIR"] = args.impair
    fleet = Fleet(log_dir, env)
    net = NetworkSettings(connect=[endpoint], session_id=session)
    observations: list[Observation] = []
    recognitions: list[Recognition] = []
    states: list[RobotState] = []
    commands: list[ActionCommand] = []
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
    cut_short = False  # --max-duration ended the run before the operator's source did
    try:
        fleet.start("router", ["router", "--listen", endpoint])
        watcher = asyncio.create_task(watch_router_start())
        async with contextlib.AsyncExitStack() as stack:
            try:
                t = await stack.enter_async_context(
                    open_transport(net, "demo", stop=connect_stop, alive=False)
                )
            except asyncio.CancelledError:
                if not connect_stop.is_set():
                    raise  # Ctrl-C
                rc = fleet.procs["router"].poll()
                why = (
                    f"exited with {rc}"
                    if rc is not None
                    else f"was not reachable within {args.startup_timeout:.0f} s"
                )
                return _fail(args, f"demo: the router {why}; see {log_dir / 'router.log'}")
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
                for name in ("robot", "recognizer"):
                    if fleet.procs[name].poll() is not None:
                        return _fail(
                            args,
                            f"demo: the {name} exited with {fleet.procs[name].returncode} during start-up;"
                            f" see {log_dir / (name + '.log')}",
                        )
                if time.monotonic() > deadline:
                    return _fail(
                        args,
                        f"demo: services not up after {args.startup_timeout:.0f} s: missing "
                        f"{sorted({'robot', 'recognizer'} - t.peers)}; logs in {log_dir}",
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
                _say(args, f"operator console: http://127.0.0.1:{console_port}/")
            _say(args, f"demo: router {endpoint}, session {session}, logs in {log_dir}")
            last = {"rec": None, "state": None}
            t_start = time.monotonic()
            next_line = t_start + 1.0
            done_at: float | None = None
            while True:
                for key, into in (
                    ("obs", observations),
                    ("rec", recognitions),
                    ("state", states),
                    ("cmd", commands),
                ):
                    items = subs[key].drain()
                    into.extend(items)
                    if items and key in last:
                        last[key] = items[-1]
                now = time.monotonic()
                if now >= next_line and not args.json:
                    truth = "-"
                    if observations and observations[-1].truth is not None:
                        lab = observations[-1].truth
                        truth = ACTION_CLASSES[lab] if lab >= 0 else "idle"
                    print(_live_line(now - t_start, last["rec"], last["state"], truth), flush=True)
                    next_line += 1.0
                beat = subs["hb"].get_nowait()
                if operator.poll() not in (None, 0):
                    return _fail(
                        args,
                        f"demo: the operator failed (exit {operator.returncode}); see "
                        f"{log_dir / 'operator.log'}",
                    )
                source_done = operator.poll() is not None or (beat is not None and beat.status == "done")
                if done_at is None and source_done and not args.keep_console:
                    done_at = now
                if done_at is not None and now - done_at > args.tail_s:
                    break
                if now - t_start > args.max_duration:
                    log.warning("demo stopped after --max-duration %.0f s", args.max_duration)
                    cut_short = not source_done
                    break
                for name in ("robot", "recognizer", "router"):
                    if fleet.procs[name].poll() is not None:
                        return _fail(
                            args,
                            f"demo: the {name} died (exit {fleet.procs[name].returncode}); see "
                            f"{log_dir / (name + '.log')}",
                        )
                await asyncio.sleep(0.05)
            for sub in subs.values():
                sub.close()
    except KeyboardInterrupt:
        return _fail(args, "demo: interrupted; stopping the services", 130)
    finally:
        connect_stop.set()
        if watcher is not None:
            watcher.cancel()
        fleet.stop_all()

    report = score(observations, states)
    if cut_short:  # the segments not yet played cannot have been executed: never a pass
        report.ok = False
    timeline = Path(args.timeline) if args.timeline else log_dir / "timeline.png"
    drawn = False
    try:
        timeline.parent.mkdir(parents=True, exist_ok=True)
        plot_timeline(
            str(timeline),
            observations,
            recognitions,
            states,
            report,
            title=f"teleop demo ({args.session or 'synthetic ' + args.script})",
        )
        drawn = True
    except Exception as exc:  # the figure is a by-product; never lose the verdict over it
        log.warning("could not draw the timeline: %s", exc)
    summary = report.to_json()
    if cut_short:
        summary["error"] = (
            f"demo: stopped by --max-duration {args.max_duration:g} s before the operator's source "
            "ended; the segments after that were never played"
        )
    if args.json:
        print(json.dumps(summary))
    else:
        print()
        print(report.table())
        n_cmd = len(commands)
        print(
            f"messages seen: {len(observations)} observations, {len(recognitions)} recognitions, "
            f"{len(states)} robot states, {n_cmd} commands; "
            + (f"timeline figure {timeline}" if drawn else "no timeline figure (see the warning above)")
        )
        if cut_short:
            print(summary["error"], file=sys.stderr)
    (log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return 0 if report.ok else 1


def _cmd(args: argparse.Namespace) -> int:
    async def main() -> int:
        # SIGTERM (a test harness, a supervisor) must stop the services too: cancel the run so
        # its `finally` stops the fleet, exactly as Ctrl-C does.
        task = asyncio.current_task()
        assert task is not None
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
        return await _run(args)

    try:
        return asyncio.run(main())
    except (asyncio.CancelledError, KeyboardInterrupt):
        return _fail(args, "demo: interrupted; services stopped", 130)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run router, robot, recognizer and a scripted operator; score the run",
        description=__doc__,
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
    p.add_argument("--port", type=int, default=0, help="router port (default: a free one)")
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
    p.add_argument("--console-port", type=int, default=0, help="console port (default: a free one)")
    p.add_argument(
        "--keep-console",
        action="store_true",
        help="keep everything running after the script ends, until Ctrl-C (no score) or "
        "--max-duration (then scored over everything recorded)",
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
    p.set_defaults(func=_cmd)
