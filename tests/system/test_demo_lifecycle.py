"""`teleop demo`'s life cycle: bad input refused before anything starts, one verdict however a
run is interrupted, no stale outputs from an earlier run, a stdout whose reader went away.

The fast tests run the demo's command in-process with the event-loop part replaced (no service
processes); the slow ones run the real demo, as a user would."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services import demo
from services.cli import build_parser, main
from services.demo import fleet
from services.demo.output import Output
from services.demo.settings import DemoSettings
from shared.settings import load_settings
from tests.helpers import ROOT


def _one_json(stdout: str) -> dict:
    """stdout must be exactly one JSON object (one verdict), nothing else."""
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one JSON object on stdout, got: {stdout!r}"
    return json.loads(lines[0])


# --- refused before anything starts (exit 2) ---------------------------------------------------


@pytest.mark.parametrize("where", ["file", "under_file", "proc"])
def test_an_unusable_log_dir_is_exit_2_with_the_error_json(where: str, tmp_path: Path, capsys) -> None:
    """A --log-dir that is a file, under a file or under /proc was a FileExistsError /
    NotADirectoryError traceback, exit 1, and nothing on stdout with --json."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    log_dir = {"file": afile, "under_file": afile / "sub", "proc": Path("/proc/teleop_demo_logs")}[where]
    rc = main(["-q", "demo", "--json", "--no-console", "--script", "idle:2", "--log-dir", str(log_dir)])
    out = capsys.readouterr()
    assert rc == 2
    summary = _one_json(out.out)
    assert summary["ok"] is False and "--log-dir" in summary["error"] and str(log_dir) in summary["error"]
    assert "Traceback" not in out.err and out.err.strip().splitlines() == [summary["error"]]


@pytest.mark.parametrize("flag", ["--port", "--console-port"])
def test_a_taken_port_is_exit_2_before_any_service_starts(flag: str, tmp_path: Path, capsys) -> None:
    """A taken --port had the robot and recognizer join whatever listened there (the demo's own
    router died of 'Address already in use'), a taken --console-port printed the URL of someone
    else's server; both were reported ~10 s later, as exit 1."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        t0 = time.monotonic()
        rc = main(["-q", "demo", "--json", flag, str(port), "--script", "idle:2", "--log-dir", str(tmp_path)])
    out = capsys.readouterr()
    assert rc == 2 and time.monotonic() - t0 < 5.0
    summary = _one_json(out.out)
    assert f"{flag} {port}" in summary["error"] and "in use" in summary["error"]
    assert not (tmp_path / "router.log").exists()  # nothing was started
    assert "operator console" not in out.err


class _FakeRouter:
    def __init__(self, rc: int | None = None) -> None:
        self.returncode = rc

    def poll(self) -> int | None:
        return self.returncode


async def test_the_router_child_must_say_ready_before_the_demo_connects(tmp_path: Path) -> None:
    """The demo connected at once, to whatever listened on the port; it now waits for its own
    router's 'router ready on' line, and a router that died of a taken port is named so."""
    log = tmp_path / "router.log"
    log.write_text("")
    waiting = fleet.router_up(_FakeRouter(), log, "tcp/127.0.0.1:7447", 0.3, True)
    assert await waiting == ("demo: the router was not ready within 0 s; see " + str(log), 1)

    log.write_text("12:00:00.000 I teleop.router: zenoh router ... listening\nrouter ready on tcp/...\n")
    assert await fleet.router_up(_FakeRouter(), log, "tcp/127.0.0.1:7447", 5.0, True) is None

    log.write_text("E teleop.router: router could not listen on ...: Address already in use (os error 98)\n")
    message, rc = await fleet.router_up(_FakeRouter(1), log, "tcp/127.0.0.1:7447", 5.0, True)
    assert rc == 2 and "port 7447 is already in use" in message
    message, rc = await fleet.router_up(_FakeRouter(1), log, "tcp/127.0.0.1:7447", 5.0, False)
    assert rc == 1  # a free port picked by the demo, taken in the meantime: no bad input

    log.write_text("Traceback ...\n")
    message, rc = await fleet.router_up(_FakeRouter(3), log, "tcp/127.0.0.1:7447", 5.0, True)
    assert rc == 1 and "exited with 3 during start-up" in message


