"""Round-trip latency through the project's transport against raw zenoh-python, same topology.

    .venv/bin/python bench/transport.py [--n 4000] [--rounds 20] [--warmup 200]

Topology for all: an embedded router process, one "pong" process per path and this "ping"
process, all clients of the router on loopback; each path has its own pair of keys. The raw
path puts and receives bytes with zenoh callbacks and a threading.Event. The project paths
encode, publish, route, decode and validate on both ends, and the ping side always takes the
answer as an asyncio consumer (`Subscription.get`, on uvloop via run_loop, as the services do).
They differ in the pong relay (and the last in its links):

  project           relays from a callback subscription (`Transport.on_message`): decode,
                    validate, encode and publish on zenoh's callback thread, no event loop;
  project-asyncio   relays from an asyncio `subscribe` loop, the style every service uses
                    today, so it pays the cross-thread wake-up to the event loop on both ends.
  project-tls       `project` through a second router in secure mode (docs/protocol.md,
                    Security: mutual TLS, the ACL), certificates made for the run: the ping
                    presents the recognizer's and puts on robot/command, the pong the robot's
                    and answers on robot/state, keys the ACL lets each of them use.

The three paths run in short alternating chunks (`--rounds`, order rotated each round) so the
load of a shared machine hits them alike. Prints p50/p99 in microseconds and the p50 ratio
project/raw (the targets apply to `project`), and project-tls/project: what TLS and the ACL add.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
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

from shared.codec import encode  # noqa: E402
from shared.schemas import ActionCommand, Frame  # noqa: E402
from shared.service import run_loop  # noqa: E402
from shared.settings import NetworkSettings  # noqa: E402
from shared.transport import open_transport, zenoh_config  # noqa: E402

MODES = ("raw", "project", "project-asyncio", "project-tls")
KINDS = (("command", "ActionCommand (~150 B)", 1.5), ("frame", "Frame (40 KB)", 1.3))
PAYLOAD_40K = os.urandom(40_000)


def ping_key(mode: str) -> str:
    return "robot/command" if mode == "project-tls" else f"bench/ping/{mode}"


def pong_key(mode: str) -> str:
    return "robot/state" if mode == "project-tls" else f"bench/pong/{mode}"


def make_msg(kind: str, i: int):
    if kind == "frame":
        return Frame(
            session="bench", seq=i, capture_time=time.time(), width=640, height=480, data=PAYLOAD_40K
        )
    return ActionCommand(session="bench", command_id=i, action="cut", issued_time=time.time())


# ------------------------------------------------------------------------------------- pong side
def pong_raw(endpoint: str) -> None:
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        pub = s.declare_publisher(
            f"teleop/bench/{pong_key('raw')}", express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        s.declare_subscriber(
            f"teleop/bench/{ping_key('raw')}", lambda sample: pub.put(sample.payload.to_bytes())
        )
        print("PONG READY", flush=True)
        sys.stdin.read()


def pong_project(endpoint: str, tls_dir: str | None = None) -> None:
    mode = "project-tls" if tls_dir else "project"
    secure = {"tls_dir": tls_dir, "tls_identity": "robot"} if tls_dir else {}

    async def main() -> None:
        net = NetworkSettings(connect=[endpoint], session_id="bench", **secure)
        async with open_transport(net, "pong", alive=not tls_dir) as t:
            pub = t.publisher(pong_key(mode), reliable=True)
            t.on_message(ping_key(mode), None, pub.put)  # any schema: frames and commands
            print("PONG READY", flush=True)
            await asyncio.to_thread(sys.stdin.read)

    run_loop(main())


def pong_project_asyncio(endpoint: str) -> None:
    async def main() -> None:
        net = NetworkSettings(connect=[endpoint], session_id="bench")
        async with open_transport(net, "pong-asyncio") as t:
            pub = t.publisher(pong_key("project-asyncio"), reliable=True)
            sub = t.subscribe(ping_key("project-asyncio"), None, policy="fifo")  # any schema
            print("PONG READY", flush=True)
            waiter = asyncio.create_task(asyncio.to_thread(sys.stdin.read))

            async def relay() -> None:
                async for msg in sub:
                    pub.put(msg)

            task = asyncio.create_task(relay())
            await waiter
            task.cancel()

    run_loop(main())


PONGS = {
    "raw": pong_raw,
    "project": pong_project,
    "project-asyncio": pong_project_asyncio,
    "project-tls": pong_project,
}


# ------------------------------------------------------------------------------------- ping side
class RawPing:
    """Raw zenoh-python: precomputed payload, callback subscriber, threading.Event."""

    def __init__(self, session: zenoh.Session) -> None:
        self.got = threading.Event()
        self.pub = session.declare_publisher(
            f"teleop/bench/{ping_key('raw')}", express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.sub = session.declare_subscriber(
            f"teleop/bench/{pong_key('raw')}", lambda sample: (sample.payload.to_bytes(), self.got.set())
        )
        self.payloads = {kind: encode(make_msg(kind, 0)) for kind, _, _ in KINDS}

    def run(self, kind: str, n: int) -> list[float]:
        payload, got, pub = self.payloads[kind], self.got, self.pub
        out = []
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if not got.wait(2.0):
                raise RuntimeError("raw pong did not answer")
            out.append(time.perf_counter() - t0)
        return out


class ProjectPing:
    """The project's transport: typed publisher, asyncio subscription, validated messages."""

    def __init__(self, t, mode: str) -> None:
        self.pub = t.publisher(ping_key(mode), reliable=True)
        self.sub = t.subscribe(pong_key(mode), None, policy="fifo")  # one queue for both kinds
        self.i = 0

    async def run(self, kind: str, n: int) -> list[float]:
        msg_type = Frame if kind == "frame" else ActionCommand
        out = []
        for _ in range(n):
            self.i += 1
            msg = make_msg(kind, self.i)
            t0 = time.perf_counter()
            self.pub.put(msg)
            back = await self.sub.get(timeout=2.0)
            out.append(time.perf_counter() - t0)
            assert type(back) is msg_type and (back.seq if kind == "frame" else back.command_id) == self.i
        return out


