"""The recognizer: Frame -> perception -> Observation -> moving window -> S-ST-GCN -> FSM -> ActionCommand.

    teleop recognizer                          # shipped N_w=40 checkpoint, K=5
    teleop recognizer --k 7 --confidence-floor 0.7
    python -m services.recognizer

Observations arrive either from the operator side directly (keypoint sources) or from this
service's own perception of camera Frames. Perception runs in a worker thread on the newest frame
only (latest-frame-wins: frames that arrive while it works replace each other and are counted as
dropped), so latency cannot build up. Every observation advances the moving window one frame and
yields a Recognition; the FSM turns recognitions into the desired action, which is published at
once on a change and re-published at `command_hz` with monotonic ids and a time-to-live
(level-triggered: losing a message never loses the operator's intent).
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Generic, Literal, TypeVar

import numpy as np

from services.recognizer.fsm import ActionFSM, Decision, FSMConfig
from services.recognizer.perception.settings import PerceptionSettings
from services.recognizer.settings import RecognizerSettings
from shared import keys
from shared.logs import RateLimitedLog
from shared.pacing import Pacer
from shared.schemas import IDLE, ActionCommand, Frame, Observation, Recognition
from shared.service import ServiceContext, print_line

log = logging.getLogger("teleop.recognizer")
T = TypeVar("T")

#: The source rate assumed until frame times tell it (the operator side's default).
DEFAULT_FPS = 20.0
#: Frame-time gaps the source-rate estimate looks at: the median of the last ones, so dropped
#: frames, network jitter and a pause of the source do not move it.
FPS_GAPS = 40


class RecognitionPipeline:
    """Window + classifier + FSM, fed one Observation at a time; no network inside (testable)."""

    def __init__(self, settings: RecognizerSettings, session: str) -> None:
        import torch

        from services.recognizer.streaming import StreamingRecognizer

        torch.set_num_threads(settings.torch_threads)
        self.settings = settings
        self.session = session
        self.recognizer = StreamingRecognizer.from_checkpoint(
            settings.checkpoint, min_frames=settings.min_frames
        )
        self.fsm = ActionFSM(
            FSMConfig(
                k=settings.k,
                confidence_floor=settings.confidence_floor,
                lost_timeout_s=settings.lost_timeout_s,
                uncertain_hold=settings.uncertain_hold,
                hold_k=settings.hold,
            )
        )
        self.decision: Decision = self.fsm.decision()
        self.classes = list(self.recognizer.classes)
        self.fps = DEFAULT_FPS
        self._gaps: collections.deque[float] = collections.deque(maxlen=FPS_GAPS)
        self._last_frame_time: float | None = None
        self._recent: collections.deque[np.ndarray] = collections.deque(maxlen=max(1, settings.smooth_frames))
        self._last_push: float | None = None
        self.model_fps = float(getattr(self.recognizer, "fps", DEFAULT_FPS))
        self._rate_warn = RateLimitedLog(log, 60.0)
        self._familiarity: collections.deque[float] = collections.deque(maxlen=max(1, settings.smooth_frames))
        self.unsure_windows = 0  # windows the unfamiliar-motion gate kept from counting toward an action
        gate = self.recognizer.gate
        if not settings.gate:
            self.recognizer.gate = None
        log.info(
            "S-ST-GCN window %d frames, outputs %s; FSM K=%d, floor %.2f; %s",
            self.recognizer.window_size,
            self.classes,
            settings.k,
            settings.confidence_floor,
            "unfamiliar-motion gate fitted but off (--gate turns it on)"
            if gate is not None and not settings.gate
            else f"unfamiliar-motion gate: {gate.score_name} >= {gate.threshold:.3f}"
            if gate is not None
            else "unfamiliar-motion gate off: the checkpoint has none fitted (teleop gate fits one)",
        )

    def restart(self) -> None:
        """A new stream (the source restarted): forget the window and the smoothing buffer; the
        FSM keeps its state (its own timeout holds the robot across the gap)."""
        self.recognizer.reset()
        self._recent.clear()
        self._last_frame_time = None  # the new stream's first gap is not one of the old stream's

    def _update_fps(self, frame_time: float) -> None:
        """Estimate the source's frame rate from capture-time gaps, for the console's countdown
        ((1 - fill) * N_w / fps): a 7.5 fps recording fills the window in 5.3 s, not 2 s. The
        gaps are those of the observations that reach the window, so frames perception dropped
        slow it down as they slow the window's filling."""
        last, self._last_frame_time = self._last_frame_time, frame_time
        if last is None:
            return
        gap = frame_time - last
        if 0.0 < gap <= self.settings.lost_timeout_s:  # a pause of the stream is no frame period
            self._gaps.append(gap)
            self.fps = float(np.clip(1.0 / float(np.median(self._gaps)), 0.1, 1000.0))
            if len(self._gaps) >= FPS_GAPS // 2 and abs(self.fps / self.model_fps - 1.0) > 0.25:
                # The window is a frame count: at another rate it spans another time than the
                # model learned (40 frames at 30 fps are 1.3 s, not 2 s), and accuracy drops.
                n = self.recognizer.window_size
                self._rate_warn.warning(
                    "the source runs at %.1f fps but the model was trained at %.1f fps: its %d-frame "
                    "window spans %.2f s instead of %.2f s (record or resample at %.0f fps)",
                    self.fps,
                    self.model_fps,
                    n,
                    n / self.fps,
                    n / self.model_fps,
                    self.model_fps,
                )

    def push(self, obs: Observation, now: float | None = None) -> Recognition:
        """`now` (tests) stands for both clocks; by default the FSM runs on the monotonic one."""
        fsm_now = time.monotonic() if now is None else now
        now = time.time() if now is None else now
        if self._last_push is not None and fsm_now - self._last_push > self.settings.lost_timeout_s:
            self._recent.clear()  # probabilities from before a gap must not vote after it
        self._last_push = fsm_now
        self._update_fps(obs.frame_time)
        t0 = time.perf_counter()
        out = self.recognizer.push(np.asarray(obs.nodes, dtype=np.float32))
        gcn_ms = (time.perf_counter() - t0) * 1e3
        label, confidence, probs = out.label, float(out.confidence), out.probabilities
        if out.ready and probs is not None and self.settings.smooth_frames > 1:
            # Average the class probabilities of the last few frames: the per-frame argmax of a
            # sliding window flickers between neighbouring classes, and the FSM counts flickers.
            self._recent.append(np.asarray(probs, dtype=np.float32))
            probs = np.mean(self._recent, axis=0)
            best = int(np.argmax(probs))
            label, confidence = self.classes[best], float(probs[best])
        elif out.probabilities is None:  # filling, or a window that cannot be classified
            self._recent.clear()
            self._familiarity.clear()
        if label is not None and label != IDLE and label not in self.classes:
            label = None
        familiarity, familiar = out.familiarity, True
        if familiarity is not None and self.recognizer.gate is not None:
            # smoothed like the probabilities, so one odd frame neither opens nor shuts the gate
            self._familiarity.append(familiarity)
            familiarity = float(np.mean(self._familiarity))
            familiar = self.recognizer.gate.passes(familiarity)
        unsure = bool(out.ready and label is not None and label != IDLE and not familiar)
        self.unsure_windows += unsure
        self.decision = self.fsm.step(label if out.ready else None, confidence, fsm_now, familiar)
        d = self.decision
        timings = dict(obs.timings_ms)
        timings["gcn"] = gcn_ms
        return Recognition(
            session=self.session,
            seq=obs.seq,
            frame_time=obs.frame_time,
            time=now,
            classes=self.classes,
            probabilities=probs,
            label=label if out.ready else None,
            confidence=float(np.clip(confidence, 0.0, 1.0)),
            window_fill=float(out.fill),
            window_size=self.recognizer.window_size,
            ready_fill=self.recognizer.ready_fill,
            fps=self.fps,
            fsm_state=d.state,
            fsm_action=d.candidate
            if d.state == "confirming"
            else (d.desired if d.desired != "hold" else None),
            fsm_count=d.count,
            fsm_needed=d.needed,
            # the window's own reason first (left shoulder missing, ...): an unclassifiable full
            # window is ready, and the FSM's stale reason told the operator nothing
            fsm_reason=out.reason or ("unsure: motion unlike the training windows" if unsure else d.reason),
            timings_ms=timings,
            truth=obs.truth,
            unsure=unsure,
            familiarity=familiarity,
        )