def test_the_exit_codes_are_in_the_help() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if hasattr(a, "choices") and a.choices and "demo" in a.choices)
    text = sub.choices["demo"].format_help()
    assert "exit codes:" in text
    for code in ("0 ", "1 ", "2 ", "130 "):
        assert f"\n  {code}" in text, text


# --- stale outputs ------------------------------------------------------------------------------


def _demo_settings(*argv: str) -> DemoSettings:
    """What `teleop demo ARGV` runs with: the command line through the settings model, as `_cmd` does."""
    return load_settings(DemoSettings, build_parser().parse_args(["demo", *argv]))


def _stale(log_dir: Path, timeline: Path) -> list[Path]:
    log_dir.mkdir(parents=True, exist_ok=True)
    timeline.parent.mkdir(parents=True, exist_ok=True)
    paths = [log_dir / "summary.json", timeline, log_dir / "robot.log"]
    for p in paths:
        p.write_text('{"ok": true}')
    return paths


@pytest.mark.parametrize("own_timeline", [False, True])
def test_a_run_removes_the_previous_runs_summary_and_timeline(own_timeline: bool, tmp_path: Path) -> None:
    """A run interrupted (or failing) before writing its own summary.json and timeline left the
    previous run's beside its logs, as if they were its results."""
    log_dir = tmp_path / "logs"
    timeline = tmp_path / "figs" / "t.png" if own_timeline else log_dir / "timeline.png"
    stale = _stale(log_dir, timeline)
    (log_dir / "notes.txt").write_text("mine")
    args = _demo_settings("--log-dir", str(log_dir), *(["--timeline", str(timeline)] if own_timeline else []))
    assert demo._prepare_outputs(args) == (log_dir, timeline)
    assert [p for p in stale if p.exists()] == []
    assert (log_dir / "notes.txt").read_text() == "mine"  # not the demo's: left alone


def test_a_summary_json_that_is_a_folder_is_refused_up_front(tmp_path: Path) -> None:
    (tmp_path / "summary.json").mkdir()
    problem = demo._prepare_outputs(_demo_settings("--log-dir", str(tmp_path)))
    assert isinstance(problem, str) and "summary.json is a folder" in problem


# --- one verdict once the run is recorded (fake event-loop part) ---------------------------------


def _recorded_run(on_end=None):
    """A stand-in for demo._run: the run ended with nothing recorded, then `on_end(outcome)`
    runs in the task's last synchronous step (where a Ctrl-C used to discard the result)."""

    async def fake(args, o, outcome, log_dir) -> None:
        outcome.record_ended()
        if on_end is not None:
            on_end(outcome, log_dir)

    return fake


def _signal_self(sig: int, outcome) -> None:
    # the demo's handler, not pytest's (which would end the session) or the default (death)
    assert signal.getsignal(sig) == outcome.signals._handle
    os.kill(os.getpid(), sig)
    time.sleep(0.2)  # delivered here, at the latest


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_once_the_run_is_recorded_keeps_the_one_verdict(
    sig, tmp_path: Path, monkeypatch, capsys
) -> None:
    """A Ctrl-C after the fleet stopped (scoring, plotting, summary.json all ran in the task
    asyncio.run cancels) printed the summary, then a second JSON object ('interrupted', exit
    130); a SIGTERM was ignored. Now the verdict is printed once, a signal during the timeline
    figure skips the figure, and the handlers are the caller's again afterwards."""
    import services.demo_report as demo_report

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    monkeypatch.setattr(demo, "_run", _recorded_run(lambda outcome, _: _signal_self(sig, outcome)))
    plotted = []

    def slow_plot(path, *a, **k) -> None:
        os.kill(os.getpid(), sig)
        time.sleep(2.0)  # interrupted
        plotted.append(path)

    monkeypatch.setattr(demo_report, "plot_timeline", slow_plot)
    rc = main(["-q", "demo", "--json", "--no-console", "--log-dir", str(tmp_path)])
    out = capsys.readouterr()
    summary = _one_json(out.out)
    assert "error" not in summary and rc == (0 if summary["ok"] else 1)
    assert plotted == [] and "no timeline figure" in out.err
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert {s: signal.getsignal(s) for s in before} == before


