"""Synthetic network impairment applied on the real Zenoh path, at publish time.

Spec syntax (CLI `--impair`, env `TELEOP_NET_IMPAIR`), rules separated by `;`:

    STREAM_GLOB=param:value[,param:value...]
    robot/command=latency:150ms,jitter:30ms,loss:0.05;operator/*=latency:20ms

Parameters: `latency` (mean one-way delay), `jitter` (its standard deviation), `loss`
(probability a message is dropped), `dup` (probability it is sent twice, the copy with its own
delay), `reorder` (probability it is held back by an extra `latency + 2*jitter` (at least 20 ms)
so later messages overtake it). The delay is gamma-distributed with exactly that mean and
standard deviation: never negative, and unlike a normal clipped at zero its mean stays `latency`
when `jitter` is comparable to it (150±30 ms is nearly normal; 20±30 ms is skewed, mean 20 ms).
`jitter` needs a `latency` above zero. Durations take `ms` or `s`; each parameter is given at
most once per rule. The glob matches the stream (the key after `teleop/<session>/`); `*` matches
one chunk, `**` any number; a glob that matches none of the project's streams (`KNOWN_STREAMS`)
is refused as a typo. The first matching rule wins. Draws come from one seeded generator per
publisher, so a run is reproducible.

Delayed messages are put by one scheduler thread at their due time (monotonic clock).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import random
import re
import threading
import time
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from shared import keys

log = logging.getLogger(__name__)


class ImpairmentSpecError(ValueError):
    """An --impair spec that does not parse."""


#: What a rule's glob may name: the project's streams and every service's heartbeat.
KNOWN_STREAMS: tuple[str, ...] = (*keys.STREAMS, keys.HEARTBEAT.format(service="*"))


@dataclass(frozen=True)
class Impairment:
    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0

    @property
    def is_noop(self) -> bool:
        return not (self.latency_s or self.jitter_s or self.loss or self.dup or self.reorder)


@dataclass(frozen=True)
class Rule:
    pattern: str
    impairment: Impairment

    def matches(self, stream: str) -> bool:
        return _glob_regex(self.pattern).fullmatch(stream) is not None


def _glob_regex(pattern: str) -> re.Pattern[str]:
    chunks = pattern.split("/")
    rx = ""
    for i, chunk in enumerate(chunks):
        last = i == len(chunks) - 1
        if chunk == "**" and last and rx.endswith("/"):
            rx = rx[:-1] + "(?:/[^/]+)*"  # "a/**" matches "a" too: ** is zero or more chunks
        elif chunk == "**":
            rx += "(?:[^/]+(?:/[^/]+)*)?" if last else "(?:[^/]+/)*"
        else:
            rx += re.escape(chunk).replace(r"\*", "[^/]+") + ("" if last else "/")
    return re.compile(rx)


def _duration(text: str, where: str) -> float:
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(ms|s)\s*", text)
    if not m:
        raise ImpairmentSpecError(f"{where}: {text!r} is not a duration like 150ms or 0.2s")
    value = float(m.group(1))
    return value / 1000.0 if m.group(2) == "ms" else value


def _probability(text: str, where: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise ImpairmentSpecError(f"{where}: {text!r} is not a probability") from None
    if not 0.0 <= p <= 1.0:
        raise ImpairmentSpecError(f"{where}: probability {p} outside [0, 1]")
    return p


def stream_seed(seed: int, stream: str) -> int:
    """The seed of one stream's draws: from the text, since `hash` of a str is salted per process."""
    return zlib.crc32(f"{seed}:{stream}".encode())


def _names_a_known_stream(pattern: str, known: Iterable[str]) -> bool:
    """True when the glob matches one of `known`. An entry ending in `/*` (`status/*`) stands for
    any one chunk there: `status/*`, `**` and `status/my-tool` all name a heartbeat."""
    rx = _glob_regex(pattern)
    for stream in known:
        if not stream.endswith("/*"):
            if rx.fullmatch(stream):
                return True
            continue
        prefix = stream[:-1]  # "status/"
        rest = pattern[len(prefix) :] if pattern.startswith(prefix) else None
        # "~" is no literal chunk (those are [a-z0-9_-]), so only a wildcard there matches it
        if rx.fullmatch(prefix + "~") or (rest and "/" not in rest and "*" not in rest):
            return True
    return False


