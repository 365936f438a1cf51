"""Round-trip latency through the project's transport against raw zenoh-python, same topology.

    .venv/bin/python bench/transport.py [--n 2000] [--warmup 200]

Topology for both: an embedded router process, a "pong" process and this "ping" process, both
clients of the router on loopback. The project path covers encode, publish, route, decode,
validate and the asyncio hand-off on both ends; the raw path puts and receives bytes with zenoh
callbacks and a threading.Event. Prints p50/p99 in microseconds and the ratio project/raw.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from shared.schemas import ActionCommand, Frame  # noqa: E402
from shared.service import run_loop  # noqa: E402
from shared.settings import NetworkSettings  # noqa: E402
from shared.transport import open_transport, zenoh_config  # noqa: E402

PING, PONG = "bench/ping", "bench/pong"


def make_msg(kind: str, i: int):
    if kind == "frame":
        return Frame(
            session="bench", seq=i, capture_time=time.time(), width=640, height=480, data=PAYLOAD_40K
        )
    return ActionCommand(session="bench", command_id=i, action="cut", issued_time=time.time())


PAYLOAD_40K = os.urandom(40_000)


# ------------------------------------------------------------------------------------- pong side
def pong_raw(endpoint: str) -> None:
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        pub = s.declare_publisher(
            f"teleop/bench/{PONG}", express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        s.declare_subscriber(f"teleop/bench/{PING}", lambda sample: pub.put(sample.payload.to_bytes()))
        print("PONG READY", flush=True)
        sys.stdin.read()


def pong_project(endpoint: str) -> None:
    async def main() -> None:
        async with open_transport(NetworkSettings(connect=[endpoint], session_id="bench"), "pong") as t:
            pub = t.publisher(PONG, reliable=True)
            subs = [t.subscribe(PING, None, policy="fifo")]  # any schema: frames and commands
            print("PONG READY", flush=True)
            waiter = asyncio.create_task(asyncio.to_thread(sys.stdin.read))

            async def relay(sub):
                async for msg in sub:
                    pub.put(msg)

            tasks = [asyncio.create_task(relay(s)) for s in subs]
            await waiter
            for task in tasks:
                task.cancel()

    run_loop(main())


# ------------------------------------------------------------------------------------- ping side
def ping_raw(endpoint: str, kind: str, n: int, warmup: int) -> list[float]:
    from shared.codec import encode

    payload = encode(make_msg(kind, 0))
    got = threading.Event()
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        pub = s.declare_publisher(
            f"teleop/bench/{PING}", express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        s.declare_subscriber(f"teleop/bench/{PONG}", lambda sample: (sample.payload.to_bytes(), got.set()))
        time.sleep(0.5)
        out = []
        for i in range(n + warmup):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if not got.wait(2.0):
                raise RuntimeError("raw pong did not answer")
            if i >= warmup:
                out.append(time.perf_counter() - t0)
        return out


async def ping_project(endpoint: str, kind: str, n: int, warmup: int) -> list[float]:
    msg_type = Frame if kind == "frame" else ActionCommand
    async with open_transport(NetworkSettings(connect=[endpoint], session_id="bench"), "ping") as t:
        pub = t.publisher(PING, reliable=True)
        sub = t.subscribe(PONG, msg_type, policy="fifo")
        await asyncio.sleep(0.5)
        out = []
        for i in range(n + warmup):
            msg = make_msg(kind, i)
            t0 = time.perf_counter()
            pub.put(msg)
            back = await sub.get(timeout=2.0)
            if i >= warmup:
                out.append(time.perf_counter() - t0)
            assert back.seq == i if kind == "frame" else back.command_id == i
        return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e6, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--pong", choices=["raw", "project"], help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.pong:
        (pong_raw if a.pong == "raw" else pong_project)(a.endpoint)
        return 0

    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "-q", "router", "--listen", endpoint],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    router.stdout.readline()
    results: dict[tuple[str, str], list[float]] = {}
    try:
        # Interleave raw and project runs (twice each) so machine noise hits both alike.
        for _rep in range(2):
            for mode in ("raw", "project"):
                pong = subprocess.Popen(
                    [sys.executable, __file__, "--pong", mode, "--endpoint", endpoint],
                    cwd=ROOT,
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                )
                assert "PONG READY" in pong.stdout.readline()
                try:
                    for kind in ("command", "frame"):
                        if mode == "raw":
                            r = ping_raw(endpoint, kind, a.n, a.warmup)
                        else:
                            r = run_loop(ping_project(endpoint, kind, a.n, a.warmup))
                        results.setdefault((mode, kind), []).extend(r)
                finally:
                    pong.stdin.close()
                    pong.wait(5)
    finally:
        router.terminate()
        router.wait(5)

    print(f"round trip through router, {a.n}x2 samples each (us)        p50      p99")
    for kind, label, target in (("command", "ActionCommand (~120 B)", 1.5), ("frame", "Frame (40 KB)", 1.3)):
        raw, proj = results[("raw", kind)], results[("project", kind)]
        ratio = statistics.median(proj) / statistics.median(raw)
        print(f"  {label:24s} raw zenoh-python   {pct(raw, 50):8.0f} {pct(raw, 99):8.0f}")
        print(
            f"  {label:24s} project transport  {pct(proj, 50):8.0f} {pct(proj, 99):8.0f}"
            f"   p50 ratio {ratio:.2f}x (target <= {target}x) {'OK' if ratio <= target else 'MISSED'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
