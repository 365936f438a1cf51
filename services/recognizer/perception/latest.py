"""Latest-frame-wins hand-over between a camera thread and a slower perception thread.

`put()` replaces whatever is waiting and counts the frame it replaced as dropped; `get()` blocks
until a frame is waiting and takes it. So when perception is slower than the camera it always
works on the newest frame and latency never builds up; the drop count says how much was skipped.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class SlotClosed(Exception):
    """`get()` on a closed slot with nothing left in it."""


class LatestFrameSlot(Generic[T]):
    """A one-item, thread-safe slot where the newest item wins."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._full = False
        self._closed = False
        self.put_count = 0
        self.dropped = 0

    def put(self, item: T) -> bool:
        """Store `item`; returns True if it replaced an item nobody took (counted as dropped)."""
        with self._cond:
            if self._closed:
                raise SlotClosed("put() on a closed LatestFrameSlot")
            replaced = self._full
            if replaced:
                self.dropped += 1
            self._item, self._full = item, True
            self.put_count += 1
            self._cond.notify()
            return replaced

    def get(self, timeout: float | None = None) -> T | None:
        """The newest item, waiting up to `timeout` s (None: forever); None on timeout.

        Raises SlotClosed once the slot is closed and empty.
        """
        with self._cond:
            if not self._cond.wait_for(lambda: self._full or self._closed, timeout):
                return None
            if not self._full:
                raise SlotClosed("LatestFrameSlot closed")
            item, self._item, self._full = self._item, None, False
            return item

    def close(self) -> None:
        """Wake every waiting `get()`; an item still waiting can be taken, then get() raises."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
