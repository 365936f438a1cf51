"""Where a 40 KB Frame's round trip spends its time: the project path stage by stage, next to raw.

    .venv/bin/python bench/transport_stages.py [--n 3000] [--warmup 200]

bench/transport.py measures the ratio the issue sets (project transport / raw zenoh-python);
this one says what the difference is made of. Same topology (an embedded router process, a pong
process, this ping process, all clients on loopback), and each process stamps every stage with
`time.perf_counter` (CLOCK_MONOTONIC, one clock for all processes of the machine), so the legs
between processes are measured too. The project path is written out here with the project's own
pieces (`shared.codec.encode` / `decode`, zenoh's per-subscription callback thread as
`shared.transport` declares it, `call_soon_threadsafe` into an asyncio loop on uvloop) rather
than through `Transport`, so that each stage can be timed; bench/transport.py times the real
class. Medians over the round trips, in microseconds.

What it shows on this machine: the codec alone (two encodes, two decodes with validation, ~45-
55 us) is more than the 30 % of a ~150 us raw round trip the frame target allows, because each
step runs with cold caches after the wait for the network (a 40 KB decode takes ~4 us in a hot
loop and ~20 us here).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from shared.codec import decode, encode  # noqa: E402
from shared.schemas import Frame  # noqa: E402
from shared.service import run_loop  # noqa: E402
from shared.transport import zenoh_config  # noqa: E402

PAYLOAD_40K = os.urandom(40_000)
clock = time.perf_counter
BLOCK = zenoh.CongestionControl.BLOCK


def frame(seq: int) -> Frame:
    return Frame(session="bench", seq=seq, capture_time=time.time(), width=640, height=480, data=PAYLOAD_40K)


# ------------------------------------------------------------------------------------- pong side
def pong(endpoint: str, mode: str, out: str) -> None:
    """Echo pings on `mode`'s keys until stdin closes, then write the stage stamps to `out`."""
    stamps: list[tuple[float, ...]] = []
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        pub = s.declare_publisher(f"stages/pong/{mode}", express=True, congestion_control=BLOCK)
        if mode == "raw":

            def on_ping(sample: zenoh.Sample) -> None:
                t0 = clock()
                payload = sample.payload.to_bytes()
                t1 = clock()
                pub.put(payload)
                stamps.append((t0, t1, t1, clock()))

            s.declare_subscriber(f"stages/ping/{mode}", on_ping)
        else:

            def on_ping(sample: zenoh.Sample) -> None:
                t0 = clock()
                msg = decode(sample.payload.to_bytes(), Frame)
                t1 = clock()
                payload = encode(msg)
                t2 = clock()
                pub.put(payload)
                stamps.append((t0, t1, t2, clock()))

            s.declare_subscriber(f"stages/ping/{mode}", zenoh.handlers.Callback(on_ping, indirect=True))
        print("PONG READY", flush=True)
        sys.stdin.read()
    Path(out).write_text(json.dumps(stamps))


# ------------------------------------------------------------------------------------- ping side
def ping_raw(s: zenoh.Session, n: int) -> list[tuple[float, ...]]:
    got = threading.Event()
    seen: list[float] = []

    def on_pong(sample: zenoh.Sample) -> None:
        t = clock()
        sample.payload.to_bytes()
        seen.append(t)
        got.set()

    pub = s.declare_publisher("stages/ping/raw", express=True, congestion_control=BLOCK)
    s.declare_subscriber("stages/pong/raw", on_pong)
    payload = encode(frame(0))
    time.sleep(0.5)
    out = []
    for _ in range(n):
        got.clear()
        t0 = clock()
        pub.put(payload)
        t1 = clock()
        if not got.wait(2.0):
            raise RuntimeError("raw pong did not answer")
        out.append((t0, t1, seen[-1], clock()))
    return out


