"""How a demo run ended, and what SIGINT / SIGTERM do once that is settled."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
from collections.abc import Iterator

from services.demo.recording import Recording


class LateSignals:
    """SIGINT and SIGTERM once the run's outcome is settled (see Outcome).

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


class Outcome:
    """How a run ended, settled once inside the event loop and acted on after asyncio.run.

    Scoring, plotting and printing used to happen in the task that asyncio.run's Ctrl-C handling
    cancels: a Ctrl-C during that last step discarded the task's result after the summary was
    printed, and a second verdict ("interrupted", exit 130) followed it; a SIGTERM then was
    ignored. Now the task only records. The first outcome settled here, a failure or the end of
    the recording, is the one reported, and from then on signals are LateSignals'."""

    def __init__(self) -> None:
        self.recording = Recording()
        self.failure: tuple[str, int] | None = None
        self.recorded = False
        self.signals = LateSignals()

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
