"""The whole system as real processes on loopback: scripted operators end to end, impairment,
killing and restarting the recognizer and the router, and the camera-frame path."""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from services.demo import run_json
from shared import keys
from shared.schemas import Recognition, RobotState
from shared.settings import NetworkSettings
from shared.transport import open_transport
from tests.helpers import RouterProc, output_of, spawn, stop_proc

pytestmark = pytest.mark.slow

SCRIPT = "demo"  # what make demo runs
IMPAIR = (
    "robot/command=latency:150ms,jitter:30ms,loss:0.05;"
    "operator/observation=latency:150ms,jitter:30ms,loss:0.05"
)


def _demo(tmp_path: Path, *extra: str) -> dict:
    summary, out = run_json(
        ["--script", SCRIPT, "--seed", "0", "--log-dir", str(tmp_path), *extra], timeout=300
    )
    assert summary is not None, f"demo printed no summary (exit {out.returncode}): {out.stderr[-3000:]}"
    assert set(summary) == {"segments", "false_commands", "ok"}
    assert (out.returncode == 0) == summary["ok"]
    return summary


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory) -> dict:
    return _demo(tmp_path_factory.mktemp("demo_clean"))


def test_scripted_session_end_to_end(clean_run: dict) -> None:
    s = clean_run
    actions = [seg for seg in s["segments"] if seg["expected"]]
    assert [seg["expected"] for seg in actions] == ["stab", "cut", "push", "flip"]
    for seg in actions:
        assert seg["executed"] == [seg["expected"]], s
        assert seg["delay_s"] is not None and seg["delay_s"] < 3.0
    assert s["false_commands"] == 0 and s["ok"], s


def test_impaired_links_still_correct_and_delay_explained(clean_run: dict, tmp_path: Path) -> None:
    s = _demo(tmp_path, "--impair", IMPAIR)
    assert s["ok"] and s["false_commands"] == 0, s
    clean = [seg["delay_s"] for seg in clean_run["segments"] if seg["expected"]]
    impaired = [seg["delay_s"] for seg in s["segments"] if seg["expected"]]
    # Per segment, the same script and operator: the median difference (a mean is at the mercy of
    # one borderline segment: the demo's cut started 1.3 s *earlier* under impairment once).
    added = float(np.median(np.subtract(impaired, clean)))
    # observation link + command link each add ~150 ms; loss and late frames shift the window a
    # little. The lower bound is what shows the impairment was applied at all (it included 0).
    assert 0.1 < added < 0.3 + 0.6, (clean, impaired)


class _System:
    def __init__(self, router: RouterProc, tmp: Path) -> None:
        self.router = router
        self.env = {"TELEOP_NET_CONNECT": router.endpoint, "TELEOP_NET_SESSION_ID": "sys"}
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str) -> None:
        self.procs[name] = spawn(["-m", "services.cli", name, *args], env=self.env)

    def stop_all(self) -> None:
        for p in self.procs.values():
            stop_proc(p)


async def _wait(pred, timeout: float, what: str) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return time.monotonic() - t0
        await asyncio.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


async def test_recognizer_loss_holds_robot_and_restart_resumes(router: RouterProc, tmp_path: Path) -> None:
    sysm = _System(router, tmp_path)
    try:
        sysm.start("robot")
        sysm.start("recognizer")
        sysm.start(
            "operator",
            "--source",
            "synthetic",
            "--script",
            "idle:2,stab:60",
            "--wait-for",
            "recognizer,robot",
        )
        net = NetworkSettings(connect=[router.endpoint], session_id="sys")
        async with open_transport(net, "observer", alive=False) as t:
            states = t.subscribe(keys.STATE, RobotState, policy="latest")
            latest: dict[str, RobotState] = {}

            async def follow():
                async for st in states:
                    latest["s"] = st

            task = asyncio.create_task(follow())
            await _wait(lambda: "s" in latest and latest["s"].executing == "stab", 90, "robot executing stab")
            sysm.procs["recognizer"].kill()
            held = await _wait(lambda: latest["s"].mode in ("hold", "watchdog"), 5, "robot to hold")
            assert held < 1.0 + 0.8, held  # watchdog 1 s (+ state period and scheduling)
            sysm.procs["recognizer"].wait()
            sysm.start("recognizer")
            await _wait(
                lambda: latest["s"].mode == "executing" and latest["s"].executing == "stab",
                60,
                "robot resuming stab on the new recognizer's commands",
            )
            task.cancel()
    finally:
        sysm.stop_all()


