"""A recording client for the namespace tests: joins the router from its own host and prints
what it receives on one or more sessions as JSON lines, with its receive time.

    python -m tests.deploy.observer --connect tcp/10.77.0.1:7447 --session default [--session b]

It runs in a namespace of its own (the test process stays in the machine's namespace, whose
addresses are not on the bridge), so it is a process the test reads line by line
(tests/deploy/fleet.py: Recording). One line per message:

    {"k": "obs",   "s": session, "rx": t, "seq", "ft", "truth"}
    {"k": "rec",   "s", "rx", "seq", "ft", "t", "label", "fsm", "action", "reason", "fill"}
    {"k": "state", "s", "rx", "t", "mode", "ex", "st", "pos", "lc": last command id, "c": counters}
    {"k": "cmd",   "s", "rx", "id", "action", "issued", "ttl", "reason"}
    {"k": "hb",    "s", "rx", "service", "status"}
    {"k": "peers", "s", "rx", "peers": [...]}           on every change
    {"k": "ready"}                                      once every session is subscribed
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time

from shared import keys
from shared.schemas import ActionCommand, Heartbeat, Observation, Recognition, RobotState
from shared.settings import NetworkSettings
from shared.transport import Transport, open_transport

SERVICES = ("robot", "recognizer", "operator")


def _emit(line: dict) -> None:
    sys.stdout.write(json.dumps(line, separators=(",", ":")) + "\n")


def _lines(session: str, kind: str, msgs: list, rx: float) -> None:
    for m in msgs:
        if kind == "obs":
            _emit({"k": "obs", "s": session, "rx": rx, "seq": m.seq, "ft": m.frame_time, "truth": m.truth})
        elif kind == "rec":
            _emit(
                {
                    "k": "rec",
                    "s": session,
                    "rx": rx,
                    "seq": m.seq,
                    "ft": m.frame_time,
                    "t": m.time,
                    "label": m.label,
                    "fsm": m.fsm_state,
                    "action": m.fsm_action,
                    "reason": m.fsm_reason,
                    "fill": m.window_fill,
                }
            )
        elif kind == "state":
            _emit(
                {
                    "k": "state",
                    "s": session,
                    "rx": rx,
                    "t": m.time,
                    "mode": m.mode,
                    "ex": m.executing,
                    "st": m.started_time,
                    "pos": [float(v) for v in m.endpoint_position],
                    "lc": m.last_command_id,
                    "c": m.counters,
                }
            )
        elif kind == "cmd":
            _emit(
                {
                    "k": "cmd",
                    "s": session,
                    "rx": rx,
                    "id": m.command_id,
                    "action": m.action,
                    "issued": m.issued_time,
                    "ttl": m.ttl_s,
                    "reason": m.reason,
                }
            )
        else:
            _emit({"k": "hb", "s": session, "rx": rx, "service": m.service, "status": m.status})


async def _watch(connect: list[str], session: str, started: asyncio.Event, stop: asyncio.Event) -> None:
    net = NetworkSettings(connect=connect, session_id=session)
    async with open_transport(net, "observer", alive=False) as t:

        def changed(_service: str, _alive: bool) -> None:
            _emit({"k": "peers", "s": session, "rx": time.time(), "peers": sorted(t.peers)})

        t.watch_peers(changed)
        subs = _subscribe(t)
        started.set()
        while not stop.is_set():
            rx = time.time()
            for kind, sub in subs:
                _lines(session, kind, sub.drain(), rx)
            sys.stdout.flush()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.02)


def _subscribe(t: Transport) -> list[tuple[str, object]]:
    big = {"policy": "fifo", "maxsize": 100_000}
    subs: list[tuple[str, object]] = [
        ("obs", t.subscribe(keys.OBSERVATION, Observation, **big)),
        ("rec", t.subscribe(keys.RECOGNITION, Recognition, **big)),
        ("state", t.subscribe(keys.STATE, RobotState, **big)),
        ("cmd", t.subscribe(keys.COMMAND, ActionCommand, **big)),
    ]
    for service in SERVICES:
        subs.append(("hb", t.subscribe(keys.HEARTBEAT.format(service=service), Heartbeat, **big)))
    return subs


async def _main(args: argparse.Namespace) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    events = [asyncio.Event() for _ in args.session]
    tasks = [
        asyncio.create_task(_watch(args.connect, s, e, stop))
        for s, e in zip(args.session, events, strict=True)
    ]
    for e in events:
        await e.wait()
    _emit({"k": "ready"})
    sys.stdout.flush()
    await asyncio.gather(*tasks)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", action="append", required=True, help="router endpoint")
    p.add_argument("--session", action="append", required=True, help="session id to record (repeatable)")
    asyncio.run(_main(p.parse_args()))


if __name__ == "__main__":
    main()