async def ping_all(
    endpoint: str, tls_endpoint: str, tls_dir: str, n: int, rounds: int, warmup: int
) -> dict[tuple[str, str], list[float]]:
    net = NetworkSettings(connect=[endpoint], session_id="bench")
    net_tls = NetworkSettings(
        connect=[tls_endpoint], session_id="bench", tls_dir=tls_dir, tls_identity="recognizer"
    )
    results: dict[tuple[str, str], list[float]] = {(m, k): [] for m in MODES for k, _, _ in KINDS}
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as raw_session:
        async with open_transport(net, "ping") as t, open_transport(net_tls, "ping", alive=False) as t_tls:
            runners = {"raw": RawPing(raw_session)}
            runners.update({m: ProjectPing(t_tls if m == "project-tls" else t, m) for m in MODES[1:]})
            await asyncio.sleep(0.5)

            async def run(mode: str, kind: str, count: int) -> list[float]:
                r = runners[mode]
                # The raw ping blocks this thread on its Event while the event loop sits idle.
                return r.run(kind, count) if mode == "raw" else await r.run(kind, count)

            for mode in MODES:
                for kind, _, _ in KINDS:
                    await run(mode, kind, warmup)
            per_round = max(1, n // rounds)
            for r in range(rounds):
                order = MODES[r % len(MODES) :] + MODES[: r % len(MODES)]
                for kind, _, _ in KINDS:
                    for mode in order:
                        await run(mode, kind, 10)  # re-warm after the other paths ran
                        results[(mode, kind)].extend(await run(mode, kind, per_round))
    return results


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e6, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=4000, help="timed round trips per path and message")
    ap.add_argument("--rounds", type=int, default=20, help="chunks the paths alternate in")
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--pong", choices=list(PONGS), help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--tls-dir", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.pong:
        if a.pong == "project-tls":
            pong_project(a.endpoint, a.tls_dir)
        else:
            PONGS[a.pong](a.endpoint)
        return 0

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
    from shared.tls import make_certs

    certs = tempfile.TemporaryDirectory(prefix="bench-transport-certs-")
    make_certs(Path(certs.name), days=1)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        tls_endpoint = f"tls/127.0.0.1:{sock.getsockname()[1]}"
    tls_router = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "-q",
            "router",
            "--listen",
            tls_endpoint,
            "--tls-dir",
            certs.name,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    tls_router.stdout.readline()
    pongs = []
    try:
        for mode in MODES:
            ep = tls_endpoint if mode == "project-tls" else endpoint
            pong = subprocess.Popen(
                [sys.executable, __file__, "--pong", mode, "--endpoint", ep, "--tls-dir", certs.name],
                cwd=ROOT,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            pongs.append(pong)
            assert "PONG READY" in pong.stdout.readline()
        results = run_loop(ping_all(endpoint, tls_endpoint, certs.name, a.n, a.rounds, a.warmup))
    finally:
        for pong in pongs:
            pong.stdin.close()
            pong.wait(5)
        for r in (router, tls_router):
            r.terminate()
            r.wait(5)
        certs.cleanup()

    n = len(results[("raw", "command")])
    print(f"round trip through router, {n} samples each in {a.rounds} alternating chunks (us)   p50      p99")
    for kind, label, target in KINDS:
        raw = results[("raw", kind)]
        print(f"  {label:24s} raw zenoh-python   {pct(raw, 50):8.0f} {pct(raw, 99):8.0f}")
        for mode in MODES[1:]:
            proj = results[(mode, kind)]
            ratio = statistics.median(proj) / statistics.median(raw)
            verdict = (
                f"(target <= {target}x) {'OK' if ratio <= target else 'MISSED'}" if mode == "project" else ""
            )
            print(
                f"  {label:24s} {mode:18s} {pct(proj, 50):8.0f} {pct(proj, 99):8.0f}"
                f"   p50 ratio {ratio:.2f}x {verdict}"
            )
        tls = statistics.median(results[("project-tls", kind)]) / statistics.median(
            results[("project", kind)]
        )
        print(f"  {label:24s} TLS + ACL over TCP (project-tls / project) p50 ratio {tls:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