def _load_pipeline(fut: asyncio.Future, settings: RecognizerSettings, session: str) -> None:
    loop = fut.get_loop()

    def settle(result: RecognitionPipeline | None, exc: BaseException | None) -> None:
        if fut.done():
            return
        if exc is not None:
            fut.set_exception(exc)
        else:
            fut.set_result(result)

    try:
        pipeline, error = RecognitionPipeline(settings, session), None
    except BaseException as exc:  # noqa: BLE001 - handed to the loop, which raises it
        pipeline, error = None, exc
    with contextlib.suppress(RuntimeError):  # the loop is gone: the service already stopped
        loop.call_soon_threadsafe(settle, pipeline, error)


class DaemonLoad(Generic[T]):
    """`make()` in a daemon thread, awaited with `await load.result()`.

    For slow loads a stop may interrupt (MediaPipe + the detector): asyncio.to_thread's worker
    cannot be cancelled and asyncio.run waits for it at exit, so a stop during the load was
    logged at once but the process lingered 1.4-2.8 s, and the perceiver it loaded was never
    closed. Here exit does not wait, and what finishes loading after the waiter was cancelled
    is handed to `close` (the load's own thread then closes it)."""

    def __init__(self, make: Callable[[], T], close: Callable[[T], object], name: str) -> None:
        self._close = close
        self._future: concurrent.futures.Future[T] = concurrent.futures.Future()
        threading.Thread(target=self._run, args=(make,), name=name, daemon=True).start()

    def _run(self, make: Callable[[], T]) -> None:
        try:
            obj = make()
        except BaseException as exc:  # noqa: BLE001 - handed to the waiter, which raises it
            with contextlib.suppress(concurrent.futures.InvalidStateError):  # nobody waits any more
                self._future.set_exception(exc)
            return
        try:
            self._future.set_result(obj)
        except concurrent.futures.InvalidStateError:  # abandoned while loading: nobody will use it
            self._discard(obj)

    async def result(self) -> T:
        try:
            return await asyncio.wrap_future(self._future)
        except asyncio.CancelledError:
            self.abandon()
            raise

    def abandon(self) -> None:
        """Nobody will use the result: close it if it is already there, else when it comes.

        Cancelling the concurrent future here, not through wrap_future's chaining (one loop
        iteration later), leaves no moment where a result could arrive and be dropped unclosed:
        either the cancel wins (the load's thread then closes it) or the result is there."""
        f = self._future
        if not f.cancel() and f.exception() is None:
            self._discard(f.result())

    def _discard(self, obj: T) -> None:
        try:
            self._close(obj)
        except Exception:
            log.exception("closing an abandoned load failed")


