"""The operator console: its view model on hand-built messages, and the real page in headless Chromium.

The browser tests drive Debian's chromium (`/usr/bin/chromium`, installed by
scripts/ensure_chromium.sh) with the playwright python package; without it they are skipped with
that message and the model tests still run. Screenshots go to $TELEOP_TEST_ARTIFACTS/console
(default runs/test-artifacts/console). TELEOP_TEST_CHECKPOINT, when set, is passed to the demo as
--checkpoint (the shipped one otherwise).

- `test_console_during_demo`: `teleop demo --console` (a long stab, so a recognizer that is slow to
  load its model still sees it; the demo is stopped as soon as the checks are done): the page loads without
  console errors, the cue goes from "get ready" to "recognising", an action label appears, the
  robot camera image changes, and the stop button puts the robot in "stopped", checked on the
  robot's RobotState over Zenoh (and resume takes it out again).
- `test_console_survives_restarts`: router, robot and operator only: the cue says nothing counts
  (no recognizer), stop/resume work, hand-published recognitions that stop leave the recognition
  panel faded and marked stale, the robot badge goes offline (its panel and camera stale) when
  the robot process is stopped and online again when it is restarted while the page keeps
  drawing the new robot's images, and when the operator service itself restarts the same page
  reconnects.
- `test_console_draws_the_graph_over_the_operator_camera`: an image-folder source with
  observations published as the recognizer's perception would: the frame is the skeleton's
  background, the detector box and the landmarks are drawn on it (checked on canvas pixels).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import itertools
import os
import signal
import subprocess
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from services.operator_side.console.model import (
    HEARTBEAT_OFFLINE_S,
    STALE_S,
    ConsoleModel,
    cue_of,
    fsm_text,
)
from shared import keys
from shared.layout import FRAME_LAYOUT
from shared.schemas import ACTION_CLASSES, Heartbeat, Observation, Recognition, RobotState
from shared.settings import NetworkSettings
from shared.transport import Subscription, open_transport
from tests.helpers import ROOT, free_port, spawn, stop_proc, wait_for_line

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(os.environ.get("TELEOP_TEST_ARTIFACTS", ROOT / "runs" / "test-artifacts")) / "console"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


# ------------------------------------------------------------------------------------ model


class Clock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def rec(**kw) -> Recognition:
    base = dict(
        session="s",
        seq=0,
        frame_time=999.99,
        time=1000.0,
        classes=list(ACTION_CLASSES),
        window_fill=1.0,
        window_size=40,
        fps=20.0,
    )
    return Recognition(**{**base, **kw})


def state(**kw) -> RobotState:
    base = dict(
        session="s",
        time=1000.0,
        joint_names=["j0"],
        positions=np.zeros(1),
        velocities=np.zeros(1),
        endpoint_position=np.array([0.5, 0.1, 0.2]),
        endpoint_orientation=np.array([0.0, 0.0, 0.0, 1.0]),
    )
    return RobotState(**{**base, **kw})


def model(clock: Clock) -> ConsoleModel:
    m = ConsoleModel(node_names=FRAME_LAYOUT.nodes, edges=FRAME_LAYOUT.edges, clock=clock)
    m.on_peer("recognizer", True)
    m.on_peer("robot", True)
    return m


@pytest.mark.parametrize(
    "raw", [b"{not json", b"[" * 100_000, b"[1, 2]", b"null", "\udcff".encode("utf-8", "surrogatepass")]
)
def test_malformed_control_bodies_are_value_errors(raw: bytes) -> None:
    """The HTTP endpoint and the page socket turn these into a 400 / an error message, never a 500."""
    from services.operator_side.console.server import _parse_json

    with pytest.raises(ValueError):
        _parse_json(raw)
    assert _parse_json(b'{"action": "stop"}') == {"action": "stop"}


def test_cue_phases_and_seconds_left() -> None:
    filling = rec(label=None, window_fill=0.25)
    cue = cue_of(filling, recognizer_online=True, age_s=0.1)
    assert cue["phase"] == "get_ready"
    assert cue["seconds_left"] == pytest.approx(0.75 * 40 / 20.0)
    assert "1.5 s" in str(cue["text"])
    assert cue_of(rec(label="cut", confidence=0.9), True, 0.1)["phase"] == "recognising"
    assert cue_of(rec(label="idle", confidence=0.9), True, 0.1)["phase"] == "recognising"
    # Nothing counts without a live recognizer or with stale output, whatever the last message said.
    assert cue_of(rec(label="cut"), recognizer_online=False, age_s=0.1)["phase"] == "offline"
    assert cue_of(rec(label="cut"), recognizer_online=True, age_s=5.0)["phase"] == "offline"
    assert cue_of(None, True, None)["phase"] == "offline"


def test_a_full_window_that_cannot_be_classified_is_not_a_countdown() -> None:
    """No label at fill 1.0 (the operator left the view): "get ready: recognition starts in 0.0 s"
    promised a start that never came; nothing the operator does counts then."""
    from services.operator_side.service import recognition_text

    lost = rec(label=None, window_fill=1.0, fsm_state="idle", fsm_reason="left shoulder missing")
    cue = cue_of(lost, recognizer_online=True, age_s=0.1)
    assert cue["phase"] == "offline" and cue["seconds_left"] is None
    assert "cannot be classified (left shoulder missing)" in str(cue["text"]) and "starts" not in str(
        cue["text"]
    )
    held = rec(
        label=None,
        window_fill=1.0,
        fsm_state="hold",
        fsm_reason="no classifiable observation for 1.2 s (operator out of view?)",
    )
    assert "no classifiable observation for 1.2 s" in str(cue_of(held, True, 0.1)["text"])
    assert recognition_text(lost).startswith("not recognising")
    # still filling: the countdown as before
    assert cue_of(rec(label=None, window_fill=0.999), True, 0.1)["phase"] == "get_ready"


def test_recognitions_carry_the_source_rate_measured_from_frame_times() -> None:
    """The countdown divides by Recognition.fps, which was 20 whatever the source: a 7.5 fps
    recording showed 1.0 s left when 2.7 s were."""
    from services.recognizer.service import DEFAULT_FPS, RecognitionPipeline
    from services.recognizer.settings import RecognizerSettings

    pipe = RecognitionPipeline(RecognizerSettings(), "s")

    def push(i: int, frame_time: float) -> Recognition:
        nodes = np.full((8, 2), 0.5, np.float32)
        return pipe.push(
            Observation(session="s", seq=i, frame_time=frame_time, nodes=nodes, source="replay"),
            now=frame_time,
        )

    assert push(0, 1000.0).fps == DEFAULT_FPS  # one frame: no gap yet
    r = None
    for i in range(1, 20):
        # one dropped frame and a little jitter do not move the median
        r = push(i, 1000.0 + (i + (i >= 10)) / 7.5 + (0.001 if i % 2 else -0.001))
    assert r is not None and r.fps == pytest.approx(7.5, rel=0.05)
    cue = cue_of(r, True, 0.0)
    assert cue["seconds_left"] == pytest.approx((40 - 20) / 7.5, abs=0.1)


def test_the_skeleton_carries_the_object_box_score_and_whether_its_node_was_used() -> None:
    """Issue 24: the console shows the detector's score; a node perception did not trust is null."""
    m = model(Clock())
    nodes = np.full((8, 2), 0.5, np.float32)
    conf = np.full(8, 0.9, np.float32)
    conf[7] = 0.31
    nodes[7] = np.nan  # under object_min_confidence: the box is kept, its node is not
    m.on_observation(Observation(session="s", seq=1, frame_time=999.9, nodes=nodes, confidence=conf,
                                 object_box=(0.6, 0.6, 0.8, 0.8), source="perception"))  # fmt: skip
    sk = m.snapshot()["skeleton"]
    assert sk["box"] == pytest.approx([0.6, 0.6, 0.8, 0.8]) and sk["box_score"] == pytest.approx(0.31)
    assert sk["nodes"][7] is None
    m.on_observation(Observation(session="s", seq=2, frame_time=999.95, nodes=nodes, source="perception"))
    assert m.snapshot()["skeleton"]["box_score"] is None  # no box, no confidence: nothing to show


