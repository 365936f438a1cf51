"""The loop pacer: its schedule and its summary, on a fake clock (no sleeping)."""

from __future__ import annotations

import pytest

import shared.pacing as pacing


@pytest.fixture
def clock(monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(pacing.time, "monotonic", lambda: now[0])
    return now


def test_a_loop_on_time_ticks_at_the_rate(clock) -> None:
    p = pacing.Pacer("loop", rate_hz=20)
    for _ in range(100):
        clock[0] += 0.01  # work well inside the 50 ms period
        clock[0] += p._next_delay()
    assert clock[0] - 1000.0 == pytest.approx(5.0)
    assert p.overruns == 0 and "100 ticks at 20.0 Hz" in p.summary()


def test_a_slow_loop_reports_the_rate_it_achieved(clock) -> None:
    """100 ms of work a tick against 20 Hz: it runs at 10 Hz and the summary must say so (it
    said 20 Hz: the rate was computed from the anchor that each overrun moves)."""
    p = pacing.Pacer("loop", rate_hz=20)
    for _ in range(100):
        clock[0] += 0.1
        clock[0] += p._next_delay()
    assert p.overruns > 0
    assert "100 ticks at 10.0 Hz" in p.summary()


def test_rate_must_be_positive() -> None:
    with pytest.raises(ValueError, match="rate must be > 0"):
        pacing.Pacer("loop", rate_hz=0)
