"""LatestFrameSlot: the newest item wins, replaced items are counted, get() blocks and close() wakes it."""

from __future__ import annotations

import threading
import time

import pytest

from services.recognizer.perception.latest import LatestFrameSlot, SlotClosed


def test_put_replaces_and_counts_drops() -> None:
    slot: LatestFrameSlot[int] = LatestFrameSlot()
    assert slot.put(1) is False
    assert slot.put(2) is True
    assert slot.put(3) is True
    assert slot.get(timeout=0) == 3
    assert slot.dropped == 2 and slot.put_count == 3
    assert slot.get(timeout=0.01) is None  # taken: nothing waits
    slot.put(4)
    assert slot.get(timeout=0) == 4
    assert slot.dropped == 2  # an item that was taken is not a drop


def test_get_blocks_until_put() -> None:
    slot: LatestFrameSlot[str] = LatestFrameSlot()
    got: list[str | None] = []
    t = threading.Thread(target=lambda: got.append(slot.get(timeout=5)))
    t.start()
    time.sleep(0.05)
    assert got == []
    slot.put("frame")
    t.join(2)
    assert got == ["frame"]


def test_close_wakes_waiter_and_refuses_puts() -> None:
    slot: LatestFrameSlot[int] = LatestFrameSlot()
    errors: list[BaseException] = []

    def wait() -> None:
        try:
            slot.get()
        except SlotClosed as exc:
            errors.append(exc)

    t = threading.Thread(target=wait)
    t.start()
    time.sleep(0.05)
    slot.close()
    t.join(2)
    assert len(errors) == 1
    with pytest.raises(SlotClosed):
        slot.put(1)


def test_item_left_at_close_can_still_be_taken() -> None:
    slot: LatestFrameSlot[int] = LatestFrameSlot()
    slot.put(7)
    slot.close()
    assert slot.get(timeout=0) == 7
    with pytest.raises(SlotClosed):
        slot.get(timeout=0)


def test_slow_consumer_sees_newest_frames_and_no_backlog() -> None:
    """A 1 kHz producer and a consumer 10x slower: every frame taken is the newest at that moment."""
    slot: LatestFrameSlot[int] = LatestFrameSlot()
    produced: list[int] = []
    taken: list[tuple[int, int]] = []  # (item, newest produced when taken)
    stop = threading.Event()

    def produce() -> None:
        i = 0
        while not stop.is_set():
            produced.append(i)
            slot.put(i)
            i += 1
            time.sleep(0.001)
        slot.close()

    def consume() -> None:
        while True:
            try:
                item = slot.get(timeout=1)
            except SlotClosed:
                return
            if item is None:
                return
            taken.append((item, produced[-1]))
            time.sleep(0.01)

    threads = [threading.Thread(target=produce), threading.Thread(target=consume)]
    for t in threads:
        t.start()
    time.sleep(0.3)
    stop.set()
    for t in threads:
        t.join(3)
    assert len(taken) >= 5
    assert [a for a, _ in taken] == sorted(a for a, _ in taken)  # never an older frame after a newer one
    lags = [newest - item for item, newest in taken]
    assert max(lags) <= 2  # the consumer gets the newest frame, not a queued old one
    assert slot.dropped + len(taken) == len(
        produced
    )  # every frame was either processed or counted as dropped