async def test_router_restart_all_services_carry_on(router: RouterProc, tmp_path: Path) -> None:
    sysm = _System(router, tmp_path)
    try:
        sysm.start("robot")
        sysm.start("recognizer")
        sysm.start(
            "operator", "--source", "synthetic", "--script", "idle:2,cut:90", "--wait-for", "recognizer,robot"
        )
        net = NetworkSettings(connect=[router.endpoint], session_id="sys")
        async with open_transport(net, "observer", alive=False) as t:
            recs = t.subscribe(keys.RECOGNITION, Recognition, policy="latest")
            states = t.subscribe(keys.STATE, RobotState, policy="latest")
            await states.get(timeout=60)
            await recs.get(timeout=60)
            router.stop()
            await asyncio.sleep(1.5)
            router.start()
            recs.drain()
            states.drain()
            rec = await recs.get(timeout=20)
            st = await states.get(timeout=20)
            assert rec.window_size > 0 and len(st.joint_names) == 7
            for name, p in sysm.procs.items():
                assert p.poll() is None, f"{name} died when the router restarted"
            later = await recs.get(timeout=10)
            assert later.seq > rec.seq
    finally:
        sysm.stop_all()


async def test_camera_frame_path_runs_perception_on_video_frames(router: RouterProc, tmp_path: Path) -> None:
    """Video frames go through pose + detector + graph in the recognizer process.

    The rate perception keeps up with is a benchmark figure (bench/perception.py), not asserted
    here: on a loaded two-core CI machine it varies by 3x. What must hold anywhere is that
    frames keep flowing, in order, and the window fills from them.
    """
    import cv2

    from services.recognizer.perception.photo_stream import operator_frame

    video = tmp_path / "operator.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (640, 480))
    for i in range(80):
        writer.write(operator_frame(dx=4 * np.sin(i / 8), dy=0.0).image)
    writer.release()
    sysm = _System(router, tmp_path)
    try:
        sysm.start("recognizer")
        net = NetworkSettings(connect=[router.endpoint], session_id="sys")
        async with open_transport(net, "observer", alive=False) as t:
            t.watch_peers()
            recs = t.subscribe(keys.RECOGNITION, Recognition, policy="fifo", maxsize=1000)
            await _wait(lambda: "recognizer" in t.peers, 60, "recognizer")
            sysm.start(
                "operator", "--source", "video", "--input", str(video), "--loop", "--wait-for", "recognizer"
            )
            first = await recs.get(timeout=90)
            t0 = time.monotonic()
            got = [first]
            # at least 5 in a row, however slow perception is on a loaded machine (3 s of it gave
            # 3 under a parallel load; unloaded it makes ~20 a second)
            while len(got) < 5 and time.monotonic() - t0 < 30.0:
                with contextlib.suppress(TimeoutError):
                    got.append(await recs.get(timeout=1.0))
            got += recs.drain()
            assert len(got) >= 5, f"only {len(got)} recognitions in {time.monotonic() - t0:.1f} s"
            seqs = [r.seq for r in got]
            assert seqs == sorted(set(seqs)), f"recognitions out of order or repeated: {seqs}"
            assert [r.frame_time for r in got] == sorted(r.frame_time for r in got)
            assert all(r.window_size == 40 for r in got)
            assert "pose" in got[-1].timings_ms and "gcn" in got[-1].timings_ms
            assert got[-1].window_fill > got[0].window_fill or got[-1].label is not None
    finally:
        sysm.stop_all()