class ObservationOrder:
    """Which observations continue the stream, which are late, which start it over.

    A late observation (overtaken on the network: a seq and a frame time at or before the last
    one's) would scramble the window's frame order: dropped and counted. A restarted source sends
    seq from 0 again with newer frame times: that, or a jump back of `restart_jump` or more, starts
    a new window (before, a source restarted within 100 frames of its last seq lost everything up
    to that seq as "late"). Another source continues the stream, as it always did.
    """

    def __init__(self, restart_jump: int = 100, clock_step_gap: int = 8) -> None:
        self.restart_jump = restart_jump
        self.clock_step_gap = clock_step_gap
        self.seq = -1
        self.source = ""
        self.frame_time = float("-inf")

    def check(self, obs: Observation) -> Literal["next", "late", "restart"]:
        verdict: Literal["next", "late", "restart"] = "next"
        if self.seq >= 0 and obs.source == self.source:
            jumped_back = obs.seq <= self.seq and self.seq - obs.seq >= self.restart_jump
            # the very next seq (a few may be lost) with an older frame time: the sender's wall
            # clock stepped back (NTP), which used to drop every frame until it passed the old
            # time again; a straggler from before a restart is further ahead and stays late
            clock_step = self.seq < obs.seq <= self.seq + self.clock_step_gap
            if obs.frame_time <= self.frame_time and not jumped_back and not clock_step:
                return "late"  # an older frame, whatever its seq (a straggler from before a restart too)
            if obs.seq <= self.seq:
                verdict = "restart"
            elif obs.frame_time <= self.frame_time:
                log.warning(
                    "observation source %s: frame time stepped back %.3f s at seq %d (clock step?)",
                    obs.source,
                    self.frame_time - obs.frame_time,
                    obs.seq,
                )
        self.seq, self.source, self.frame_time = obs.seq, obs.source, obs.frame_time
        return verdict