def parse_spec(spec: str, known_streams: Iterable[str] | None = KNOWN_STREAMS) -> list[Rule]:
    """Parse an impairment spec into rules; raises ImpairmentSpecError naming the bad part.

    A repeated parameter or rule (the last would silently win, or never apply) is refused, and so
    is a glob matching none of `known_streams` (`robot/comand` would impair nothing); pass None
    to skip that check, e.g. for streams a test makes up.
    """
    rules: list[Rule] = []
    known = tuple(known_streams) if known_streams is not None else None
    for raw in filter(None, (r.strip() for r in spec.split(";"))):
        if "=" not in raw:
            raise ImpairmentSpecError(f"rule {raw!r}: expected STREAM=param:value,...")
        pattern, params = (s.strip() for s in raw.split("=", 1))
        if not re.fullmatch(r"(\*\*|\*|[a-z0-9_-]+)(/(\*\*|\*|[a-z0-9_-]+))*", pattern):
            raise ImpairmentSpecError(f"rule {raw!r}: bad stream pattern {pattern!r}")
        if known is not None and not _names_a_known_stream(pattern, known):
            raise ImpairmentSpecError(
                f"rule {raw!r}: {pattern!r} matches no stream (a typo?); streams are {', '.join(known)}"
            )
        if any(r.pattern == pattern for r in rules):
            raise ImpairmentSpecError(
                f"rule {raw!r}: a rule for {pattern!r} is already given (the first wins)"
            )
        values: dict[str, float] = {}
        seen: set[str] = set()
        for item in filter(None, (p.strip() for p in params.split(","))):
            if ":" not in item:
                raise ImpairmentSpecError(f"rule {raw!r}: parameter {item!r} needs name:value")
            name, value = (s.strip() for s in item.split(":", 1))
            where = f"rule {pattern!r} {name}"
            if name in seen:
                raise ImpairmentSpecError(f"{where}: given twice")
            seen.add(name)
            if name in ("latency", "jitter"):
                values[f"{name}_s"] = _duration(value, where)
            elif name in ("loss", "dup", "reorder"):
                values[name] = _probability(value, where)
            else:
                raise ImpairmentSpecError(f"{where}: unknown parameter (latency, jitter, loss, dup, reorder)")
        if values.get("jitter_s", 0.0) > 0.0 and values.get("latency_s", 0.0) <= 0.0:
            # a delay that is never negative has a mean of 0 only if it is always 0
            raise ImpairmentSpecError(f"rule {pattern!r} jitter: needs a latency above 0 (its mean)")
        rules.append(Rule(pattern, Impairment(**values)))
    return rules


def rule_for(rules: list[Rule], stream: str) -> Impairment | None:
    for rule in rules:
        if rule.matches(stream):
            return None if rule.impairment.is_noop else rule.impairment
    return None


class _Scheduler:
    """One daemon thread that runs callables at their due monotonic time."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._cv = threading.Condition()
        self._count = itertools.count()
        self._thread = threading.Thread(target=self._run, name="impairment", daemon=True)
        self._thread.start()

    def at(self, due: float, fn: Callable[[], None]) -> None:
        with self._cv:
            heapq.heappush(self._heap, (due, next(self._count), fn))
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._heap or self._heap[0][0] > time.monotonic():
                    timeout = None if not self._heap else self._heap[0][0] - time.monotonic()
                    self._cv.wait(timeout)
                _, _, fn = heapq.heappop(self._heap)
            try:
                fn()
            except Exception:  # a closed session after shutdown, say: never kill the thread
                log.debug("delayed put failed", exc_info=True)


_scheduler: _Scheduler | None = None
_scheduler_lock = threading.Lock()


def scheduler() -> _Scheduler:
    global _scheduler
    with _scheduler_lock:
        if _scheduler is None:
            _scheduler = _Scheduler()
        return _scheduler


class ImpairedSender:
    """Wraps a `send(payload)` function with one stream's impairment; counts what it did."""

    def __init__(self, send: Callable[[bytes], None], impairment: Impairment, seed: int) -> None:
        self._send = send
        self.impairment = impairment
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self.sent = 0
        self.lost = 0
        self.duplicated = 0
        self.reordered = 0

    def _delay(self) -> float:
        imp = self.impairment
        d = imp.latency_s
        if imp.jitter_s and imp.latency_s > 0.0:
            # gamma with mean latency and sd jitter: shape (mean/sd)^2, scale sd^2/mean
            d = self._rng.gammavariate((imp.latency_s / imp.jitter_s) ** 2, imp.jitter_s**2 / imp.latency_s)
        if imp.reorder and self._rng.random() < imp.reorder:
            self.reordered += 1
            d += max(0.02, imp.latency_s + 2 * imp.jitter_s)
        return max(0.0, d)

    def __call__(self, payload: bytes) -> None:
        imp = self.impairment
        with self._lock:
            self.sent += 1
            if imp.loss and self._rng.random() < imp.loss:
                self.lost += 1
                return
            copies = 2 if imp.dup and self._rng.random() < imp.dup else 1
            if copies == 2:
                self.duplicated += 1
            delays = [self._delay() for _ in range(copies)]
        now = time.monotonic()
        for d in delays:
            if d <= 0.0:
                self._send(payload)
            else:
                scheduler().at(now + d, lambda p=payload: self._send(p))
