"""Speed of the simulated Sawyer: sim time per wall second with the executor running, and the cost
of the robot camera.

    .venv/bin/python bench/robot.py [--sim-s 30] [--frames 30] [--json runs/bench/robot.json]

1. The service's sim thread (`RobotRuntime.run`) with realtime pacing off, executing a scripted
   command stream that cycles cut -> stab -> push -> flip (commands at 10 Hz, 6 s each), building
   and encoding RobotState at 50 Hz (msgpack, as it goes on the wire): once with the camera off and
   once with the 10 Hz camera on (render + JPEG). Reported as a multiple of real time and as CPU
   time per simulated second (process time, so other load on the machine counts less).
2. One camera frame (render + JPEG, 320x240) at render scale 1.0 and 0.5 (the default: rendered
   at 160x120, upscaled): median ms, and the share of one core a 10 Hz camera costs.
Targets (issue 4): >= 5x real time with rendering off; the 10 Hz camera < 30 % of one core.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.robot_side.service import RobotRuntime  # noqa: E402
from services.robot_side.settings import RobotSettings  # noqa: E402
from shared.codec import encode  # noqa: E402
from shared.schemas import ActionCommand  # noqa: E402

SCRIPT = ("cut", "stab", "push", "flip")


def run_sim(sim_s: float, camera_hz: float) -> dict[str, float]:
    settings = RobotSettings(realtime=False, camera_hz=camera_hz)
    rt = None
    sent = {"state_bytes": 0, "frames": 0}

    def publish_state(st) -> None:
        sent["state_bytes"] += len(encode(st))

    def publish_camera(frame) -> None:
        sent["frames"] += 1
        encode(frame)

    rt = RobotRuntime(settings, "bench", publish_state, publish_camera)
    rt.sim.realtime = False
    t0_unix = 1_700_000_000.0
    rt.executor.clock = lambda: t0_unix + rt.sim.sim_time
    ids = iter(range(10**9))

    def feed() -> None:  # posted on the sim thread's inbox, like the service's pumps
        t = rt.sim.sim_time
        action = SCRIPT[int(t // 6.0) % len(SCRIPT)]
        rt.executor.on_command(
            ActionCommand(
                session="bench", command_id=next(ids), action=action, issued_time=rt.executor.clock()
            )
        )

    chunk = 0.1  # one command per 0.1 s of sim time
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while rt.sim.sim_time < sim_s - 1e-9:
        rt.post(feed)
        rt.run(duration_s=chunk)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    out = {
        "sim_s": rt.sim.sim_time,
        "wall_s": wall,
        "realtime_factor": rt.sim.sim_time / wall,
        "cpu_s_per_sim_s": cpu / rt.sim.sim_time,
        "states": rt.states_published,
        "state_hz": rt.states_published / rt.sim.sim_time,
        "camera_frames": sent["frames"],
        "camera_s_per_sim_s": rt.camera_s / rt.sim.sim_time,
        "cycles": rt.executor.counters["cycles"],
        "preempted": rt.executor.counters["preempted"],
    }
    rt.close()
    return out


def camera_cost(scale: float, frames: int) -> dict[str, float]:
    rt = RobotRuntime(RobotSettings(realtime=False, camera_render_scale=scale), "bench")
    rt.camera_frame()  # warm-up
    times, sizes = [], []
    for _ in range(frames):
        t0 = time.perf_counter()
        f = rt.camera_frame()
        times.append(time.perf_counter() - t0)
        sizes.append(len(f.data))
    Path(ROOT / "runs" / "bench").mkdir(parents=True, exist_ok=True)
    (ROOT / "runs" / "bench" / f"robot_camera_scale{scale:g}.jpg").write_bytes(f.data)
    rt.close()
    ms = statistics.median(times) * 1000
    return {
        "render_scale": scale,
        "ms_median": ms,
        "ms_p90": float(np.percentile(times, 90)) * 1000,  # sorted()[int(0.9 n)] was ~p93 at n = 30
        "jpeg_bytes": statistics.median(sizes),
        "core_share_at_10hz": ms * 10 / 1000,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-s", type=float, default=30.0, help="simulated seconds per run")
    ap.add_argument("--frames", type=int, default=30, help="camera frames timed per scale")
    ap.add_argument("--json", type=Path, default=ROOT / "runs" / "bench" / "robot.json")
    args = ap.parse_args()
    results = {
        "camera_off": run_sim(args.sim_s, 0.0),
        "camera_10hz": run_sim(args.sim_s, 10.0),
        "frame_full": camera_cost(1.0, args.frames),
        "frame_half": camera_cost(0.5, args.frames),
    }
    off, on, full, half = (
        results["camera_off"],
        results["camera_10hz"],
        results["frame_full"],
        results["frame_half"],
    )
    print(
        "simulated Sawyer, executor cycling cut/stab/push/flip, RobotState 50 Hz encoded (no realtime pacing)"
    )
    print(
        f"  camera off : {off['realtime_factor']:5.1f}x real time (wall), {1 / off['cpu_s_per_sim_s']:5.1f}x per core of CPU time"
        f"  ({off['state_hz']:.0f} Hz state, {off['cycles']} cycles, {off['preempted']} preemptions)"
    )
    print(
        f"  camera 10Hz: {on['realtime_factor']:5.1f}x real time (wall), {1 / on['cpu_s_per_sim_s']:5.1f}x per core of CPU time"
        f"  (camera {on['camera_s_per_sim_s'] * 100:.1f} % of a core)"
    )
    for r in (full, half):
        print(
            f"  camera frame 320x240 at render scale {r['render_scale']:g}: {r['ms_median']:.1f} ms median"
            f" (p90 {r['ms_p90']:.1f}), {r['jpeg_bytes'] / 1000:.1f} kB -> {r['core_share_at_10hz'] * 100:.0f} % of a core at 10 Hz"
        )
    ok_speed = off["realtime_factor"] >= 5.0
    ok_cam = half["core_share_at_10hz"] < 0.30
    print(
        f"targets: >= 5x real time without camera: {'met' if ok_speed else 'MISSED'}; "
        f"10 Hz camera < 30 % of a core (default scale 0.5): {'met' if ok_cam else 'MISSED'}"
    )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
