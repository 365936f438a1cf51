"""Fixtures shared by the whole suite: an embedded router process on a free loopback port; and,
under pytest-xdist (`make test TEST_WORKERS=2`: `-n 2 --dist loadfile`), the order files are handed out in.

Helpers (spawn, wait_for_line, RouterProc, ...) live in tests/helpers.py.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator

import pytest

from tests.helpers import RouterProc, free_port


def pytest_configure(config: pytest.Config) -> None:
    """A pytest started with SIGINT ignored (an xdist worker, whose controller handles Ctrl-C, or
    a suite run in the background with `&`) passes that on: an ignored signal stays ignored
    across exec, so every service a test starts would ignore the Ctrl-C the lifecycle tests send
    it. Give the process Python's own handler back (a caught signal is reset for children)."""
    del config
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under xdist, the files with the most multi-process (`slow`) tests first.

    `--dist loadfile` hands whole files to the workers in collection order (a file's module
    fixtures, e.g. one recording or one deployment for all its tests, are then set up once): a
    long end-to-end file collected late (tests/system/test_e2e.py) would start last and run
    alone while the other worker idles. Each file's tests keep their order and stay together; without xdist
    (a plain `pytest`) nothing is reordered.
    """
    if not hasattr(config, "workerinput"):
        return  # not an xdist worker
    files: dict[str, list[pytest.Item]] = {}
    for item in items:
        files.setdefault(item.nodeid.split("::", 1)[0], []).append(item)
    weight = {f: sum(1 for it in its if it.get_closest_marker("slow")) for f, its in files.items()}
    order = sorted(files, key=lambda f: -weight[f])  # stable: ties keep their collection order
    items[:] = [it for f in order for it in files[f]]


@pytest.fixture
def router() -> Iterator[RouterProc]:
    r = RouterProc(f"tcp/127.0.0.1:{free_port()}")
    r.start()
    yield r
    r.stop()