async def ping_project(s: zenoh.Session, n: int) -> list[tuple[float, ...]]:
    loop = asyncio.get_running_loop()
    box: dict[str, asyncio.Future] = {}
    got: list[tuple[float, float, float]] = []

    def on_loop(msg: Frame, t_cb: float, t_dec: float) -> None:
        got.append((t_cb, t_dec, clock()))
        box["fut"].set_result(msg)

    def on_pong(sample: zenoh.Sample) -> None:  # zenoh's callback thread, as in shared.transport
        t = clock()
        msg = decode(sample.payload.to_bytes(), Frame)
        loop.call_soon_threadsafe(on_loop, msg, t, clock())

    pub = s.declare_publisher("stages/ping/project", express=True, congestion_control=BLOCK)
    s.declare_subscriber("stages/pong/project", zenoh.handlers.Callback(on_pong, indirect=True))
    await asyncio.sleep(0.5)
    out = []
    for i in range(n):
        msg = frame(i)
        box["fut"] = loop.create_future()
        t0 = clock()
        payload = encode(msg)
        t1 = clock()
        pub.put(payload)
        t2 = clock()
        back = await asyncio.wait_for(box["fut"], 2.0)
        assert back.seq == i
        out.append((t0, t1, t2, *got[-1], clock()))
    return out


def us(values: list[float]) -> float:
    return float(np.median(values)) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=3000, help="timed round trips per path")
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--pong", choices=["raw", "project"], help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.pong:
        pong(a.endpoint, a.pong, a.out)
        return 0

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    tmp = Path(tempfile.mkdtemp(prefix="transport_stages_"))
    router = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "-q", "router", "--listen", endpoint],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    pongs: dict[str, subprocess.Popen] = {}
    try:
        router.stdout.readline()
        for mode in ("raw", "project"):
            pongs[mode] = subprocess.Popen(
                [sys.executable, __file__, "--pong", mode, "--endpoint", endpoint, "--out", str(tmp / mode)],
                cwd=ROOT,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            assert "PONG READY" in pongs[mode].stdout.readline()
        total = a.n + a.warmup
        with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
            raw = ping_raw(s, total)[a.warmup :]
            proj = run_loop(ping_project(s, total))[a.warmup :]
    finally:
        for p in pongs.values():
            p.stdin.close()
            p.wait(10)
        router.terminate()
        router.wait(5)
    pr = json.loads((tmp / "raw").read_text())[a.warmup :]
    pp = json.loads((tmp / "project").read_text())[a.warmup :]

    # raw ping: t0 put t1 | pong: cb copy put-done | ping: cb t3;  project: t0 enc t1 put t2 | ...
    rows_raw = [
        ("ping: put", us([p[1] - p[0] for p in raw])),
        ("leg to pong (router)", us([q[0] - p[1] for p, q in zip(raw, pr, strict=True)])),
        ("pong: to_bytes", us([q[1] - q[0] for q in pr])),
        ("pong: put", us([q[3] - q[1] for q in pr])),
        ("leg back to ping", us([p[2] - q[3] for p, q in zip(raw, pr, strict=True)])),
        ("ping: wake the waiting thread", us([p[3] - p[2] for p in raw])),
    ]
    rows_proj = [
        ("ping: encode", us([p[1] - p[0] for p in proj])),
        ("ping: put", us([p[2] - p[1] for p in proj])),
        ("leg to pong (router)", us([q[0] - p[2] for p, q in zip(proj, pp, strict=True)])),
        ("pong: decode + validate", us([q[1] - q[0] for q in pp])),
        ("pong: encode", us([q[2] - q[1] for q in pp])),
        ("pong: put", us([q[3] - q[2] for q in pp])),
        ("leg back to ping", us([p[3] - q[3] for p, q in zip(proj, pp, strict=True)])),
        ("ping: decode + validate", us([p[4] - p[3] for p in proj])),
        ("ping: hand-off to asyncio", us([p[6] - p[4] for p in proj])),
    ]
    t_raw = us([p[3] - p[0] for p in raw])
    t_proj = us([p[6] - p[0] for p in proj])
    codec = sum(v for k, v in rows_proj if "code" in k)
    print(f"40 KB Frame round trip by stage, median of {len(raw)} (us)")
    print("  raw zenoh-python")
    for name, v in rows_raw:
        print(f"    {name:32s} {v:7.0f}")
    print(f"    {'total':32s} {t_raw:7.0f}")
    print("  project path")
    for name, v in rows_proj:
        print(f"    {name:32s} {v:7.0f}")
    print(f"    {'total':32s} {t_proj:7.0f}   ratio {t_proj / t_raw:.2f}x")
    print(
        f"  codec (2 encodes + 2 decodes) {codec:.0f} us = {100 * codec / t_raw:.0f} % of the raw round trip "
        f"(the 1.3x target leaves {0.3 * t_raw:.0f} us for everything the project adds)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
