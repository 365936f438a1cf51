"""A loop-pacing object: sleeps to the target rate, times named sections, reports overruns.

    pacer = Pacer("operator", rate_hz=20)
    while ...:
        with pacer.section("encode"):
            ...
        await pacer.wait()
    log.info(pacer.summary())

Deadlines advance by whole periods from the start, so a late tick does not shift the schedule;
a loop that falls more than one period behind skips ahead and counts the overrun.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import defaultdict
from collections.abc import Iterator

import numpy as np


class Pacer:
    def __init__(self, name: str, rate_hz: float) -> None:
        if rate_hz <= 0:
            raise ValueError(f"{name}: rate must be > 0, got {rate_hz}")
        self.name = name
        self.period = 1.0 / rate_hz
        self.start = time.monotonic()  # the schedule's anchor (moves when the loop re-anchors)
        self.began = self.start  # for the achieved rate
        self.ticks = 0
        self.overruns = 0
        self._sections: dict[str, list[float]] = defaultdict(list)

    @contextlib.contextmanager
    def section(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            samples = self._sections[name]
            samples.append(time.perf_counter() - t0)
            if len(samples) > 5000:
                del samples[:2500]

    def _next_delay(self) -> float:
        self.ticks += 1
        due = self.start + self.ticks * self.period
        delay = due - time.monotonic()
        if delay < -self.period:
            self.overruns += 1
            self.start = time.monotonic() - self.ticks * self.period  # re-anchor: don't burst to catch up
            return 0.0
        return max(0.0, delay)

    async def wait(self) -> None:
        await asyncio.sleep(self._next_delay())

    def wait_sync(self) -> None:
        time.sleep(self._next_delay())

    def summary(self) -> str:
        elapsed = max(1e-9, time.monotonic() - self.began)
        parts = [
            f"{self.name}: {self.ticks} ticks at {self.ticks / elapsed:.1f} Hz, {self.overruns} overruns"
        ]
        for name, samples in self._sections.items():
            a = np.asarray(samples) * 1e3
            parts.append(f"{name} p50 {np.percentile(a, 50):.2f} ms p99 {np.percentile(a, 99):.2f} ms")
        return "; ".join(parts)