def test_fsm_text() -> None:
    assert fsm_text(rec(fsm_state="idle")) == "idle"
    assert fsm_text(rec(fsm_state="confirming", fsm_action="stab", fsm_count=2, fsm_needed=5)) == (
        "confirming stab (2/5)"
    )
    assert fsm_text(rec(fsm_state="executing", fsm_action="cut")) == "executing cut"
    assert fsm_text(rec(fsm_state="hold", fsm_reason="idle x5")) == "hold: idle x5"


def test_recognition_to_robot_start_latency_is_measured_once_per_decision() -> None:
    clock = Clock()
    m = model(clock)
    m.on_recognition(rec(time=1000.0, label="stab", fsm_state="confirming", fsm_action="stab"))
    m.on_state(state(executing="cut", started_time=990.0, mode="executing"))  # an older trajectory
    assert m.snapshot()["latency"]["recognition_to_robot_start_ms"] is None
    m.on_recognition(rec(time=1000.5, label="stab", fsm_state="executing", fsm_action="stab"))
    m.on_recognition(rec(time=1000.55, label="stab", fsm_state="executing", fsm_action="stab"))
    m.on_state(state(executing="stab", started_time=1000.62, mode="executing"))
    lat = m.snapshot()["latency"]
    assert lat["recognition_to_robot_start_ms"] == pytest.approx(120.0, abs=0.2)
    assert lat["recognition_to_robot_start_action"] == "stab"
    # The preset repeating (a new started_time) is not a new decision: the figure stays.
    m.on_state(state(executing="stab", started_time=1004.0, mode="executing"))
    assert m.snapshot()["latency"]["recognition_to_robot_start_ms"] == pytest.approx(120.0, abs=0.2)
    # Nor is a one-frame flicker ("confirming idle", then "executing stab" again) followed by a
    # repeat: the timer used to restart at the flicker and report the repeat, 2.95 s later.
    m.on_recognition(rec(time=1005.0, label="idle", fsm_state="confirming", fsm_action="idle"))
    m.on_recognition(rec(time=1005.05, label="stab", fsm_state="executing", fsm_action="stab"))
    m.on_state(state(executing="stab", started_time=1008.0, mode="executing"))
    assert m.snapshot()["latency"]["recognition_to_robot_start_ms"] == pytest.approx(120.0, abs=0.2)
    # After a hold, the same action is a new decision again.
    m.on_recognition(rec(time=1010.0, label="idle", fsm_state="hold", fsm_action=None))
    m.on_recognition(rec(time=1012.0, label="stab", fsm_state="executing", fsm_action="stab"))
    m.on_state(state(executing="stab", started_time=1012.2, mode="executing"))
    assert m.snapshot()["latency"]["recognition_to_robot_start_ms"] == pytest.approx(200.0, abs=0.2)