def test_a_demo_run_that_times_out_stops_its_services(tmp_path: Path) -> None:
    """run_json (the benches', this file's) used subprocess.run's timeout, a SIGKILL to the demo:
    its router and services were left running. It now sends SIGTERM first."""
    import os

    from services.demo import run_json

    tag = b"TELEOP_NET_SESSION_ID=timeoutprobe"

    def fleet() -> list[int]:
        pids = []
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                with open(f"/proc/{pid}/environ", "rb") as f:
                    if tag in f.read().split(b"\0"):
                        pids.append(int(pid))
            except OSError:
                continue
        return pids

    with pytest.raises(subprocess.TimeoutExpired):
        run_json(["--session-id", "timeoutprobe", "--no-console", "--log-dir", str(tmp_path)], timeout=8)
    deadline = time.monotonic() + 5.0
    while fleet() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert fleet() == []


def _fleet_of(session_id: str) -> list[int]:
    """Live processes started with TELEOP_NET_SESSION_ID=session_id (the demo's services)."""
    import os

    tag = f"TELEOP_NET_SESSION_ID={session_id}".encode()
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:  # empty for a zombie: not counted
                if tag in f.read().split(b"\0"):
                    pids.append(int(pid))
        except OSError:
            continue
    return pids


def test_a_demo_killed_by_sigkill_takes_its_services_with_it(tmp_path: Path) -> None:
    """No `finally` runs on SIGKILL: the router and services were orphaned (holding their ports)
    until PR_SET_PDEATHSIG made the kernel send each of them SIGTERM when the demo dies."""
    import os
    import signal

    demo = spawn(
        [
            "-m",
            "services.cli",
            "demo",
            "--session-id",
            "killprobe",
            "--no-console",
            "--script",
            "idle:2,stab:60",
        ]
        + ["--log-dir", str(tmp_path)]
    )
    try:
        deadline = time.monotonic() + 120
        while (
            len(_fleet_of("killprobe")) < 4 and time.monotonic() < deadline
        ):  # router, robot, recognizer, operator
            assert demo.poll() is None, output_of(demo)
            time.sleep(0.2)
        assert len(_fleet_of("killprobe")) == 4, output_of(demo)
        demo.send_signal(signal.SIGKILL)
        demo.wait()
        deadline = time.monotonic() + 8.0
        while _fleet_of("killprobe") and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _fleet_of("killprobe") == []
    finally:
        if demo.poll() is None:
            demo.kill()
        for pid in _fleet_of("killprobe"):  # only what this test started
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_demo_paths_are_the_callers_and_json_stdout_is_one_object(tmp_path: Path) -> None:
    """From another directory: a relative --session reached the operator relative to the repo
    root (file not found), a --timeline into a missing folder was silently not written, and with
    --json the console URL and the router line came before the summary on stdout."""
    import json
    import os
    import sys

    from services.operator_side.synthetic import Segment, synthesize
    from shared.sessions import save_session
    from tests.helpers import ROOT

    save_session(
        str(tmp_path / "take.npz"),
        synthesize([Segment(None, 2.5), Segment("stab", 5.5), Segment(None, 2.5)], seed=1),
    )
    args = ["--json", "--session", "take.npz", "--timeline", "figs/new/timeline.png", "--log-dir", "logs"]
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "-q", "demo", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    summary = json.loads(out.stdout)  # all of stdout
    assert "error" not in summary, out.stderr[-3000:]
    assert [s["expected"] for s in summary["segments"]] == [None, "stab", None]  # the file's labels
    assert (out.returncode == 0) == summary["ok"]
    assert "operator console: http://" in out.stderr and "demo: router" in out.stderr
    assert (tmp_path / "figs" / "new" / "timeline.png").stat().st_size > 10_000
    assert (tmp_path / "logs" / "summary.json").is_file()


def test_a_demo_cut_short_by_max_duration_is_not_a_pass(tmp_path: Path) -> None:
    """--max-duration ending the run before the operator's script did scored only the segments
    seen so far: a run that never played its later actions printed ok true and exited 0."""
    summary, out = run_json(
        [
            "--script",
            "idle:2,stab:4,idle:2,cut:30,idle:2",
            "--no-console",
            "--max-duration",
            "12",
            "--log-dir",
            str(tmp_path),
        ],
        timeout=300,
    )
    assert summary is not None, out.stderr[-3000:]
    assert summary["ok"] is False and out.returncode == 1
    assert "--max-duration" in summary["error"]
    assert "flip" not in str(summary["segments"])  # sanity: the script has none
    assert [s["expected"] for s in summary["segments"]][:2] == [None, "stab"]
