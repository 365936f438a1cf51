"""A minimal service built on shared.service, for the multi-process transport tests.

python tests/shared/peer.py sink   --connect tcp/127.0.0.1:7447 --session-id t
python tests/shared/peer.py source --connect ... --count 200 --rate 200
python tests/shared/peer.py idle   --connect ... --name robot --duplicates refuse
"""

from __future__ import annotations

import argparse
import sys
import time

from shared.logs import setup_logging
from shared.schemas import Heartbeat
from shared.service import ServiceContext, run_service
from shared.settings import NetworkSettings

STREAM = "test/data"


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["sink", "source", "idle"])
    p.add_argument("--connect", required=True)
    p.add_argument("--session-id", default="t")
    p.add_argument("--name", default=None)
    p.add_argument("--count", type=int, default=100)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--duplicates", choices=["allow", "warn", "refuse"], default="allow")
    p.add_argument("--why", default="", help="duplicates_why: the service's words for the messages")
    a = p.parse_args()
    setup_logging()
    net = NetworkSettings(connect=[a.connect], session_id=a.session_id, heartbeat_hz=5.0)
    name = a.name or a.role

    async def body(ctx: ServiceContext) -> None:
        t = ctx.transport
        if a.role == "sink":
            sub = t.subscribe(STREAM, Heartbeat, policy="fifo")
            print("READY", flush=True)
            while not ctx.stop.is_set():
                try:
                    msg = await sub.get(timeout=0.2)
                except TimeoutError:
                    continue
                ctx.counters["bad"] = sub.bad
                print(f"GOT {msg.seq} bad={sub.bad}", flush=True)
        elif a.role == "source":
            pub = t.publisher(STREAM, reliable=True)
            while "sink" not in t.peers and not ctx.stop.is_set():
                await ctx.sleep(0.05)
            await ctx.sleep(0.2)
            print("START", flush=True)
            for i in range(a.count):
                pub.put(
                    Heartbeat(
                        session=t.session_id, service=name, pid=0, seq=i, time=time.time(), started_time=0
                    )
                )
                if await ctx.sleep(1.0 / a.rate):
                    break
            print(f"SENT {a.count}", flush=True)
            await ctx.stop.wait()
        else:
            print("READY", flush=True)
            await ctx.stop.wait()

    return run_service(name, net, body, duplicates=a.duplicates, duplicates_why=a.why)


if __name__ == "__main__":
    sys.exit(main())