def test_control_ack_and_stopped_by_operator() -> None:
    clock = Clock()
    m = model(clock)
    m.on_control_sent("stop", 7, sent_time=1000.0)
    m.on_state(state(mode="executing", executing="cut", last_command_origin="operator"))
    assert m.snapshot()["control"] == {"action": "stop", "command_id": 7, "acked": False}
    assert m.snapshot()["robot"]["stopped_by_operator"] is False
    clock.t = 1000.04
    m.on_state(state(mode="stopped", last_command_origin="recognizer"))
    snap = m.snapshot()
    assert snap["control"]["acked"] is True
    assert snap["latency"]["control_ack_ms"] == pytest.approx(40.0, abs=0.1)
    assert snap["robot"]["stopped_by_operator"] is True
    m.on_control_sent("resume", 8, sent_time=1001.0)
    m.on_state(state(mode="stopped"))
    assert m.snapshot()["control"]["acked"] is False
    clock.t = 1001.1
    m.on_state(state(mode="hold"))
    assert m.snapshot()["latency"]["control_ack_ms"] == pytest.approx(100.0, abs=0.1)


def test_offline_by_liveliness_or_silent_heartbeats_and_missing_nodes() -> None:
    clock = Clock()
    m = model(clock)
    hb = Heartbeat(session="s", service="robot", pid=1, seq=0, time=1000.0, started_time=990.0)
    m.on_heartbeat(hb)
    assert m.snapshot()["services"]["robot"]["online"] is True
    clock.t += HEARTBEAT_OFFLINE_S + 0.1  # token still there, but the process went silent
    assert m.snapshot()["services"]["robot"]["online"] is False
    m.on_heartbeat(hb)
    assert m.snapshot()["services"]["robot"]["online"] is True
    m.on_peer("robot", False)
    assert m.snapshot()["services"]["robot"]["online"] is False
    nodes = np.full((8, 2), 0.5, dtype=np.float32)
    nodes[7] = np.nan
    m.on_observation(Observation(session="s", seq=3, frame_time=1.0, nodes=nodes, source="synthetic"))
    sk = m.snapshot()["skeleton"]
    assert sk["nodes"][7] is None and sk["nodes"][0] == [0.5, 0.5]
    assert m.hello("s")["edges"][-1] == [5, 7]  # index finger -> object, from the layout table


