"""Fixtures shared by the whole suite: an embedded router process on a free loopback port.

Helpers (spawn, wait_for_line, RouterProc, ...) live in tests/helpers.py.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.helpers import RouterProc, free_port


@pytest.fixture
def router() -> Iterator[RouterProc]:
    r = RouterProc(f"tcp/127.0.0.1:{free_port()}")
    r.start()
    yield r
    r.stop()
