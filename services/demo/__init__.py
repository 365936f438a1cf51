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

# The package's parts: this module is the command (its options, the checks made before anything
# starts, the exit code); run.py one run (DemoRun); fleet.py the processes; recording.py what is
# recorded; outcome.py how the run ended and the signals after that; output.py the lines, the
# verdict, the figure and summary.json; the scoring itself is services/demo_report.py.

from __future__ import annotations

import argparse
import asyncio
import signal
import socket
import tempfile
from collections.abc import Callable
from pathlib import Path

from services.demo.fleet import run_json
from services.demo.outcome import Outcome
from services.demo.output import Output, fail, finish
from services.demo.run import run as _run
from services.demo.settings import DemoSettings
from shared.settings import SettingsError, add_settings_command, load_settings

__all__ = ["register", "run_json"]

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


def _absolute(path: str | None) -> str | None:
    """A path flag as the user meant it: relative to the demo's working directory, since the
    services run with the repository root as theirs."""
    return None if path is None else str(Path(path).expanduser().resolve())


def _check_inputs(args: DemoSettings) -> str | None:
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
    if args.record and Path(args.record).exists():
        return f"--record: {args.record} exists (a recording is never overwritten; give another name)"
    if args.record and not Path(args.record).parent.is_dir():
        return f"--record: folder {Path(args.record).parent} does not exist"
    return None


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


def _check_ports(args: DemoSettings) -> str | None:
    if args.port and args.console and args.port == args.console_port:
        return f"--port and --console-port are both {args.port}"
    flags = [("--port", args.port), ("--console-port", args.console_port if args.console else 0)]
    for flag, port in flags:
        problem = _port_problem(flag, port) if port else None  # 0: a free one, picked later
        if problem is not None:
            return problem
    return None


#: What the demo writes into --log-dir; a run removes the previous run's (see _prepare_outputs).
SERVICE_LOGS = ("router.log", "robot.log", "recognizer.log", "operator.log", "recorder.log")


def _prepare_outputs(args: DemoSettings) -> tuple[Path, Path] | str:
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


def _cmd(argv: argparse.Namespace) -> int:
    try:
        args = load_settings(DemoSettings, argv)
    except SettingsError as exc:  # with --json, stdout is still one JSON object
        return fail(Output(bool(getattr(argv, "DemoSettings.json", False))), f"demo: {exc}", 2)
    o = Output(args.json)
    args = args.model_copy(
        update={name: _absolute(getattr(args, name)) for name in ("session", "checkpoint", "record")}
    )
    problem = _check_inputs(args) or _check_ports(args)
    prepared = _prepare_outputs(args) if problem is None else problem
    if isinstance(prepared, str):
        return fail(o, f"demo: {prepared}", 2)
    log_dir, timeline = prepared
    outcome = Outcome()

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
            return fail(o, *outcome.failure)
        if not outcome.recorded:
            return fail(o, "demo: interrupted; services stopped", 130)
        return finish(args, o, outcome, log_dir, timeline)
    finally:
        outcome.signals.restore()


def register(sub: argparse._SubParsersAction) -> None:
    p = add_settings_command(
        sub,
        "demo",
        help="run router, robot, recognizer and a scripted operator; score the run",
        description=__doc__,
        groups=[(DemoSettings, "demo")],
        func=_cmd,
    )
    p.epilog = EXIT_CODES