def test_old_recognition_robot_and_camera_data_is_marked_stale() -> None:
    """Only the label and the mode row faded: after the recognizer and the robot were killed the
    FSM state, the probability bars, the robot's action and progress and its last image stayed
    bright. The snapshot says, per panel, that its data is stale (or its service offline)."""
    from shared.schemas import CameraFrame

    clock = Clock()
    m = model(clock)
    m.on_recognition(rec(label="push", fsm_state="executing", fsm_action="push"))
    m.on_state(state(mode="executing", executing="push", progress=0.07))
    m.on_camera(CameraFrame(session="s", seq=0, time=1000.0, width=2, height=2, data=b"x"))
    snap = m.snapshot()
    assert snap["recognition"]["stale"] is False
    assert snap["robot"]["stale"] is False and snap["robot"]["camera_stale"] is False
    clock.t += STALE_S + 0.5
    snap = m.snapshot()
    assert snap["recognition"]["stale"] is True
    assert snap["robot"]["stale"] is True and snap["robot"]["camera_stale"] is True
    assert snap["robot"]["camera_age_s"] == pytest.approx(STALE_S + 0.5)
    m.on_recognition(rec(label="push"))
    m.on_state(state())
    m.on_camera(CameraFrame(session="s", seq=1, time=1001.0, width=2, height=2, data=b"x"))
    assert m.snapshot()["recognition"]["stale"] is False and m.snapshot()["robot"]["stale"] is False
    m.on_peer("robot", False)  # its token went: its data is old news even if just received
    assert m.snapshot()["robot"]["stale"] is True and m.snapshot()["robot"]["camera_stale"] is True
    from services.operator_side.settings import FEEDBACK_STALE_S

    assert STALE_S == FEEDBACK_STALE_S == m.hello("s")["stale_s"]  # one threshold: page and status line


async def test_with_the_operator_s_feedback_the_console_reads_its_streams_and_does_not_subscribe_again(
    router,
) -> None:
    """The console subscribed to recognition, robot state and camera beside the operator's own
    status line: every message arrived and was decoded twice in the operator process."""
    from services.operator_side.console import Console
    from services.operator_side.service import Feedback
    from services.operator_side.settings import OperatorSettings
    from shared.schemas import CameraFrame
    from shared.service import ServiceContext

    net = NetworkSettings(connect=[router.endpoint], session_id="s")
    async with open_transport(net, "operator", alive=False) as t:
        ctx = ServiceContext(name="operator", transport=t, stop=asyncio.Event())
        feedback = Feedback()
        console = Console(ctx, OperatorSettings(console_port=0), feedback)
        await console.start()
        try:
            streams = [sub.stream for sub in t._subs]
            for stream in (keys.RECOGNITION, keys.STATE, keys.CAMERA):
                assert stream not in streams, streams
            assert keys.OBSERVATION in streams and keys.FRAME in streams  # the console's own
            r = rec(fsm_state="executing", fsm_action="stab")
            st = state(mode="executing", executing="stab")
            cam = CameraFrame(session="s", seq=3, time=1000.0, width=2, height=2, data=b"jpeg")
            for attr, msg in (("recognition", r), ("state", st), ("camera", cam)):
                feedback.take(attr, msg)
            assert console.model.recognition is r and console.model.state is st
            assert console.model.camera_seq == 3 and feedback.camera_frames == 1
        finally:
            await console.stop()


# ------------------------------------------------------------------------------------ browser


@pytest.fixture
def chromium() -> Path:
    if not CHROMIUM.exists():
        pytest.skip(
            "browser test skipped: /usr/bin/chromium is not installed "
            "(run `bash scripts/ensure_chromium.sh` as root; `make test` does)"
        )
    return CHROMIUM


class Page:
    """A headless Chromium page on the console, collecting console errors and page exceptions."""

    def __init__(self, page, errors: list[str]) -> None:
        self.page = page
        self.errors = errors

    async def shot(self, name: str) -> Path:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        await self.page.screenshot(path=str(path), full_page=True)
        return path

    async def stats(self) -> dict:
        return await self.page.evaluate("window.consoleStats")

    async def robot_image_digest(self) -> str:
        data = await self.page.evaluate(
            """() => { const c = document.getElementById('robot-camera');
                       return Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data
                                         .filter((_, i) => i % 97 === 0)); }"""
        )
        return hashlib.sha1(bytes(data)).hexdigest()

    async def wait_for(self, js: str, timeout_s: float, what: str) -> None:
        try:
            await self.page.wait_for_function(js, timeout=timeout_s * 1000, polling=100)
        except Exception as exc:
            await self.shot(f"timeout-{what.replace(' ', '_')}")
            stats = await self.stats()
            raise AssertionError(f"page never showed {what} within {timeout_s} s; stats {stats}") from exc


async def launch(chromium: Path, pw) -> tuple[object, Page]:
    """A browser and a blank page, started before the console so that no early cue is missed."""
    browser = await pw.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS, headless=True)
    ctx = await browser.new_context(viewport={"width": 1400, "height": 1000})
    page = await ctx.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    return browser, Page(page, errors)