class CommandIssuer:
    """Level-triggered commands: monotonic ids within an epoch, re-sent at a fixed rate."""

    def __init__(self, ctx: ServiceContext, settings: RecognizerSettings) -> None:
        self.pub = ctx.transport.publisher(keys.COMMAND, reliable=True)
        self.session = ctx.transport.session_id
        self.ttl = settings.command_ttl_s
        self.epoch = int(time.time() * 1000)
        self.next_id = 0
        self.desired = "hold"
        self.reason = "start"
        self.recognition_seq: int | None = None

    def set(self, desired: str, reason: str, seq: int | None) -> bool:
        changed = desired != self.desired
        self.desired, self.reason, self.recognition_seq = desired, reason, seq
        return changed

    def send(self) -> ActionCommand:
        cmd = ActionCommand(
            session=self.session,
            command_id=self.next_id,
            action=self.desired,  # type: ignore[arg-type]
            issued_time=time.time(),
            ttl_s=self.ttl,
            recognition_seq=self.recognition_seq,
            reason=self.reason,
            origin="recognizer",
            epoch=self.epoch,
        )
        self.next_id += 1
        self.pub.put(cmd)
        return cmd


class _Recognizing:
    """One running recognizer: the loaded pipeline, its publishers and subscriptions, and the
    three loops that share them (observations in, camera frames through perception, the command
    ticker). State the loops share is an attribute here, not a closure cell."""

    def __init__(
        self,
        ctx: ServiceContext,
        s: RecognizerSettings,
        perception: PerceptionSettings | None,
        pipeline: RecognitionPipeline,
    ) -> None:
        t = ctx.transport
        self.ctx, self.s, self.perception, self.pipeline = ctx, s, perception, pipeline
        self.rec_pub = t.publisher(keys.RECOGNITION)
        self.obs_pub = t.publisher(keys.OBSERVATION) if s.perception else None
        self.issuer = CommandIssuer(ctx, s)
        self.observations = t.subscribe(
            # remote only: the observations this service publishes from its own perception are
            # handled directly and must not come back through the subscription
            keys.OBSERVATION,
            Observation,
            policy="latest",
            maxsize=s.observation_backlog,
            remote_only=True,
        )
        self.last_obs_time = time.monotonic()  # the lost-observations watch (ticker) reads it
        self.order = ObservationOrder()
        self.obs_warn = RateLimitedLog(log, 5.0)
        self.frame_warn = RateLimitedLog(log, 5.0)

    def _count(self, name: str) -> int:
        counters = self.ctx.counters
        counters[name] = counters.get(name, 0) + 1
        return counters[name]

    def handle(self, obs: Observation) -> None:
        """One observation through the window, classifier and FSM; a change of the desired
        action goes out at once."""
        verdict = self.order.check(obs)
        if verdict == "late":
            self._count("observations_out_of_order")
            return
        if verdict == "restart":
            log.info("observation source %s restarted (seq %d): new window", obs.source, obs.seq)
            self.pipeline.restart()
        self.last_obs_time = time.monotonic()
        try:
            rec = self.pipeline.push(obs)
        except Exception as exc:  # a schema-valid observation the pipeline cannot take: counted, dropped
            failed = self._count("observations_failed")
            self.obs_warn.warning(
                "observation %d failed in the recognizer (%d so far): %r", obs.seq, failed, exc
            )
            return
        self.rec_pub.put(rec)
        d = self.pipeline.decision
        if self.issuer.set(d.desired, d.reason, obs.seq):
            self.issuer.send()  # a change goes out at once; the ticker repeats it
        self._count("recognitions")
        self.ctx.counters["observations_dropped"] = self.observations.dropped

    async def consume_observations(self) -> None:
        async for obs in self.observations:
            self.handle(obs)

    async def perceive_frames(self) -> None:
        """Camera frames through perception into `handle` (and out as Observations)."""
        from services.recognizer.perception.perceiver import Perceiver, to_observation

        t = self.ctx.transport
        frames = t.subscribe(keys.FRAME, Frame, policy="latest", maxsize=1)
        perceiver = None
        try:
            async for frame in frames:
                if perceiver is None:  # MediaPipe + detector load only once frames actually come
                    load = DaemonLoad(
                        lambda: Perceiver(self.perception or PerceptionSettings()),
                        Perceiver.close,
                        name="perception-load",
                    )
                    perceiver = await load.result()
                try:
                    result = await asyncio.to_thread(perceiver.process_frame, frame)
                except Exception as exc:  # one frame that breaks a model must not end perception
                    failed = self._count("frames_failed")
                    self.frame_warn.warning(
                        "frame %d failed in perception (%d so far): %r", frame.seq, failed, exc
                    )
                    continue
                self.ctx.counters["frames_dropped"] = frames.dropped
                if result is None:
                    self._count("frames_rejected")
                    continue
                obs = to_observation(
                    result, t.session_id, frame.seq, frame.capture_time, frames.dropped, frame.truth
                )
                assert self.obs_pub is not None
                self.obs_pub.put(obs)  # the operator's console draws the skeleton from these
                self.handle(obs)
        finally:
            if perceiver is not None:
                await asyncio.to_thread(perceiver.close)

    async def ticker(self) -> None:
        """Re-send the desired action at command_hz; hold when observations stop coming."""
        pacer = Pacer("commands", self.s.command_hz)
        pipeline = self.pipeline
        while not self.ctx.stop.is_set():
            if time.monotonic() - self.last_obs_time > self.s.lost_timeout_s:
                tr = pipeline.fsm.tick(time.monotonic())
                if tr is not None:
                    pipeline.decision = pipeline.fsm.decision(tr)
                    self.issuer.set(pipeline.decision.desired, tr.reason, None)
            self.issuer.send()
            await pacer.wait()


