"""The recorder under a demo's load, flat out, and replay's timing.

    .venv/bin/python bench/record.py [--seconds 20] [--flat-s 5] [--json out.json]
    .venv/bin/python bench/record.py --links one,stream --replay-root /tmp/old   # before/after

1. Demo rate: a router process, a `teleop record --links L` process (once per --links mode) and
   this process publishing what a demo publishes (observations and recognitions 20 Hz,
   commands 10 Hz, robot state 50 Hz, the robot camera 10 Hz as real 320x240 JPEGs rendered by
   the simulated Sawyer, four heartbeats 2 Hz, each a few ms off the data ticks) for --seconds,
   from one zenoh session per service as in a demo. A witness subscribes to every stream, each
   over a session of its own. Prints the recorder's CPU share (utime+stime from /proc over the
   load window, as a share of one core), the messages it got against those published, what
   the witness got that the recorder did not (lost on the router's link to the recorder, or
   by the recorder) and what neither got (lost where it was published), and the file size,
   extrapolated linearly to a 10-minute demo (the rates are constant, so the size is too).
2. Flat out: the writer alone (decode, JSON, MCAP with zstd: what the recorder's writer thread
   does per message), in this process, on the demo's message mix: messages/s and MB/s of wire
   payload it sustains. And over the network: this process publishing the mix as fast as it
   can for --flat-s into the recorder process, and what that got and wrote per second.
3. Replay: `teleop replay` of the last demo-rate file onto another session (first from each
   --replay-root checkout, then from this one), timed by a subscriber here with a session per
   stream (stamped on zenoh's thread, decoded afterwards): each message's arrival offset from
   the first against its recorded offset, matched by identity (p50/p99/max of the difference, less its median: the constant latency), and
   replay's own lateness against its schedule (what it logs).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from services.recorder.reading import messages, scan  # noqa: E402
from services.recorder.writer import McapSink  # noqa: E402
from shared import keys  # noqa: E402
from shared.codec import decode, encode  # noqa: E402
from shared.schemas import (  # noqa: E402
    ActionCommand,
    CameraFrame,
    Heartbeat,
    Observation,
    Recognition,
    RobotState,
)
from shared.settings import NetworkSettings  # noqa: E402
from shared.transport import open_transport  # noqa: E402

PY = sys.executable
SESSION = "bench"
#: stream -> Hz of a demo (README: operator 20 fps, recognizer per frame, commands 10 Hz,
#: robot state 50 Hz, camera 10 Hz, heartbeats 2 Hz from each of four services).
RATES = {
    keys.OBSERVATION: 20.0,
    keys.RECOGNITION: 20.0,
    keys.COMMAND: 10.0,
    keys.STATE: 50.0,
    keys.CAMERA: 10.0,
    "status/operator": 2.0,
    "status/recognizer": 2.0,
    "status/robot": 2.0,
    "status/router": 2.0,
}


#: A router like services/router.py, with zenoh settings from argv[2] (JSON {key: value}).
ROUTER_WITH_CONFIG = """
import json, signal, sys, threading
sys.path.insert(0, ".")
import zenoh
from shared.transport import zenoh_config
cfg = zenoh_config("router", listen=[sys.argv[1]])
for k, v in json.loads(sys.argv[2]).items():
    cfg.insert_json5(k, json.dumps(v))
session = zenoh.open(cfg)
print("router ready", flush=True)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
while not stop.wait(0.2):
    pass
