"""Hostile inputs at scale against a running system on loopback: nothing crashes, nothing moves.

    .venv/bin/python bench/fuzz.py                         # 10^5 messages, router + robot + recognizer + operator
    .venv/bin/python bench/fuzz.py --count 300 --services robot     # the suite's smoke run

Starts an embedded router and the services (real processes: `teleop robot`, `teleop recognizer`,
`teleop operator --source synthetic --script idle:... --console`, all on session `fuzz`), then
sends `--count` hostile payloads, spread over every key a running service subscribes to
(and `robot/api` queries): random bytes, truncated and bit-flipped valid messages, other
schemas, wrong field types, missing and extra fields, extreme numbers, msgpack bombs, wrong
sessions, and payloads over their schema's size limit. Each payload is classified here with the
project's own decoder first: `expect_bad` is how many a correct receiver must count as bad.
Valid-looking mutations are only sent where they cannot act: commands are stamped an hour ago
(stale) unless they name another session, and the keys a service trusts for liveness
(`status/*`, `robot/state`, which a valid impostor could legitimately affect in plain mode;
the secure mode's ACL keeps those keys to their owners) get invalid payloads only.

Per key it prints: sent, expect_bad, counted bad by each receiver (its Heartbeat's `<stream>_bad`
or `bad_requests`), and at the end crashes (a service that exited or stopped beating), robot motions (RobotStates
executing a trajectory, or joints moved > 1 mrad), and each service's RSS before and after (and
every 5 s). "Before" is after `--warmup` payloads from the same sending session: each new
session that sends fragmented (> 64 KB) payloads costs zenoh in the router and in every
receiver ~16 MB that closing it does not return, a cost of the session, not of the payloads.
Exit 0 when there were no crashes and no motions, 1 otherwise.
Sending is bounded by `--count` and `--max-s`; congestion control BLOCK, so nothing is lost
between here and the receivers and counts can be compared exactly.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402
import psutil  # noqa: E402
import zenoh  # noqa: E402

from shared import keys  # noqa: E402
from shared.codec import CodecError, decode, encode  # noqa: E402
from shared.schemas import (  # noqa: E402
    ActionCommand,
    CameraFrame,
    Frame,
    Heartbeat,
    Message,
    Observation,
    Recognition,
    Request,
    RobotState,
)
from shared.transport import zenoh_config  # noqa: E402

SESSION = "fuzz"
SERVICES = ("robot", "recognizer", "operator")
#: key -> (message type, receivers and their counter, may valid-looking mutations be sent, weight)
TARGETS: dict[str, tuple[type[Message], dict[str, str], bool, float]] = {
    keys.COMMAND: (ActionCommand, {"robot": "robot_command_bad"}, True, 3),
    keys.OPERATOR_CONTROL: (ActionCommand, {"robot": "operator_control_bad"}, True, 2),
    keys.ROBOT_API: (Request, {"robot": "bad_requests"}, True, 0.5),
    "status/recognizer": (
        Heartbeat,
        {"robot": "status_recognizer_bad", "recognizer": "status_recognizer_bad", "operator": "status_*_bad"},
        False,
        1,
    ),
    "status/robot": (Heartbeat, {"robot": "status_robot_bad", "operator": "status_*_bad"}, False, 1),
    "status/operator": (Heartbeat, {"operator": "status_*_bad"}, False, 1),
    keys.FRAME: (Frame, {"recognizer": "operator_frame_bad", "operator": "operator_frame_bad"}, True, 1.5),
    keys.OBSERVATION: (
        Observation,
        {"recognizer": "operator_observation_bad", "operator": "operator_observation_bad"},
        True,
        2,
    ),
    keys.RECOGNITION: (Recognition, {"operator": "recognizer_recognition_bad"}, True, 1),
    keys.STATE: (RobotState, {"operator": "robot_state_bad"}, False, 1),
    keys.CAMERA: (CameraFrame, {"operator": "robot_camera_bad"}, True, 1),
}
HOSTILE_VALUES: list[Any] = [
    "7", True, None, [], {}, 2**64 - 1, -(2**63), -1, 1e308, -1e308, float("nan"), float("inf"),
    b"\x00" * 10, "x" * 1000, [[[[[[[[[[[]]]]]]]]]]], {"dtype": "<f4", "shape": [10**9], "data": b""},
    {"dtype": "<f4", "shape": [2**62, 2**62], "data": b""}, {"dtype": "object", "shape": [1], "data": b"x"},
]  # fmt: skip
EXTREMES: list[Any] = [
    0,
    -1,
    2**63 - 1,
    2**64 - 1,
    -(2**63),
    1e308,
    -1e308,
    5e-324,
    float("nan"),
    float("inf"),
]


def _jpeg() -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return buf.tobytes()


def base_message(msg_type: type[Message], session: str, fresh: bool) -> Message:
    """A valid message of `msg_type`; commands are stale (an hour old) unless `fresh`."""
    now = time.time()
    if msg_type is ActionCommand:
        return ActionCommand(
            session=session,
            command_id=random.randrange(10**6),
            action=random.choice(["cut", "stab", "flip", "push", "stop", "resume"]),
            issued_time=now if fresh else now - 3600,
            ttl_s=1.0,
            origin=random.choice(["recognizer", "operator", "client"]),
            epoch=int(now * 1000) + 10**6,
        )
    if msg_type is Frame:
        return Frame(session=session, seq=1, capture_time=now, width=64, height=48, data=JPEG)
    if msg_type is Observation:
        nodes = np.random.default_rng().random((8, 2), dtype=np.float32)
        return Observation(session=session, seq=1, frame_time=now, nodes=nodes, source="synthetic")
    if msg_type is Recognition:
        return Recognition(
            session=session, seq=1, frame_time=now, time=now, classes=["cut", "stab", "flip", "push"],
            probabilities=np.full(4, 0.25, np.float32), label="cut", confidence=0.9, window_fill=1.0,
            window_size=40,
        )  # fmt: skip
    if msg_type is RobotState:
        z7 = np.zeros(7)
        return RobotState(
            session=session, time=now, joint_names=[f"right_j{i}" for i in range(7)], positions=z7,
            velocities=z7, endpoint_position=np.zeros(3), endpoint_orientation=np.array([0, 0, 0, 1.0]),
        )  # fmt: skip
    if msg_type is CameraFrame:
        return CameraFrame(session=session, seq=1, time=now, width=64, height=48, data=JPEG)
    if msg_type is Heartbeat:
        return Heartbeat(session=session, service="robot", pid=1, seq=1, time=now, started_time=now + 10**6)
    if msg_type is Request:
        method = random.choice(
            ["joint_names", "move_to_joint_positions", "set_joint_positions", "send_trajectory"]
        )
        bad_args = random.choice(
            [{"positions": {"right_j0": 1e308}}, {"positions": {"right_j0": float("nan")}}, {"timeout": -1},
             {"trajectory": [{"joint_angles": [1e308] * 7}]}, {"positions": {"right_j9": 0.1}}, {}]
        )  # fmt: skip
        return Request(session=session, method=method, args=bad_args if method != "joint_names" else {})
    raise AssertionError(msg_type)


JPEG = b""
#: msgpack bombs under the small limit: tens of thousands of objects in a few tens of KB.
BOMBS = [
    msgpack.packb([{}] * 30_000),
    msgpack.packb([[]] * 60_000),
    msgpack.packb({str(i): [] for i in range(10_000)}),
    msgpack.packb({"schema": "teleop.ActionCommand/1", "session": SESSION, "reason": [[]] * 20_000}),
]
CATEGORIES = (
    "random", "truncated", "bitflip", "other_schema", "wrong_type", "missing_field", "extra_field",
    "extreme", "bomb", "wrong_session", "oversized", "fresh_string",
)  # fmt: skip
#: Relative frequency of each category: payloads over the limit (up to 4 MiB each) and msgpack
#: bombs (30k objects) are rarer, so 10^5 payloads stay a few hundred MB of traffic.
WEIGHTS = (10, 10, 14, 6, 12, 6, 6, 10, 1, 6, 0.4, 6)


def _as_dict(msg: Message) -> dict[str, Any]:
    return msgpack.unpackb(encode(msg), raw=False)


def mutate(category: str, msg_type: type[Message]) -> bytes:
    """One hostile payload of `category` for a key that expects `msg_type`."""
    valid = encode(base_message(msg_type, SESSION, fresh=False))
    if category == "random":
        return os.urandom(random.choice([0, 1, 2, 8, 64, 512, 4096]))
    if category == "truncated":
        return valid[: random.randrange(len(valid))]
    if category == "bitflip":
        buf = bytearray(valid)
        for _ in range(random.randint(1, 8)):
            buf[random.randrange(len(buf))] ^= 1 << random.randrange(8)
        return bytes(buf)
    if category == "other_schema":
        other = random.choice([t for t in {v[0] for v in TARGETS.values()} if t is not msg_type])
        return encode(base_message(other, SESSION, fresh=False))
    d = _as_dict(base_message(msg_type, SESSION, fresh=False))
    fields = [k for k in d if k != "schema"]
    if category == "wrong_type":
        d[random.choice(fields)] = random.choice(HOSTILE_VALUES)
    elif category == "missing_field":
        del d[random.choice([*fields, "schema"])]
    elif category == "extra_field":
        d[random.choice(["zzz", "Session", "schema_", "\x00"])] = random.choice(HOSTILE_VALUES)
    elif category == "extreme":
        numeric = [k for k in fields if isinstance(d[k], int | float) and not isinstance(d[k], bool)]
        for k in random.sample(numeric, k=min(len(numeric), random.randint(1, 3))):
            d[k] = random.choice(EXTREMES)
    elif category == "bomb":
        return random.choice(BOMBS)
    elif category == "wrong_session":
        d = _as_dict(base_message(msg_type, "other", fresh=True))
    elif category == "fresh_string":
        # a string field never seen before (a command's origin first): a receiver that keeps
        # state per distinct value (the robot's per-origin tracks did) grows with every payload
        strings = [k for k in fields if isinstance(d[k], str) and k != "session"]
        key = "origin" if "origin" in strings else random.choice(strings or ["zzz"])
        d[key] = f"fresh-{random.getrandbits(64):016x}"
    elif category == "oversized":
        return (
            os.urandom(msg_type.MAX_BYTES + 1)
            if msg_type.MAX_BYTES <= 1 << 20
            else b"\x00" * (msg_type.MAX_BYTES + 1)
        )
    return msgpack.packb(d, use_bin_type=True)


def locally_bad(payload: bytes, msg_type: type[Message]) -> bool:
    """What a correct receiver counts as bad: the project's decoder refuses it, or another session."""
    try:
        msg = decode(payload, msg_type)
    except CodecError:
        return True
    return msg.session != SESSION


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class System:
    """The router and the services as child processes, with their output in a log folder."""

    def __init__(self, services: tuple[str, ...], logs: Path) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.services = services
        self.logs = logs
        self.procs: dict[str, subprocess.Popen] = {}

    def _spawn(self, name: str, args: list[str]) -> None:
        out = open(self.logs / f"{name}.log", "w")  # noqa: SIM115 -- closed with the process
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "services.cli", *args],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )

    def start(self, timeout: float = 240) -> None:
        self._spawn("router", ["router", "--listen", self.endpoint])
        self._wait("router", "router ready", timeout)
        net = ["--connect", self.endpoint, "--session-id", SESSION]
        ready = {"robot": "robot ready", "recognizer": "recognizer ready", "operator": "operator console:"}
        for name in self.services:
            args = [name, *net]
            if name == "operator":  # an idle operator: nothing it sends asks the robot to move
                args += ["--source", "synthetic", "--script", "idle:3600", "--console", "--console-port", "0"]
            self._spawn(name, args)
        for name in self.services:
            self._wait(name, ready[name], timeout)

    def _wait(self, name: str, needle: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        path = self.logs / f"{name}.log"
        while time.monotonic() < deadline:
            if needle in path.read_text(errors="replace"):
                return
            if self.procs[name].poll() is not None:
                raise RuntimeError(f"{name} exited ({self.procs[name].returncode}): see {path}")
            time.sleep(0.2)
        raise TimeoutError(f"{name} not ready within {timeout:.0f} s: see {path}")

    def rss_mb(self) -> dict[str, float]:
        out = {}
        for name, p in self.procs.items():
            try:
                out[name] = psutil.Process(p.pid).memory_info().rss / 2**20
            except psutil.NoSuchProcess:
                out[name] = float("nan")
        return out

    def crashed(self) -> list[str]:
        return [f"{n} (rc {p.returncode})" for n, p in self.procs.items() if p.poll() is not None]

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class Watch:
    """Latest Heartbeat per service, and whether the robot moved (from its RobotStates)."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(zenoh_config("client", connect=[endpoint]))
        self.beats: dict[str, Heartbeat] = {}
        self.q0: np.ndarray | None = None
        self.max_dq = 0.0
        self.executing_states = 0
        self.states = 0
        self._lock = threading.Lock()
        remote = zenoh.Locality.REMOTE
        self.session.declare_subscriber(keys.key(SESSION, "status/*"), self._on_beat, allowed_origin=remote)
        self.session.declare_subscriber(keys.key(SESSION, keys.STATE), self._on_state, allowed_origin=remote)

    def _on_beat(self, sample: zenoh.Sample) -> None:
        try:
            hb = decode(sample.payload.to_bytes(), Heartbeat)
        except CodecError:
            return  # ours
        if hb.session != SESSION:
            return  # ours too: a valid Heartbeat naming another session
        with self._lock:
            self.beats[hb.service] = hb

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(sample.payload.to_bytes(), RobotState)
        except CodecError:
            return
        if st.session != SESSION:
            return  # ours: a valid state naming another session (the robot drops those too)
        with self._lock:
            self.states += 1
            if self.q0 is None:
                self.q0 = st.positions.copy()
            self.max_dq = max(self.max_dq, float(np.abs(st.positions - self.q0).max()))
            if st.executing is not None or st.mode == "executing":
                self.executing_states += 1

    def counters(self, service: str) -> dict[str, int]:
        with self._lock:
            hb = self.beats.get(service)
            return dict(hb.counters) if hb else {}

    def seq(self, service: str) -> int:
        with self._lock:
            hb = self.beats.get(service)
            return hb.seq if hb else -1

    def close(self) -> None:
        self.session.close()


#: the robot executor's counters the run reports beside the bad counts
EXECUTOR_COUNTERS = (
    "stale", "future", "duplicate", "out_of_order", "old_epoch", "bad_origin", "applied", "api_refused",
)  # fmt: skip


def reported(service: str, counters: dict[str, int]) -> dict[str, int]:
    """The counters of `service` this run reports: what it counted bad per key, and for the
    robot its executor's verdicts."""
    names = {
        ctr for _, receivers, _, _ in TARGETS.values() for svc, ctr in receivers.items() if svc == service
    }
    if service == "robot":
        names |= set(EXECUTOR_COUNTERS)
    return {n: counters.get(n, 0) for n in sorted(names)}


def plan(count: int, services: tuple[str, ...], only: tuple[str, ...] = ()) -> list[str]:
    """The keys to fuzz (those some running service reads), and how many payloads each gets."""
    live = {k: v for k, v in TARGETS.items() if any(r in services for r in v[1]) and (not only or k in only)}
    total = sum(v[3] for v in live.values())
    out: list[str] = []
    for k, v in live.items():
        out += [k] * max(1, round(count * v[3] / total))
    random.shuffle(out)
    return out[:count] if len(out) > count else out


def fuzz(
    session: zenoh.Session,
    order: list[str],
    max_s: float,
    progress: bool,
    settle_s: float = 5.5,
    on_tick: Any = None,
) -> dict[str, Counter[str]]:
    """Send `order`'s payloads from `session` (one session for the warm-up and the run: each
    new session that sends payloads over 64 KB, zenoh's fragments, costs the router and every
    receiver ~16 MB that closing it does not give back, docs/protocol.md Security)."""
    stats: dict[str, Counter[str]] = defaultdict(Counter)
    pubs = {
        k: session.declare_publisher(keys.key(SESSION, k), congestion_control=zenoh.CongestionControl.BLOCK)
        for k in set(order)
        if k != keys.ROBOT_API
    }
    replies: Counter[str] = Counter()
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:
        with lock:
            replies["answered" if reply.ok is not None else "errors"] += 1

    t0 = time.monotonic()
    last = t0
    try:
        for i, k in enumerate(order):
            msg_type, _, valid_ok, _ = TARGETS[k]
            for _ in range(50):  # a valid payload where none may be sent: draw again
                category = random.choices(CATEGORIES, WEIGHTS)[0]
                payload = mutate(category, msg_type)
                bad = locally_bad(payload, msg_type)
                if bad or valid_ok:
                    break
            else:
                continue
            if k == keys.ROBOT_API:
                session.get(keys.key(SESSION, k), on_reply, payload=payload, timeout=5.0)
                if i % 20 == 0:
                    time.sleep(0.002)  # queries are answered on the robot's loop: do not bury it
            else:
                pubs[k].put(payload)
            s = stats[k]
            s["sent"] += 1
            s["expect_bad"] += bad
            s[category] += 1
            now = time.monotonic()
            if now - t0 > max_s:
                print(f"stopped at the {max_s:.0f} s bound after {i + 1} payloads", flush=True)
                break
            if progress and now - last >= 5:
                last = now
                tick = on_tick() if on_tick is not None else ""
                print(f"  {i + 1}/{len(order)} sent ({(i + 1) / (now - t0):.0f}/s) {tick}", flush=True)
        stats["_"]["seconds"] = int(time.monotonic() - t0)
        deadline = time.monotonic() + settle_s  # queries time out at 5 s
        while time.monotonic() < deadline:
            with lock:
                if sum(replies.values()) >= stats[keys.ROBOT_API]["sent"]:
                    break
            time.sleep(0.05)
        with lock:
            stats[keys.ROBOT_API]["answered"] = replies["answered"]
    finally:
        for pub in pubs.values():
            pub.undeclare()
    return stats


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=100_000, help="hostile payloads to send (default 10^5)")
    ap.add_argument("--max-s", type=float, default=600.0, help="stop sending after this many seconds")
    ap.add_argument(
        "--services", default=",".join(SERVICES), help="which services to run (robot,recognizer,operator)"
    )
    ap.add_argument(
        "--keys", default="", help="fuzz only these keys (comma-separated streams, e.g. robot/command)"
    )
    ap.add_argument("--startup-s", type=float, default=240.0, help="how long the services may take to start")
    ap.add_argument(
        "--warmup",
        type=int,
        default=-1,
        help="hostile payloads sent before 'RSS before' is read (default: a tenth of --count, 50 to 10^4)",
    )
    ap.add_argument(
        "--sessions",
        type=int,
        default=1,
        help="send the run from this many zenoh sessions one after another (what a reconnecting"
        " sender costs the router and the receivers)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--logs", type=Path, default=ROOT / "runs" / "fuzz", help="folder for the services' logs")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()
    services = tuple(s for s in args.services.split(",") if s)
    unknown = sorted(set(services) - set(SERVICES))
    if unknown or not services or args.count <= 0 or not 1 <= args.sessions <= args.count:
        ap.error(
            f"--services must name some of {SERVICES}, --count be positive, --sessions 1 to --count"
            f" (got {args.services}, {args.count}, {args.sessions})"
        )
    only = tuple(k for k in args.keys.split(",") if k)
    if set(only) - set(TARGETS):
        ap.error(f"--keys: unknown {sorted(set(only) - set(TARGETS))}; keys are {sorted(TARGETS)}")
    random.seed(args.seed)
    global JPEG
    JPEG = _jpeg()
    args.logs.mkdir(parents=True, exist_ok=True)
    system = System(services, args.logs)
    print(f"starting router + {', '.join(services)} (logs in {args.logs}) ...", flush=True)
    watch = sender = None
    try:
        system.start(args.startup_s)
        watch = Watch(system.endpoint)
        sender = zenoh.open(zenoh_config("client", connect=[system.endpoint]))
        time.sleep(3.0)  # warm: heartbeats in, first states, the services past their start-up
        rss_start = system.rss_mb()
        # A warm-up batch of the same kinds first, so "RSS before" already holds the buffers a
        # first large payload makes zenoh and the allocators keep (growth then means a leak).
        n_warm = args.warmup if args.warmup >= 0 else max(50, min(10_000, args.count // 10))
        warm = plan(n_warm, services, only) if n_warm else []
        print(f"warm-up: {len(warm)} hostile payloads (not counted below) ...", flush=True)
        if warm:
            fuzz(sender, warm, args.max_s, progress=False, settle_s=1.0)
        time.sleep(1.0)
        rss0 = system.rss_mb()
        before = {s: watch.counters(s) for s in services}
        applied0 = before.get("robot", {}).get("applied", 0)
        order = plan(args.count, services, only)
        print(f"sending {len(order)} hostile payloads on {len(set(order))} keys ...", flush=True)
        trace: list[dict[str, float]] = []

        def rss_tick() -> str:
            trace.append(system.rss_mb())
            return "RSS MB " + " ".join(f"{n} {v:.0f}" for n, v in trace[-1].items())

        stats: dict[str, Counter[str]] = defaultdict(Counter)
        t_run = time.monotonic()
        for c in range(args.sessions):  # --sessions: a new sending session for each share
            part = order[c * len(order) // args.sessions : (c + 1) * len(order) // args.sessions]
            left = args.max_s - (time.monotonic() - t_run)
            if left <= 0:
                break
            if c:
                sender.close()
                sender = zenoh.open(zenoh_config("client", connect=[system.endpoint]))
            for k, v in fuzz(sender, part, left, progress=True, on_tick=rss_tick).items():
                stats[k] += v
            if args.sessions > 1:
                rss_tick()  # after each session's share (what the RSS trace then shows)
        # until every receiver's counters that this run reports have settled (a loaded receiver
        # may still be working through its queue): unchanged between two heartbeats, at most
        # 60 s. Only those counters: the ones that grow by themselves (states and heartbeats
        # published) never settle, and comparing all of them always waited out the 60 s.
        seqs = {s: watch.seq(s) for s in services}
        last_seen, deadline = None, time.monotonic() + 60
        while time.monotonic() < deadline:
            time.sleep(1.5)
            now_seen = {s: (watch.seq(s), reported(s, watch.counters(s))) for s in services}
            if last_seen is not None and all(
                now_seen[s][1] == last_seen[s][1] and now_seen[s][0] > last_seen[s][0] for s in services
            ):
                break
            last_seen = now_seen
        after = {s: watch.counters(s) for s in services}
        alive = {s: watch.seq(s) > seqs[s] for s in services}  # still beating after the fuzz
        rss1 = system.rss_mb()
        crashes = system.crashed() + [f"{s} (heartbeats stopped)" for s, ok in alive.items() if not ok]
        applied = after.get("robot", {}).get("applied", 0) - applied0 if "robot" in services else 0
        # the recognizer's own level-triggered commands are applied too: `applied` is reported,
        # motions are what the arm did
        motions = watch.executing_states + (watch.max_dq > 1e-3)
    finally:
        if sender is not None:
            sender.close()
        if watch is not None:
            watch.close()
        system.stop()

    seconds = stats.pop("_")["seconds"]
    sent = sum(s["sent"] for s in stats.values())
    print(f"\n{sent} hostile payloads in {seconds} s ({sent / max(seconds, 1):.0f}/s), seed {args.seed}")
    print(f"{'key':24s} {'sent':>7s} {'expect_bad':>10s}  counted bad by receiver")
    rows = []
    for k in sorted(stats):
        s = stats[k]
        counted = {
            svc: after[svc].get(ctr, 0) - before[svc].get(ctr, 0)
            for svc, ctr in TARGETS[k][1].items()
            if svc in services
        }
        rows.append({"key": k, **{c: s[c] for c in ("sent", "expect_bad")}, "counted_bad": counted,
                     "categories": {c: s[c] for c in CATEGORIES if s[c]}})  # fmt: skip
        extra = f"  ({s['answered']} answered)" if k == keys.ROBOT_API else ""
        print(f"{k:24s} {s['sent']:7d} {s['expect_bad']:10d}  {json.dumps(counted)}{extra}")
    print("(status/* keys: the operator's console reads all of them into one counter, status_*_bad)")
    rob = {c: after.get("robot", {}).get(c, 0) - before.get("robot", {}).get(c, 0)
           for c in EXECUTOR_COUNTERS}  # fmt: skip
    print(f"robot executor during the run: {json.dumps(rob)}")
    print(f"crashes: {len(crashes)} {crashes if crashes else ''}")
    print(
        f"robot motions: {motions} (states executing {watch.executing_states}, max joint change"
        f" {watch.max_dq * 1000:.3f} mrad over {watch.states} states; commands applied {applied},"
        " the recognizer's own level-triggered holds and the operator stops included)"
    )
    for name in rss0:
        print(
            f"RSS {name:10s} {rss0[name]:8.1f} MB -> {rss1[name]:8.1f} MB ({rss1[name] - rss0[name]:+.1f} MB;"
            f" {rss_start[name]:.1f} MB before the warm-up"
            + (f", {rss1[name] - trace[0][name]:+.1f} MB since 5 s into the run" if trace else "")
            # a leak keeps growing; a high-water mark (buffers, allocator arenas) levels off
            + (
                f", {rss1[name] - trace[len(trace) // 2][name]:+.1f} MB over its second half)"
                if trace
                else ")"
            )
        )
    if args.json is not None:
        args.json.write_text(json.dumps({
            "sent": sent, "seconds": seconds, "rows": rows, "crashes": crashes, "motions": motions,
            "robot": rob, "rss_start_mb": rss_start, "rss_before_mb": rss0, "rss_after_mb": rss1,
            "rss_trace_mb": trace}, indent=1))  # fmt: skip
    ok = not crashes and motions == 0
    print("fuzz ok" if ok else "fuzz FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
