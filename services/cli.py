"""`teleop`: one command-line entry point with a subcommand per job.

    teleop router                 # embedded Zenoh router on tcp/127.0.0.1:7447
    teleop robot                  # simulated Sawyer executor
    teleop recognizer             # perception + S-ST-GCN + FSM
    teleop operator --source synthetic
    teleop demo                   # everything above on loopback, scripted operator

Each service package contributes its own subcommands through a `register(subparsers)` function
in its `cli.py`, so this module stays a frame and imports no heavy dependency before a
subcommand is chosen.

Every entry (the `teleop` console script, `python -m services.cli`, `python -m services.<name>`)
goes through `main_exit`. This module imports nothing at its top but `os` and `sys`: the console
script imports it before calling `main_exit`, and a Ctrl-C during an import made there (pydantic
took a few hundred ms) printed a traceback through the import machinery instead of exiting 130.
"""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING, NoReturn

if TYPE_CHECKING:
    import argparse

# Modules whose `register(subparsers)` adds subcommands, in --help order.
COMMAND_MODULES = (
    "services.router",
    "services.operator_side.cli",
    "services.recognizer.service_cli",
    "services.recognizer.training.cli",
    "services.robot_side.cli",
    "services.recorder.cli",
    "services.demo",
    "services.certs",
)


def build_parser() -> argparse.ArgumentParser:
    import argparse
    import importlib

    parser = argparse.ArgumentParser(
        prog="teleop",
        description="Teleoperation by action recognition: operator camera -> S-ST-GCN -> FSM -> simulated Sawyer.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith(name.rsplit(".", 1)[0]):
                continue  # a service not built yet: its commands are simply absent
            raise
        module.register(sub)
    # A truncated flag (--console-po) must be an error, not a guess: compose files and scripts
    # would otherwise keep working by luck until a new flag makes the prefix ambiguous.
    parser.allow_abbrev = False
    for p in _all_parsers(sub):
        p.allow_abbrev = False
        p.set_defaults(_parser=p)  # the innermost subcommand's wins: it names unknown flags
    return parser


def _parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """parse_args, but an unknown flag is reported by the subcommand it was given to, with the
    closest flag it has: argparse's top-level "teleop: error: unrecognized arguments: --watchdog
    2" named neither `teleop robot` nor `--watchdog-s`."""
    import difflib

    args, extra = parser.parse_known_args(argv)
    if extra:
        owner: argparse.ArgumentParser = getattr(args, "_parser", parser)
        words = list(sys.argv[1:] if argv is None else argv)
        if args.command in words and any(
            words.index(x) < words.index(args.command) for x in extra if x in words
        ):
            owner = parser  # `teleop --foo robot`: the unknown word came before the subcommand
        top = {o for a in parser._actions for o in a.option_strings}
        flags = [o for a in owner._actions for o in a.option_strings if o.startswith("--")]

        def hint(x: str) -> str:
            if (
                owner is not parser and x.split("=")[0] in top
            ):  # `teleop robot --quiet`: a teleop option, given too late
                return f"{x} (a teleop option: put it before the subcommand)"
            m = difflib.get_close_matches(x.split("=")[0], flags, 1)
            return f"{x} (did you mean {m[0]}?)" if m else x

        owner.error("unrecognized arguments: " + " ".join(hint(x) for x in extra))
    return args


def _all_parsers(sub: argparse._SubParsersAction) -> list[argparse.ArgumentParser]:
    import argparse

    out = []
    for p in sub.choices.values():
        out.append(p)
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                out.extend(_all_parsers(action))
    return out


#: Set by a parent (`teleop demo`) to its pid: the child then dies with it (die_with_parent).
DIE_WITH_PARENT_ENV = "TELEOP_DIE_WITH_PARENT"
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent named in DIE_WITH_PARENT_ENV dies, even by
    SIGKILL, which no `finally` in the parent survives (the demo's services were orphaned and
    kept the router's port). Done here in the child rather than as a subprocess preexec_fn,
    which Python documents as unsafe in a parent with threads (the demo runs zenoh's). Linux
    only; elsewhere the parent stops its children as before."""
    want = os.environ.pop(DIE_WITH_PARENT_ENV, "")  # not inherited by our own children
    if not want.isdigit() or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != int(want):  # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code. A Ctrl-C before the command runs (imports, the
    parser) propagates: main_exit turns it into a quiet 130."""
    import logging

    from shared.logs import setup_logging
    from shared.settings import SettingsError

    die_with_parent()
    parser = build_parser()
    args = _parse(parser, argv)
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    setup_logging(level)
    try:
        return int(args.func(args) or 0)
    except SettingsError as exc:
        print(f"teleop {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


#: Exit code of a process ended by Ctrl-C (128 + SIGINT), as shells report it.
INTERRUPTED = 130


def main_exit(argv: list[str] | None = None) -> NoReturn:
    """Every entry point's: run, flush, and leave at once.

    The CUDA build of torch takes several seconds to tear down at interpreter exit (measured
    4-6 s here), which would break the 2 s shutdown promise of every service that imports it.
    By the time main() returns every session is closed and every file written, so skip the
    interpreter's finalisation. A Ctrl-C before a service installs its own handling (during
    the imports and the parser's building, the first second or so) exits 130 without a
    traceback: a group Ctrl-C just after `teleop demo` started its children left one in each
    child's log."""
    try:
        rc = main(argv)
    except KeyboardInterrupt:
        rc = INTERRUPTED
    _leave(rc)


def _leave(rc: int) -> NoReturn:
    """Flush what is buffered and exit with `rc` without the interpreter's finalisation. A
    flush that fails (a reader that went away, a second Ctrl-C) must not change `rc` or print."""
    logging = sys.modules.get("logging")  # not imported yet: nothing to shut down
    flushes = [logging.shutdown] if logging is not None else []
    flushes += [s.flush for s in (sys.stdout, sys.stderr) if s is not None]
    for flush in flushes:
        try:
            flush()
        except (Exception, KeyboardInterrupt):  # noqa: BLE001, S110 - leaving anyway
            pass
    os._exit(rc)


if __name__ == "__main__":
    main_exit()