async def _load(ctx: ServiceContext, s: RecognizerSettings) -> RecognitionPipeline | None:
    """The pipeline, loaded off the event loop; None when the service is stopped meanwhile.

    Loading torch and the model takes seconds: in a daemon thread, so a signal meanwhile ends
    the service at once (asyncio.to_thread's worker cannot be cancelled and the loop waited for
    it at exit: 3.4 s for a SIGTERM during start-up)."""
    loaded = asyncio.get_running_loop().create_future()
    threading.Thread(target=_load_pipeline, args=(loaded, s, ctx.transport.session_id), daemon=True).start()
    stop_wait = asyncio.ensure_future(ctx.stop.wait())
    try:
        await asyncio.wait({loaded, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stop_wait.cancel()
    if ctx.stop.is_set():
        return None
    return loaded.result()


async def run_recognizer(
    ctx: ServiceContext, s: RecognizerSettings, perception: PerceptionSettings | None = None
) -> None:
    pipeline = await _load(ctx, s)
    if pipeline is None:
        return
    run = _Recognizing(ctx, s, perception, pipeline)
    t = ctx.transport
    # Before the tasks: no command goes out before the token says who sends it.
    await ctx.ready()  # model loaded, subscriptions declared: peers may rely on us now
    tasks = [asyncio.create_task(run.consume_observations()), asyncio.create_task(run.ticker())]
    if s.perception:
        tasks.append(asyncio.create_task(run.perceive_frames()))
    stopper = asyncio.create_task(ctx.stop.wait())
    try:
        log.info(
            "recognizer ready: observations on %s, commands on %s",
            t.key(keys.OBSERVATION),
            t.key(keys.COMMAND),
        )
        print_line("recognizer ready")
        # A task that dies (a bug, perception that cannot load) fails the service loudly: a
        # recognizer that heartbeats "ok" without perceiving would hold the robot for no reason.
        pending = {stopper, *tasks}
        while not ctx.stop.is_set():
            done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                if task is not stopper and not task.cancelled() and task.exception() is not None:
                    raise task.exception()  # type: ignore[misc]
    finally:
        stopper.cancel()
        for task in tasks:
            task.cancel()
        await asyncio.gather(stopper, *tasks, return_exceptions=True)
        if pipeline.fsm.transitions:
            log.info("FSM transitions this run: %d", len(pipeline.fsm.transitions))