def test_summary_json_that_cannot_be_written_is_a_warning(tmp_path: Path, monkeypatch, capsys) -> None:
    """A failing summary.json write was a traceback after the printed verdict (and exit 1)."""
    import services.demo_report as demo_report

    def break_summary(outcome, log_dir: Path) -> None:
        (log_dir / "summary.json").mkdir()

    monkeypatch.setattr(demo, "_run", _recorded_run(break_summary))
    monkeypatch.setattr(demo_report, "plot_timeline", lambda *a, **k: None)
    rc = main(["-q", "demo", "--json", "--no-console", "--log-dir", str(tmp_path)])
    out = capsys.readouterr()
    summary = _one_json(out.out)
    assert rc == (0 if summary["ok"] else 1)
    assert "could not write" in out.err and "summary.json" in out.err and "Traceback" not in out.err
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


@pytest.mark.filterwarnings("ignore:No artists with labels")
def test_an_interrupted_timeline_leaves_no_half_written_figure(tmp_path: Path, monkeypatch) -> None:
    """The figure is written whole or not at all: a Ctrl-C in savefig left a truncated PNG."""
    import matplotlib.figure

    from services.demo_report import plot_timeline, score

    def interrupted_savefig(self, fh, **kw) -> None:
        fh.write(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", interrupted_savefig)
    with pytest.raises(KeyboardInterrupt):
        plot_timeline(str(tmp_path / "timeline.png"), [], [], [], score([], []))
    assert list(tmp_path.iterdir()) == []


# --- a stdout whose reader went away -------------------------------------------------------------


def test_a_closed_stdout_silences_the_lines_not_the_run(monkeypatch) -> None:
    """`teleop demo | head -c 10`: the next live line raised BrokenPipeError, a traceback."""
    r, w = os.pipe()
    os.close(r)
    stream = os.fdopen(w, "w")
    monkeypatch.setattr(sys, "stdout", stream)
    o = Output(json_mode=False)
    o.out("t=  1.0s ...")  # EPIPE: silenced, not raised
    assert o.out_closed
    o.out("the table")
    stream.write("still buffered")
    stream.flush()  # points at /dev/null now: the final flush at exit does not raise either
    monkeypatch.undo()
    stream.close()


# --- the real demo -------------------------------------------------------------------------------

SHORT = ["--no-console", "--script", "idle:2,stab:3,idle:2"]


def _demo(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services.cli", "demo", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        **kw,
    )


def _wait_for(pred, timeout: float, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert proc.poll() is None, f"the demo exited ({proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"no {what} within {timeout} s"
        time.sleep(0.01)


def _ctrl_c_once(proc: subprocess.Popen, ready, what: str, after_s: float) -> tuple[bytes, bytes]:
    """Once `ready()`, wait `after_s`, Ctrl-C the demo (if still running) and collect its output;
    the demo is killed whatever happens, so a failed test leaves no fleet behind."""
    try:
        _wait_for(ready, 180, proc, what)
        time.sleep(after_s)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        return proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _router_stopped(log_dir: Path) -> bool:
    try:
        return "router stopped" in (log_dir / "router.log").read_text()
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_ctrl_c_while_the_demo_scores_gives_one_verdict(tmp_path: Path) -> None:
    """The reviewer's reproducer: SIGINT 0.3 s after the router stopped (the demo then scores
    and draws) printed ok true, wrote summary.json, then printed a second JSON object with ok
    false, 'interrupted', and exited 130."""
    proc = _demo("--json", *SHORT, "--log-dir", str(tmp_path))
    stdout, stderr = _ctrl_c_once(proc, lambda: _router_stopped(tmp_path), "'router stopped'", 0.3)
    summary = _one_json(stdout.decode())
    assert "error" not in summary, stderr.decode()[-2000:]
    assert proc.returncode == (0 if summary["ok"] else 1), stderr.decode()[-2000:]
    assert json.loads((tmp_path / "summary.json").read_text()) == summary


@pytest.mark.slow
def test_an_interrupted_run_leaves_no_earlier_summary_or_timeline(tmp_path: Path) -> None:
    """A run into a --log-dir holding an earlier run's outputs, interrupted mid-run, left that
    summary.json (ok true) and timeline.png beside its own logs."""
    stale = _stale(tmp_path, tmp_path / "timeline.png")
    proc = _demo("--json", "--no-console", "--script", "idle:2,push:30", "--log-dir", str(tmp_path))
    stdout, stderr = _ctrl_c_once(
        proc, lambda: (tmp_path / "operator.log").exists(), "the operator's start", 1.0
    )
    assert proc.returncode == 130, stderr.decode()[-2000:]
    assert "interrupted" in _one_json(stdout.decode())["error"]
    assert [p.name for p in stale if p.exists()] == ["robot.log"]  # this run's robot log
    assert (tmp_path / "robot.log").read_text() != '{"ok": true}'


@pytest.mark.slow
def test_a_demo_piped_into_head_is_still_scored(tmp_path: Path) -> None:
    """`teleop demo | head -c 10`: a BrokenPipeError traceback from the next live line, exit 1,
    no score and no summary.json."""
    proc = _demo(*SHORT, "--log-dir", str(tmp_path))
    try:
        assert proc.stdout is not None
        head = proc.stdout.read(10)
        proc.stdout.close()  # what head does after its 10 bytes
        _, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert len(head) == 10
    err = stderr.decode()
    assert "Traceback" not in err and "BrokenPipe" not in err, err[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert proc.returncode == (0 if summary["ok"] else 1), err[-2000:]
    assert (tmp_path / "timeline.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_keep_console_run_ended_by_max_duration_is_scored(tmp_path: Path) -> None:
    """--keep-console keeps the operator running after its script, so 'source done' showed only
    in its 2 Hz heartbeat, seen in a pass of the loop now and then: a --max-duration end read
    as 'stopped before the operator's source ended' (ok false, exit 1) in 3 of 3 runs.

    The recording then stops (the script and its --tail-s are scored): it kept every message
    until --max-duration, ~19 MB a minute (tests/test_demo_recording.py)."""
    summary, out = demo.run_json(
        [
            "--keep-console",
            "--script",
            "idle:3,stab:5,idle:3",
            "--max-duration",
            "22",
            "--log-dir",
            str(tmp_path),
        ],
        timeout=300,
    )
    assert summary is not None, out.stderr[-3000:]
    assert "error" not in summary, summary["error"]
    assert summary["ok"] is True and out.returncode == 0
    assert [s["executed"] for s in summary["segments"]] == [[], ["stab"], []]
    assert out.stderr.count("the operator's script has ended and is recorded") == 1, out.stderr[-3000:]


@pytest.mark.slow
def test_a_service_refusing_its_input_is_exit_2_with_its_reason(tmp_path: Path) -> None:
    """A corrupt --checkpoint passes the demo's own check (it is a file) and the recognizer
    refuses it with exit 2: the demo said exit 1 'the recognizer exited with 2', the reason only
    in recognizer.log."""
    bad = tmp_path / "bad.pt"
    bad.write_text("x\n")
    summary, out = demo.run_json(
        ["--no-console", "--checkpoint", str(bad), "--log-dir", str(tmp_path / "logs")], timeout=300
    )
    assert summary is not None and out.returncode == 2, out.stderr[-3000:]
    assert "not a readable torch checkpoint" in summary["error"]
