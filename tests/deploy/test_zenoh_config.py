"""The zenoh settings the link-drop recovery depends on (shared/transport.py zenoh_config), read
back from zenoh's own Config; the drops themselves: tests/deploy/test_netns.py, bench/netns.py.

zenoh bounds the flush of a closing link's queue by its keep-alive interval (lease / keep_alive).
After a link drop longer than the lease the queue sits behind a dead TCP connection, and the
session is only reported closed, and reopened, once that flush gives up: with zenoh's default
(4 per 10 s lease) a 10 s robot link drop was followed again 2.5 s after the link returned
(target 2 s); with 0.5 s, 0.5-0.6 s.
"""

from __future__ import annotations

import json

import pytest

from shared.transport import zenoh_config


@pytest.mark.parametrize("mode", ["client", "router"])
def test_a_closing_link_flushes_for_at_most_half_a_second(mode: str) -> None:
    cfg = zenoh_config(mode, connect=["tcp/127.0.0.1:7447"] if mode == "client" else [])
    lease_ms = json.loads(cfg.get_json("transport/link/tx/lease"))
    per_lease = json.loads(cfg.get_json("transport/link/tx/keep_alive"))
    assert lease_ms == 10000  # zenoh's default lease: a shorter drop keeps the session (and its backlog)
    assert lease_ms / per_lease <= 500, (lease_ms, per_lease)
    # and a closed client retries at once, then every 0.2 s growing to 1 s (zenoh: 1 s to 4 s)
    retry = json.loads(cfg.get_json("connect/retry"))
    assert (retry["period_init_ms"], retry["period_max_ms"]) == (200, 1000), retry
