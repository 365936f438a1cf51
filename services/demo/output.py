"""The demo's output: its stdout/stderr lines, the verdict (scored by services/demo_report.py),
the timeline figure and summary.json."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from shared.files import atomic_write_text
from shared.logs import silence_stream

if TYPE_CHECKING:
    from services.demo.outcome import LateSignals, Outcome
    from services.demo.recording import Recording
    from services.demo.settings import DemoSettings
    from services.demo_report import Report

log = logging.getLogger("teleop.demo")


class Output:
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


def fail(o: Output, message: str, rc: int = 1) -> int:
    """Report a run that produced no score: the message on stderr and, with --json, a summary
    with ok false and the error, so stdout is one JSON object whatever happened."""
    o.err(message)
    if o.json:
        o.out(json.dumps({"segments": [], "false_commands": 0, "ok": False, "error": message}))
    return rc


def draw(args: DemoSettings, timeline: Path, rec: Recording, report: Report, signals: LateSignals) -> bool:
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


def write_summary(path: Path, summary: dict) -> bool:
    """summary.json, whole or not at all; a failure is a warning (the verdict is printed)."""
    try:
        atomic_write_text(path, json.dumps(summary, indent=2))
    except OSError as exc:
        log.warning("could not write %s: %s", path, exc)
        return False
    return True


def finish(args: DemoSettings, o: Output, outcome: Outcome, log_dir: Path, timeline: Path) -> int:
    """Score the recorded run, draw its timeline, print the verdict once, write summary.json."""
    from services.demo_report import score

    rec = outcome.recording
    report = score(rec.observations, rec.states)
    if rec.cut_short:  # the segments not yet played cannot have been executed: never a pass
        report.ok = False
    drawn = draw(args, timeline, rec, report, outcome.signals)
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
    write_summary(log_dir / "summary.json", summary)
    return 0 if report.ok else 1