session.close()
"""


#: The demo's publishers, one zenoh session each as in a demo (each service is a process of its
#: own): a burst of the streams due at once leaves each through its own service's link.
SERVICES = {
    "operator": (keys.OBSERVATION, "status/operator"),
    "recognizer": (keys.RECOGNITION, keys.COMMAND, "status/recognizer"),
    "robot": (keys.STATE, keys.CAMERA, "status/robot"),
    "router": ("status/router",),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def camera_jpegs(n: int = 20) -> list[bytes]:
    """Real robot-camera frames: the sim's scene at 160x120, upscaled to 320x240 (the robot's
    defaults, camera_render_scale 0.5), JPEG quality 80, the sponge turning between frames."""
    import cv2

    from services.robot_side.sim import SawyerSim

    sim = SawyerSim(realtime=False)
    out = []
    try:
        for i in range(n):
            sim.reset_sponge(None, yaw=0.15 * i)  # the scene changes between frames
            sim.run_for(0.05)
            rgb = cv2.resize(sim.render(160, 120), (320, 240), interpolation=cv2.INTER_LINEAR)
            ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
            out.append(buf.tobytes())
    finally:
        sim.close()
    return out


class Mix:
    """Messages like a demo's, built fresh each time (times, seqs, slightly moving values)."""

    def __init__(self, jpegs: list[bytes]) -> None:
        self.jpegs = jpegs
        self.rng = np.random.default_rng(0)
        self.n: dict[str, int] = {}
        self.base = self.rng.random((8, 2)).astype(np.float32)

    def make(self, stream: str):
        i = self.n.get(stream, 0)
        self.n[stream] = i + 1
        t = time.time()
        if stream == keys.OBSERVATION:
            nodes = self.base + 0.02 * np.sin(i / 7 + np.arange(16).reshape(8, 2)).astype(np.float32)
            return Observation(
                session=SESSION, seq=i, frame_time=t, nodes=nodes, source="synthetic", truth=-1
            )
        if stream == keys.RECOGNITION:
            p = self.rng.dirichlet(np.ones(5)).astype(np.float32)
            return Recognition(
                session=SESSION,
                seq=i,
                frame_time=t - 0.05,
                time=t,
                classes=["cut", "stab", "flip", "push", "idle"],
                probabilities=p,
                label="idle",
                confidence=float(p.max()),
                window_fill=1.0,
                window_size=40,
                fsm_state="idle",
                timings_ms={"window": 0.2, "model": 3.1, "fsm": 0.01},
            )
        if stream == keys.COMMAND:
            return ActionCommand(session=SESSION, command_id=i, action="hold", issued_time=t, epoch=1)
        if stream == keys.STATE:
            q = 0.1 * np.sin(i / 50 + np.arange(7))
            return RobotState(
                session=SESSION,
                time=t,
                sim_time=i / 50,
                joint_names=[f"right_j{j}" for j in range(7)],
                positions=q,
                velocities=np.cos(i / 50 + np.arange(7)) * 0.01,
                endpoint_position=np.array([0.6, 0.01 * np.sin(i / 20), 0.1]),
                endpoint_orientation=np.array([0.0, 1.0, 0.0, 0.0]),
                mode="idle",
                sponge_position=np.array([0.65, 0.0, 0.02]),
                counters={"commands": i // 5, "refused": 0},
            )
        if stream == keys.CAMERA:
            return CameraFrame(
                session=SESSION, seq=i, time=t, width=320, height=240, data=self.jpegs[i % len(self.jpegs)]
            )
        service = stream.split("/", 1)[1]
        return Heartbeat(
            session=SESSION,
            service=service,
            pid=1,
            seq=i,
            time=t,
            started_time=t - i / 2,
            counters={"sent": i},
        )


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_line(proc: subprocess.Popen, needle: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if needle in line:
            return
        if not line and proc.poll() is not None:
            raise RuntimeError(f"process exited before {needle!r}")
    raise TimeoutError(needle)


async def publish_for(
    endpoint: str, mix: Mix, seconds: float, flat_out: bool
) -> tuple[dict[str, int], dict[str, int]]:
    """Publish the demo's mix for `seconds`; returns what was published and what a witness got.

    The witness subscribes to every stream, each over a session of its own (so the router's
    send queue for one of its links never holds more than one stream): a message it got that
    the recorder lacks was lost on the router's link to the recorder, or by the recorder; one
    that neither got was lost where it was published."""
    net = NetworkSettings(connect=[endpoint], session_id=SESSION)
    witnessed = dict.fromkeys(RATES, 0)

    def witness(stream: str):
        def count(_msg) -> None:
            witnessed[stream] += 1

        return count

    async with contextlib.AsyncExitStack() as stack:
        pubs = {}
        for service, streams in SERVICES.items():
            t = await stack.enter_async_context(open_transport(net, f"bench{service}", alive=False))
            pubs.update({s: t.publisher(s, reliable=s == keys.COMMAND) for s in streams})
        for s in RATES:
            w = await stack.enter_async_context(open_transport(net, "benchwitness", alive=False))
            w.on_message(s, None, witness(s))
        await asyncio.sleep(1.0)  # let the recorder's subscription reach us
        start = time.monotonic()
        # a service's heartbeat has a timer of its own: a few ms off its data streams' ticks
        due = {s: start + (0.003 * i if s.startswith("status/") else 0.0) for i, s in enumerate(RATES)}
        while (now := time.monotonic()) - start < seconds:
            if flat_out:
                for s in RATES:  # the demo's mix, in proportion
                    for _ in range(max(1, int(RATES[s] / 10))):
                        pubs[s].put(mix.make(s))
                await asyncio.sleep(0)
                continue
            for s, hz in RATES.items():
                while due[s] <= now:
                    pubs[s].put(mix.make(s))
                    due[s] += 1.0 / hz
            await asyncio.sleep(max(0.0, min(due.values()) - time.monotonic()))
        await asyncio.sleep(1.0)
        return {s: p.published for s, p in pubs.items()}, witnessed


def record_run(
    endpoint: str, out: Path, mix: Mix, seconds: float, flat_out: bool, links: str = "stream"
) -> dict:
    env = {
        **os.environ,
        "TELEOP_NET_CONNECT": endpoint,
        "TELEOP_NET_SESSION_ID": SESSION,
        "PYTHONUNBUFFERED": "1",
    }
    rec = subprocess.Popen(
        [PY, "-m", "services.recorder", "--out", str(out), "--links", links],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        wait_line(rec, "recorder ready", 60)
        c0, w0 = cpu_s(rec.pid), time.monotonic()
        published, witnessed = asyncio.run(publish_for(endpoint, mix, seconds, flat_out))
        c1, w1 = cpu_s(rec.pid), time.monotonic()
        rec.send_signal(signal.SIGTERM)
        rec.wait(30)
    finally:
        if rec.poll() is None:
            rec.kill()
    r = scan(out)
    got = r.by_stream()
    return {
        "published": published,
        "witnessed": witnessed,
        "recorded": {s: got.get(s, 0) for s in published},
        "counters": r.metadata.get("teleop_counts", {}),
        "cpu_share": (c1 - c0) / (w1 - w0),
        "window_s": w1 - w0,
        "file_bytes": out.stat().st_size,
        "duration_s": r.duration_s,
        "messages": r.messages,
    }


def sink_flat_out(mix: Mix, n: int, path: Path) -> dict:
    """The writer thread's work alone: decode the wire payload, JSON, MCAP with zstd."""
    per = {s: max(1, int(hz)) for s, hz in RATES.items()}
    order = [s for s in RATES for _ in range(per[s])]
    payloads = [(s, encode(mix.make(s))) for s in order]
    sink = McapSink(path, SESSION, overwrite=True)
    t0 = time.perf_counter()
    size = 0
    for i in range(n):
        s, p = payloads[i % len(payloads)]
        sink.write(s, decode(p), time.time_ns(), len(p))
        size += len(p)
        sink.tick()
    sink.close()
    dt = time.perf_counter() - t0
    return {"messages_per_s": n / dt, "mb_per_s": size / dt / 1e6, "file_mb": path.stat().st_size / 1e6}


def _ident(stream: str, msg) -> tuple:
    """A replayed message's identity: its stream and the field replay leaves alone on a first
    pass (the robot state's sim time, the others' sequence number or command id)."""
    for name in ("seq", "command_id", "sim_time"):
        value = getattr(msg, name, None)
        if value is not None:
            return stream, value
    return stream, None


def replay_timing(endpoint: str, path: Path, seconds: float, root: Path = ROOT) -> dict:
    """Replay `path` onto session benchr; each message's arrival offset here against its recorded
    offset, matched by identity (a message zenoh dropped on the way drops out of both). `root`:
    the checkout whose `teleop replay` runs (another commit's, to compare)."""
    rec = scan(path)
    recorded = {
        _ident(info.stream, info.decode(m.data)): m.log_time / 1e9
        for info, m in messages(rec)
        if not info.stream.startswith("status/")
    }
    raw: list[tuple[float, str, bytes]] = []

    def arrived(stream: str):
        def on(sample: zenoh.Sample) -> None:  # on zenoh's thread: the time first, decoded later
            raw.append((time.monotonic(), stream, sample.payload.to_bytes()))

        return zenoh.handlers.Callback(on, indirect=False)

    async def listen() -> str:
        net = NetworkSettings(connect=[endpoint], session_id="benchr")
        async with contextlib.AsyncExitStack() as stack:
            for s in RATES:  # a link per stream, as the witness: the router drops nothing on one
                if not s.startswith("status/"):
                    t = await stack.enter_async_context(open_transport(net, "benchsub", alive=False))
                    t.session.declare_subscriber(t.key(s), arrived(s))
            await asyncio.sleep(1.0)
            env = {**os.environ, "TELEOP_NET_CONNECT": endpoint, "TELEOP_NET_SESSION_ID": "benchr"}
            p = await asyncio.create_subprocess_exec(
                PY,
                "-m",
                "services.cli",
                "replay",
                str(path),
                cwd=root,
                env=env,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.STDOUT,
            )
            out, _ = await asyncio.wait_for(p.communicate(), timeout=seconds + 120)
            await asyncio.sleep(0.5)
            return out.decode()

    log = asyncio.run(listen())
    done = [ln for ln in log.splitlines() if "replay done:" in ln and "lateness" in ln]
    arrivals: dict[tuple, float] = {}
    for at, stream, payload in raw:
        arrivals.setdefault(_ident(stream, decode(payload)), at)
    both = [k for k in recorded if k in arrivals]
    got = np.array([arrivals[k] for k in both])
    want = np.array([recorded[k] for k in both])
    err = (got - got[0]) - (want - want[0])
    err = np.abs(err - np.median(err))  # a constant offset (the first message's latency) is no timing error
    return {
        "received": len(arrivals),
        "replayed": len(recorded),
        "offset_error_p50_ms": float(np.percentile(err, 50) * 1e3),
        "offset_error_p99_ms": float(np.percentile(err, 99) * 1e3),
        "offset_error_max_ms": float(err.max() * 1e3),
        "replay_log": done[-1] if done else log[-500:],
        "errors": [  # (stream, recorded offset s, error ms), for a look at where the worst ones are
            (k[0], round(float(w - want[0]), 4), round(float(e * 1e3), 3))
            for k, w, e in zip(both, want, err, strict=True)
        ],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the demo-rate run, s")
    ap.add_argument("--flat-s", type=float, default=5.0, help="length of the flat-out network run, s")
    ap.add_argument("--sink-n", type=int, default=20000, help="messages written in the writer-only run")
    ap.add_argument("--no-replay", action="store_true", help="skip the replay timing")
    ap.add_argument(
        "--links",
        type=lambda v: v.split(","),
        default=["stream"],
        help="the recorder's --links for the demo-rate run, comma-separated to run each in turn "
        "(e.g. one,stream: the single subscription, then a link per stream)",
    )
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument(
        "--replay-root",
        type=Path,
        action="append",
        default=[],
        help="also time the replay of another checkout (e.g. `git archive` of an older commit "
        "unpacked there), on the same file, right before this one's; repeatable",
    )
    ap.add_argument(
        "--router-config",
        default="",
        help="JSON {zenoh config key: value} for the router, e.g. "
        "'{\"transport/link/tx/queue/size/data\": 16}' (what its drop policy costs the recorder)",
    )
    args = ap.parse_args()

    print("rendering robot-camera frames ...", flush=True)
    mix = Mix(camera_jpegs())
    print(f"camera JPEG {np.mean([len(j) for j in mix.jpegs]) / 1e3:.1f} KB mean", flush=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [PY, "-m", "services.router", "--listen", endpoint]
    if args.router_config:  # the same router, with zenoh settings overridden
        cmd = [PY, "-c", ROUTER_WITH_CONFIG, endpoint, args.router_config]
    router = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    results: dict = {"load": os.getloadavg()}
    try:
        wait_line(router, "router ready", 30)
        with tempfile.TemporaryDirectory() as tmp:
            tmp_path = Path(tmp)
            for i, links in enumerate(args.links):  # the last run's file is the one replayed
                demo_path = tmp_path / f"demo_{i}_{links}.mcap"
                demo = record_run(endpoint, demo_path, mix, args.seconds, flat_out=False, links=links)
                results[f"demo_{i}_links_{links}"] = results["demo"] = demo
                lost = {s: demo["published"][s] - demo["recorded"][s] for s in demo["published"]}
                ten_min = demo["file_bytes"] / demo["window_s"] * 600
                print(
                    f"demo rate, {demo['window_s']:.1f} s, --links {links}: recorder CPU "
                    f"{demo['cpu_share'] * 100:.1f} % of one core"
                )
                missed = {s: n for s in RATES if (n := demo["witnessed"][s] - demo["recorded"][s])}
                unseen = {s: n for s in RATES if (n := demo["published"][s] - demo["witnessed"][s])}
                print(f"  published per stream: {demo['published']}")
                print(f"  not recorded: {sum(lost.values())} of {sum(demo['published'].values())} {lost}")
                print(
                    f"  got by the witness (a link per stream) but not recorded: {sum(missed.values())} "
                    f"{missed}; got by neither (lost at the publisher): {sum(unseen.values())} {unseen}"
                )
                print(f"  recorder counters: {demo['counters']}")
                print(
                    f"  file {demo['file_bytes'] / 1e6:.2f} MB for {demo['window_s']:.1f} s -> a 10-minute "
                    f"demo ≈ {ten_min / 1e6:.0f} MB (extrapolated linearly from this run)"
                )
            results["ten_minute_mb_extrapolated"] = ten_min / 1e6
            sink = sink_flat_out(mix, args.sink_n, tmp_path / "sink.mcap")
            results["sink"] = sink
            print(
                f"flat out, writer alone: {sink['messages_per_s']:.0f} messages/s, "
                f"{sink['mb_per_s']:.1f} MB/s of wire payload"
            )
            flat = record_run(
                endpoint, tmp_path / "flat.mcap", mix, args.flat_s, flat_out=True, links=args.links[-1]
            )
            results["flat"] = flat
            sent = sum(flat["published"].values())
            print(
                f"flat out over zenoh, {flat['window_s']:.1f} s: published {sent / flat['window_s']:.0f}/s, "
                f"recorded {flat['messages'] / flat['window_s']:.0f}/s "
                f"({flat['file_bytes'] / 1e6 / flat['window_s']:.1f} MB/s of file), recorder CPU "
                f"{flat['cpu_share'] * 100:.0f} %, counters {flat['counters']}"
            )
            if not args.no_replay:
                for root in [*args.replay_root, ROOT]:
                    rt = replay_timing(endpoint, demo_path, args.seconds, root.resolve())
                    name = "replay" if root == ROOT else f"replay {root}"
                    results[name] = rt
                    print(
                        f"{name} timing: {rt['received']}/{rt['replayed']} received, arrival offset vs "
                        f"recorded p50 {rt['offset_error_p50_ms']:.2f} ms, p99 {rt['offset_error_p99_ms']:.2f} "
                        f"ms, max {rt['offset_error_max_ms']:.2f} ms"
                    )
                    print(f"  {rt['replay_log'].strip()}")
    finally:
        router.terminate()
        router.wait(10)
    results["load_after"] = os.getloadavg()
    print(f"load average before/after: {results['load']} / {results['load_after']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