async def goto(page: Page, url: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:  # the operator binds the console a moment after it prints the URL
        try:
            await page.page.goto(url, wait_until="load", timeout=5000)
            return
        except Exception:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def wait_state(sub: Subscription, predicate, timeout_s: float, what: str) -> RobotState:
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            last = await sub.get(timeout=max(0.01, deadline - time.monotonic()))
        except TimeoutError:
            break
        if predicate(last):
            return last
    raise AssertionError(
        f"no RobotState with {what} on Zenoh within {timeout_s} s; last: "
        f"{None if last is None else (last.mode, last.last_command_id, last.last_command_origin)}"
    )


@pytest.fixture
async def playwright_() -> AsyncIterator[object]:
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        yield pw


async def press_stop_and_resume(page: Page, states: Subscription) -> None:
    await asyncio.sleep(0.1)
    before = states.drain()
    assert before and before[-1].mode != "stopped", "the robot was stopped before the button was pressed"
    t0 = time.monotonic()
    await page.page.click("#stop")
    t1 = time.monotonic()
    await wait_state(states, lambda s: s.mode == "stopped", 3.0, "mode 'stopped'")
    t2 = time.monotonic()
    await page.wait_for(
        "document.getElementById('robot-mode').dataset.mode === 'stopped'", 3, "robot stopped"
    )
    await page.wait_for(
        "document.getElementById('control-status').textContent.includes('applied')", 3, "stop applied"
    )
    await page.shot("stopped")
    applied = await page.page.text_content("#lat-ack")
    print(
        f"STOP: playwright click {(t1 - t0) * 1e3:.0f} ms, then RobotState 'stopped' on Zenoh after "
        f"{(t2 - t1) * 1e3:.0f} ms; the console's publish -> applied figure: {applied}"
    )
    await asyncio.sleep(0.5)
    assert all(s.mode == "stopped" for s in states.drain()), "the stop did not latch"
    await page.page.click("#resume")
    await wait_state(states, lambda s: s.mode != "stopped", 3.0, "a mode other than 'stopped' after resume")


def stop_demo(demo: subprocess.Popen) -> None:
    """Ctrl-C the demo (SIGTERM would kill it without stopping its services), then reap its group."""
    if demo.poll() is None:
        demo.send_signal(signal.SIGINT)
        try:
            demo.wait(30)
        except subprocess.TimeoutExpired:
            demo.kill()
            demo.wait()
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(demo.pid, signal.SIGKILL)  # any service the demo did not stop in time


@pytest.mark.slow
async def test_console_during_demo(chromium: Path, playwright_, tmp_path: Path) -> None:
    zport, cport, session = free_port(), free_port(), "consoletest"
    demo = spawn(
        [
            "-m", "services.cli", "demo", "--console", "--console-port", str(cport), "--port", str(zport),
            "--session-id", session, "--script", "idle:2,stab:40,idle:2", "--log-dir", str(tmp_path / "demo"),
        ]
        + (["--checkpoint", os.environ["TELEOP_TEST_CHECKPOINT"]] if os.environ.get("TELEOP_TEST_CHECKPOINT") else []),
        start_new_session=True,  # its own process group: the services it starts can be reaped with it
    )  # fmt: skip
    browser, page = await launch(chromium, playwright_)
    try:
        line = await asyncio.to_thread(wait_for_line, demo, "operator console: http://", 120)
        url = line.split("operator console: ", 1)[1].strip()
        net = NetworkSettings(connect=[f"tcp/127.0.0.1:{zport}"], session_id=session)
        async with open_transport(net, "console-test", alive=False) as t:
            states = t.subscribe(keys.STATE, RobotState, policy="fifo", maxsize=10_000)
            await goto(page, url)
            await page.wait_for("window.consoleStats.phases.includes('get_ready')", 60, "the get-ready cue")
            await page.shot("get_ready")
            await page.wait_for(
                "window.consoleStats.phases.includes('recognising')", 30, "the recognising cue"
            )
            phases = (await page.stats())["phases"]
            assert phases.index("get_ready") < phases.index("recognising"), phases
            await page.shot("recognising")
            labels = "[" + ",".join(f"'{c}'" for c in ACTION_CLASSES) + "]"
            await page.wait_for(
                f"{labels}.includes(document.getElementById('label').textContent)", 30, "an action label"
            )
            await page.wait_for(
                "document.getElementById('robot-mode').dataset.mode === 'executing'",
                30,
                "the robot executing",
            )
            digests = set()
            for _ in range(8):
                digests.add(await page.robot_image_digest())
                await asyncio.sleep(0.3)
            assert len(digests) >= 2, "the robot camera image did not change while the robot moved"
            await page.shot("console")
            await press_stop_and_resume(page, states)
            stats = await page.stats()
            assert stats["robotImages"] > 5 and stats["errors"] == 0, stats
            assert page.errors == [], page.errors
    finally:
        await browser.close()
        await asyncio.to_thread(stop_demo, demo)


#: A page element faded as stale, with its "stale" note shown.
STALE = (
    "(document.querySelector('{panel}').classList.contains('stale') && "
    "!document.getElementById('{note}').hidden)"
)


async def check_recognition_goes_stale(page: Page, t) -> None:
    """Recognitions published by hand, then none: the whole panel (label, bars, FSM) fades."""
    pub = t.publisher(keys.RECOGNITION)

    async def recognise() -> None:
        for seq in itertools.count():
            pub.put(
                Recognition(session=t.session_id, seq=seq, frame_time=time.time(), time=time.time(),
                            classes=list(ACTION_CLASSES), window_fill=1.0, window_size=40, fps=20.0,
                            label="push", confidence=0.9, fsm_state="executing", fsm_action="push",
                            probabilities=np.array([0.02, 0.03, 0.05, 0.9], np.float32))
            )  # fmt: skip
            await asyncio.sleep(0.05)

    panel = STALE.format(panel="section.recognition", note="recognition-stale")
    task = asyncio.create_task(recognise())
    try:
        await page.wait_for("document.getElementById('fsm').textContent === 'executing push'", 10, "the FSM")
        await page.wait_for("!" + panel, 5, "a fresh recognition panel")
    finally:
        task.cancel()
    await page.wait_for(panel, 5, "the recognition panel stale")


@pytest.mark.slow
async def test_console_survives_restarts(chromium: Path, playwright_, router) -> None:
    cport = free_port()
    net_args = ["--connect", router.endpoint]
    robot = spawn(["-m", "services.cli", "robot", *net_args])
    operator_args = [
        "-m", "services.cli", "operator", *net_args, "--console", "--console-port", str(cport),
        "--script", "idle:120", "--wait-for", "robot",
    ]  # fmt: skip
    operator = spawn(operator_args)
    browser, page = await launch(chromium, playwright_)
    try:
        await asyncio.to_thread(wait_for_line, robot, "robot ready", 60)
        await asyncio.to_thread(wait_for_line, operator, "operator console: http://", 30)
        net = NetworkSettings(connect=[router.endpoint])
        async with open_transport(net, "console-test", alive=False) as t:
            states = t.subscribe(keys.STATE, RobotState, policy="fifo", maxsize=10_000)
            await goto(page, f"http://127.0.0.1:{cport}/")
            robot_online = "document.getElementById('svc-robot').dataset.online === '{}'"
            await page.wait_for(robot_online.format("true"), 20, "the robot online")
            await page.wait_for("window.consoleStats.robotImages > 3", 20, "robot images")
            # No recognizer in this run: the cue must say that nothing counts.
            assert await page.page.get_attribute("#cue", "data-phase") == "offline"
            assert await page.page.get_attribute("#svc-recognizer", "data-online") == "false"
            await press_stop_and_resume(page, states)
            await check_recognition_goes_stale(page, t)

            stop_proc(robot)
            await page.wait_for(robot_online.format("false"), 10, "the robot offline")
            # its last mode, progress and image stay on the page, faded and marked stale
            await page.wait_for(
                STALE.format(panel="section.robotstate", note="robot-stale"), 5, "robot stale"
            )
            await page.wait_for(STALE.format(panel="#robot-camera", note="camera-stale"), 5, "camera stale")
            await page.shot("robot_offline")
            before = (await page.stats())["robotImages"]
            robot = spawn(["-m", "services.cli", "robot", *net_args])
            await page.wait_for(robot_online.format("true"), 60, "the robot online again")
            await page.wait_for(f"window.consoleStats.robotImages > {before + 3}", 20, "new robot images")
            await page.wait_for(
                "!" + STALE.format(panel="section.robotstate", note="robot-stale"), 5, "robot fresh"
            )
            await page.wait_for(
                "!" + STALE.format(panel="#robot-camera", note="camera-stale"), 5, "camera fresh"
            )
            stats = await page.stats()
            assert stats["connects"] == 1, "the page should not have needed to reconnect"
            assert page.errors == [], page.errors

            # The operator service itself restarts: the same page reconnects and goes on.
            assert stop_proc(operator) == 0
            await page.wait_for(
                "document.getElementById('svc-console').dataset.online === 'false'", 10, "link lost"
            )
            operator = spawn(operator_args)
            await page.wait_for("window.consoleStats.connects === 2", 60, "the page reconnected")
            await page.wait_for(robot_online.format("true"), 20, "the robot online after reconnecting")
            n = (await page.stats())["states"]
            await page.wait_for(
                f"window.consoleStats.states > {n + 10}", 10, "live states after reconnecting"
            )
            # While the operator was away the browser logs its failed reconnection attempts; nothing else.
            others = [e for e in page.errors if "WebSocket connection" not in e]
            assert others == [], others
    finally:
        await browser.close()
        stop_proc(operator)
        stop_proc(robot)


@pytest.mark.slow
async def test_console_draws_the_graph_over_the_operator_camera(
    chromium: Path, playwright_, router, tmp_path: Path
) -> None:
    """An image source: the operator's frames are the skeleton's background, with the box on top."""
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(5):
        img = np.zeros((480, 640, 3), np.uint8)
        img[:] = (0, 0, 200)  # BGR: a red scene
        cv2.putText(img, str(i), (300, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.5, (255, 255, 255), 3)
        cv2.imwrite(str(frames / f"{i:03d}.jpg"), img)
    cport = free_port()
    operator = spawn(
        [
            "-m", "services.cli", "operator", "--connect", router.endpoint, "--console", "--console-port", str(cport),
            "--source", "images", "--input", str(frames), "--loop", "--fps", "10", "--wait-for", "robot",
            "--wait-timeout-s", "0.2",
        ]
    )  # fmt: skip
    browser, page = await launch(chromium, playwright_)
    try:
        await asyncio.to_thread(wait_for_line, operator, "operator console: http://", 30)
        net = NetworkSettings(connect=[router.endpoint])
        async with open_transport(net, "console-test", alive=False) as t:
            # What the recognizer's perception would publish for these frames.
            nodes = np.array([[0.6, 0.3], [0.4, 0.3], [0.35, 0.5], [0.45, 0.6], [0.47, 0.63], [0.5, 0.62],
                              [0.48, 0.6], [0.7, 0.7]], np.float32)  # fmt: skip
            obs_pub = t.publisher(keys.OBSERVATION)

            async def perceive() -> None:
                for seq in itertools.count():
                    obs_pub.put(
                        Observation(session=t.session_id, seq=seq, frame_time=time.time(), nodes=nodes,
                                    object_box=(0.6, 0.6, 0.8, 0.8), source="perception")
                    )  # fmt: skip
                    await asyncio.sleep(0.1)

            task = asyncio.create_task(perceive())
            try:
                await goto(page, f"http://127.0.0.1:{cport}/")
                await page.wait_for("window.consoleStats.operatorImages > 3", 20, "operator frames")
                await page.wait_for(
                    "document.getElementById('operator-source').textContent === 'perception'",
                    10,
                    "observations",
                )
                await asyncio.sleep(0.3)
                await page.shot("operator_camera")
                px = await page.page.evaluate(
                    """(pts) => { const g = document.getElementById('skeleton').getContext('2d');
                                  return pts.map(([x, y]) => Array.from(g.getImageData(x, y, 1, 1).data)); }""",
                    [[40, 240], [384, 340], [int(0.6 * 640), int(0.3 * 480)]],
                )
            finally:
                task.cancel()
        background, box_edge, node = (np.array(p[:3], float) for p in px)
        assert np.abs(background - [200, 0, 0]).max() < 40, (
            f"the operator frame is not the background: {background}"
        )
        assert np.abs(box_edge - [0xF0, 0xA5, 0x00]).max() < 60, f"no detector box drawn: {box_edge}"
        assert node.min() > 200, f"no landmark drawn at the left shoulder: {node}"
        assert page.errors == [], page.errors
    finally:
        await browser.close()
        stop_proc(operator)


def test_a_snapshot_stays_valid_json_with_extreme_times() -> None:
    """Finite times whose difference overflows made a latency infinite; json.dumps(allow_nan=False)
    then raised in the feed task, which died silently and froze every page."""
    import json

    m = model(Clock())
    m.on_recognition(rec(time=1.7e308, frame_time=-1.7e308, label="stab"))
    snap = m.snapshot()
    json.dumps(snap, allow_nan=False)
    assert snap["latency"]["capture_to_recognition_ms"] is None


def test_the_same_action_after_a_hold_the_page_never_saw_is_a_new_decision() -> None:
    """The service's ticker holds the robot during a gap without publishing a recognition: the
    page sees 'confirming cut' next. That cut is a new decision (it was not timed)."""
    m = model(Clock())
    m.on_recognition(rec(time=1000.0, label="cut", fsm_state="executing", fsm_action="cut"))
    m.on_state(state(executing="cut", started_time=1000.1, mode="executing"))
    m.on_recognition(rec(time=1004.0, label="cut", fsm_state="confirming", fsm_action="cut"))
    m.on_recognition(rec(time=1004.2, label="cut", fsm_state="executing", fsm_action="cut"))
    m.on_state(state(executing="cut", started_time=1004.45, mode="executing"))
    assert m.snapshot()["latency"]["recognition_to_robot_start_ms"] == pytest.approx(250.0, abs=0.2)


async def test_the_console_refuses_other_sites_and_unknown_hosts() -> None:
    """Any page in the operator's browser could POST a text/plain RESUME to /api/control or open
    /ws (no same-origin rule for websockets), and a rebinding domain passed as same-origin."""
    from aiohttp import web
    from aiohttp.test_utils import TestClient, TestServer

    from services.operator_side.console.server import LOOPBACK_NAMES, _no_cache, request_guard

    async def ok(request: web.Request) -> web.Response:
        return web.json_response({"ok": True})

    app = web.Application(middlewares=[request_guard(LOOPBACK_NAMES)])
    app.on_response_prepare.append(_no_cache)
    app.router.add_get("/api/state", ok)
    app.router.add_post("/api/control", ok)
    async with TestClient(TestServer(app, host="127.0.0.1")) as client:
        good = await client.post("/api/control", json={"action": "stop"})
        assert good.status == 200 and good.headers["X-Frame-Options"] == "DENY"
        same = await client.post(
            "/api/control", json={"action": "stop"}, headers={"Origin": f"http://127.0.0.1:{client.port}"}
        )
        assert same.status == 200
        plain = await client.post(
            "/api/control", data='{"action": "resume"}', headers={"Content-Type": "text/plain"}
        )
        assert plain.status == 415
        evil = await client.post(
            "/api/control", json={"action": "resume"}, headers={"Origin": "http://evil.example"}
        )
        assert evil.status == 403
        rebound = await client.get("/api/state", headers={"Host": f"attacker.example:{client.port}"})
        assert rebound.status == 403
        assert (await client.get("/api/state", headers={"Host": f"[::1]:{client.port}"})).status == 200
        assert (await client.get("/api/state", headers={"Host": "localhost"})).status == 200


def test_a_window_the_gate_held_shows_unsure_not_its_label() -> None:
    """A gated window's label (often a confident 'stab' on a wave) must not read as counting."""
    held = rec(label="stab", confidence=0.97, unsure=True, familiarity=-812.5)
    cue = cue_of(held, recognizer_online=True, age_s=0.1)
    assert cue["phase"] == "unsure" and "does not count" in str(cue["text"])
    assert cue_of(rec(label="stab", confidence=0.97, familiarity=-12.0), True, 0.1)["phase"] == "recognising"
    m = model(Clock())
    m.on_recognition(held)
    snap = m._recognition()
    assert snap is not None and snap["unsure"] is True and snap["familiarity"] == -812.5


def test_the_get_ready_countdown_ends_where_classification_starts() -> None:
    """With partial windows (RecognizerSettings.min_frames) recognition starts at ready_fill, not at
    a full window: the countdown counts to it, and a ready window without a label is no countdown."""
    from services.operator_side.service import recognition_text

    early = rec(label=None, window_fill=0.1, ready_fill=0.3)
    cue = cue_of(early, True, 0.1)
    assert cue["phase"] == "get_ready" and cue["seconds_left"] == pytest.approx(0.2 * 40 / 20.0)
    lost = rec(label=None, window_fill=0.5, ready_fill=0.3, fsm_reason="left shoulder missing")
    assert cue_of(lost, True, 0.1)["phase"] == "offline"
    assert recognition_text(lost).startswith("not recognising")
    assert (
        cue_of(rec(label="cut", confidence=0.9, window_fill=0.4, ready_fill=0.3), True, 0.1)["phase"]
        == "recognising"
    )


def test_a_partly_filled_window_is_recognised_through_the_pipeline() -> None:
    from services.recognizer.service import RecognitionPipeline
    from services.recognizer.settings import RecognizerSettings
    from shared.schemas import Observation

    pipe = RecognitionPipeline(RecognizerSettings(min_frames=10), session="s")
    nodes = np.tile(
        np.array(
            [
                [0.4, 0.4],
                [0.6, 0.4],
                [0.6, 0.6],
                [0.6, 0.7],
                [0.62, 0.72],
                [0.63, 0.73],
                [0.61, 0.74],
                [0.6, 0.8],
            ],
            np.float32,
        ),
        (12, 1, 1),
    )
    recs = [
        pipe.push(Observation(session="s", seq=i, frame_time=i / 20, nodes=n, source="synthetic"), now=i / 20)
        for i, n in enumerate(nodes)
    ]
    assert all(r.ready_fill == pytest.approx(10 / 40) for r in recs)
    assert (
        recs[8].label is None and recs[9].label is not None and recs[9].window_fill == pytest.approx(10 / 40)
    )
    assert (
        cue_of(recs[8], True, 0.1)["phase"] == "get_ready"
        and cue_of(recs[9], True, 0.1)["phase"] == "recognising"
    )
