"""Perception speed on a 640x480 stream from the real photo with a sponge drawn in, on this machine's cores.

    .venv/bin/python bench/perception.py                 # ~1 minute
    .venv/bin/python bench/perception.py --frames 300 --camera-fps 30 --torch-weights runs/detector/train/run/weights/best.pt

What it measures, all in the same run so the ratios compare like with like (cases 1, 2, 3, 6, 7
and 8 run interleaved, --block frames each in turn, so a change of load hits them all alike):
- back-to-back throughput (frames/s) and per-frame latency p50/p99 with per-stage times for
  1. baseline: pose then detector, one after the other in one thread,
  2. full perception: pose and detector concurrently (the `Perceiver`),
  3. pose alone, 4. detector alone (ONNX), and optionally 5. the ultralytics/torch detector,
  6. full perception with the colour backend, 7. full perception with detect_every=k for each k
     of --detect-every (the detector on every k-th frame, its box reused in between), with the
     latency of the frames that ran the detector ("det p99") apart from the reused ones, and
     8. the same with detect_async (the detector in the background, frames never wait for it)
     for each k of --async-every;
- live: a camera thread at --camera-fps feeding a LatestFrameSlot, perception taking the newest
  frame: sustained fps, capture-to-result latency p50/p99 and the frames dropped, for the old
  configuration (detect_every=1, in step), for the settings' default when that differs, and for
  the default stride with background detection.
Ratios are against the baseline's fps. The first frames of each case are a warm-up and not timed.
The load average is printed at the start and the end: the machine's two cores are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.recognizer.perception.detector.backends import Box, make_detector  # noqa: E402
from services.recognizer.perception.latest import LatestFrameSlot, SlotClosed  # noqa: E402
from services.recognizer.perception.perceiver import Perceiver  # noqa: E402
from services.recognizer.perception.photo_stream import operator_frame  # noqa: E402
from services.recognizer.perception.pose import PoseEstimator  # noqa: E402
from services.recognizer.perception.settings import PerceptionSettings  # noqa: E402


class NoDetector:
    name = "none"

    def detect(self, image: np.ndarray) -> list[Box]:
        return []


def stream(n: int) -> list[np.ndarray]:
    """n frames: the photo sways left-right and the sponge slides, as an operator would move."""
    frames = []
    for i in range(n):
        phase = 2 * np.pi * i / 60
        f = operator_frame(
            dx=25 * np.sin(phase),
            sponge=(0.62 + 0.05 * np.sin(phase * 0.7), 0.85),
            sponge_angle=20 + 10 * i % 360,
        )
        frames.append(f.image)
    return frames


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    # n and max beside p99: with ~150 frames a case, p99 is close to the largest value
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def summarise(n: int, wall: float, stages: dict[str, list[float]], ran: list[bool]) -> dict:
    total = np.asarray(stages["total"])
    out = {
        "fps": n / wall,
        "latency_ms": stats(stages["total"]),
        "stages_ms": {k: stats(v)["mean"] for k, v in stages.items() if k != "total"},
        "detected_frames": int(sum(ran)),
    }
    if any(ran) and not all(ran):
        out["latency_ms_detected"] = stats(total[np.asarray(ran)].tolist())
        out["latency_ms_reused"] = stats(total[~np.asarray(ran)].tolist())
    return out


def run_interleaved(
    perceivers: dict[str, Perceiver], frames: list[np.ndarray], warmup: int, block: int
) -> dict:
    """The same frames through each perceiver, `block` frames at a time in turn (the order rotating
    every round), so that the machine's changing load falls on every configuration alike.

    Each perceiver's capture clock only runs while it works (the time the others take is taken out),
    so a reused box's age is what it would be on a stream of its own.
    """
    names = list(perceivers)
    for name in names:
        for i, img in enumerate(frames[:warmup]):
            perceivers[name].process(img, i, time.time())
    timed = frames[warmup:]
    stages = {n: {"pose": [], "detect": [], "total": []} for n in names}
    ran: dict[str, list[bool]] = {n: [] for n in names}
    wall = dict.fromkeys(names, 0.0)
    paused = dict.fromkeys(names, 0.0)
    last_end: dict[str, float] = {}
    for r_i, start in enumerate(range(0, len(timed), block)):
        order = names[r_i % len(names) :] + names[: r_i % len(names)]
        for name in order:
            p = perceivers[name]
            now = time.time()
            paused[name] += now - last_end.get(name, now)
            t0 = time.perf_counter()
            for i, img in enumerate(timed[start : start + block], start):
                r = p.process(img, i, time.time() - paused[name])
                for k in stages[name]:
                    stages[name][k].append(r.timings_ms[k])
                ran[name].append(r.detector_ran)
            wall[name] += time.perf_counter() - t0
            last_end[name] = time.time()
    return {n: summarise(len(timed), wall[n], stages[n], ran[n]) for n in names}


class SequentialPerceiver:
    """The baseline with a perceiver's interface, so it runs interleaved with the other cases:
    pose then detector in the calling thread, one after the other, the detector on every frame."""

    def __init__(self, pose: PoseEstimator, detector) -> None:
        self.pose, self.detector = pose, detector

    def process(self, img: np.ndarray, seq: int, capture_time: float) -> SimpleNamespace:
        a = time.perf_counter()
        self.pose.process(img)
        b = time.perf_counter()
        self.detector.detect(img)
        c = time.perf_counter()
        ms = {"pose": (b - a) * 1000, "detect": (c - b) * 1000, "total": (c - a) * 1000}
        return SimpleNamespace(timings_ms=ms, detector_ran=True)

    def close(self) -> None:
        pass


def run_detector(detector, frames: list[np.ndarray], warmup: int) -> dict:
    for img in frames[:warmup]:
        detector.detect(img)
    ms = []
    t0 = time.perf_counter()
    for img in frames[warmup:]:
        a = time.perf_counter()
        detector.detect(img)
        ms.append((time.perf_counter() - a) * 1000)
    wall = time.perf_counter() - t0
    return {
        "fps": (len(frames) - warmup) / wall,
        "latency_ms": stats(ms),
        "stages_ms": {"detect": float(np.mean(ms))},
    }


def run_live(perceiver: Perceiver, frames: list[np.ndarray], camera_fps: float, warmup: int) -> dict:
    """Camera thread at camera_fps -> LatestFrameSlot -> perception; latency is capture to result."""
    for i, img in enumerate(frames[:warmup]):
        # the clock the live frames carry below (time.time() here made the warm-up's cached box
        # look newer than every live frame, so the first one always ran the detector)
        perceiver.process(img, i, time.perf_counter())
    slot: LatestFrameSlot[tuple[int, float, np.ndarray]] = LatestFrameSlot()
    live = frames[warmup:]

    def camera() -> None:
        start = time.perf_counter()
        for i, img in enumerate(live):
            target = start + i / camera_fps
            delay = target - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            slot.put((i, time.perf_counter(), img))
        slot.close()

    latencies, stage_pose, stage_det = [], [], []
    cam = threading.Thread(target=camera, name="camera")
    t0 = time.perf_counter()
    cam.start()
    processed = 0
    while True:
        try:
            item = slot.get(timeout=2)
        except SlotClosed:
            break
        if item is None:
            break
        seq, captured, img = item
        r = perceiver.process(img, seq, captured)
        latencies.append((time.perf_counter() - captured) * 1000)
        stage_pose.append(r.timings_ms["pose"])
        stage_det.append(r.timings_ms["detect"])
        processed += 1
    wall = time.perf_counter() - t0
    cam.join()
    return {
        "camera_fps": camera_fps,
        "frames_sent": len(live),
        "processed": processed,
        "dropped": slot.dropped,
        "fps": processed / wall,
        "latency_ms": stats(latencies),
        "stages_ms": {"pose": float(np.mean(stage_pose)), "detect": float(np.mean(stage_det))},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=160, help="frames per case (default 160)")
    ap.add_argument("--warmup", type=int, default=10, help="untimed frames at the start of each case")
    ap.add_argument(
        "--camera-fps", type=float, default=30.0, help="camera rate of the live case (default 30)"
    )
    ap.add_argument("--weights", type=Path, default=PerceptionSettings().weights, help="ONNX detector")
    ap.add_argument("--torch-weights", type=Path, default=None, help="also time this .pt through ultralytics")
    ap.add_argument(
        "--detect-every",
        default="2,3",
        help="comma-separated strides k of the detect_every cases (default 2,3)",
    )
    ap.add_argument(
        "--async-every",
        default="2,3",
        help="comma-separated strides k of the background-detection cases (default 2,3)",
    )
    ap.add_argument(
        "--block", type=int, default=20, help="frames per turn of the interleaved cases (default 20)"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    args = ap.parse_args()
    import logging

    logging.basicConfig(level=logging.WARNING)
    if not args.weights.is_file():
        print(
            f"no detector at {args.weights}: train one with `teleop detector train --install`",
            file=sys.stderr,
        )
        return 2
    strides = [int(k) for k in args.detect_every.split(",") if k.strip()]
    async_strides = [int(k) for k in args.async_every.split(",") if k.strip()]
    load_start = os.getloadavg()
    frames = stream(args.frames + args.warmup)
    defaults = PerceptionSettings()
    default_k, default_async = defaults.detect_every, defaults.detect_async
    base = PerceptionSettings(weights=args.weights, backend="yolo", detect_every=1, detect_async=False)
    results: dict[str, dict] = {}

    yolo = make_detector("yolo", args.weights)
    results["detector alone (onnxruntime)"] = run_detector(yolo, frames, args.warmup)
    if args.torch_weights is not None:
        results["detector alone (ultralytics/torch)"] = run_detector(
            make_detector("yolo", args.torch_weights, imgsz=base.imgsz), frames, args.warmup
        )
    results["colour detector alone"] = run_detector(make_detector("color", args.weights), frames, args.warmup)
    configs: dict[str, PerceptionSettings | None] = {
        "pose alone": None,
        "full: pose || detector (Perceiver), every frame": base,
        "full, colour backend": base.model_copy(update={"backend": "color"}),
    }
    for k in strides:
        configs[f"full, detect_every={k}"] = base.model_copy(update={"detect_every": k})
    for k in async_strides:
        configs[f"full, detect_every={k}, background"] = base.model_copy(
            update={"detect_every": k, "detect_async": True}
        )
    # The baseline runs interleaved with the cases its ratios are for (it ran first, alone, and
    # a load change between it and them biased every ratio).
    baseline_pose = PoseEstimator(base.visibility_floor)
    perceivers = {"baseline: pose then detector, one thread": SequentialPerceiver(baseline_pose, yolo)}
    perceivers.update(
        {
            name: Perceiver(base, detector=NoDetector()) if cfg is None else Perceiver(cfg)
            for name, cfg in configs.items()
        }
    )
    try:
        results.update(run_interleaved(perceivers, frames, args.warmup, args.block))
    finally:
        for p in perceivers.values():
            p.close()
        baseline_pose.close()
    lives: dict[str, dict] = {}
    for k, bg in dict.fromkeys([(1, False), (default_k, default_async), (default_k, True)]):
        with Perceiver(base.model_copy(update={"detect_every": k, "detect_async": bg})) as p:
            name = f"detect_every={k}" + (", background" if bg else "")
            lives[name] = run_live(p, frames, args.camera_fps, args.warmup)
    load_end = os.getloadavg()

    ref = results["baseline: pose then detector, one thread"]["fps"]
    print(
        f"perception on {len(frames) - args.warmup} frames of 640x480, detector {args.weights.name}, "
        f"settings default detect_every={default_k}{', background' if default_async else ''}; load average {load_start[0]:.2f} at the start, "
        f"{load_end[0]:.2f} at the end ({os.cpu_count()} cores)"
    )
    print(
        f"{'case':44s} {'fps':>7s} {'x base':>7s} {'p50 ms':>7s} {'p99 ms':>7s} {'det p99':>7s}  "
        "stages (mean ms)   (p99 over n frames: the `n` and `max` of each case are in the JSON)"
    )
    for name, r in results.items():
        st = ", ".join(f"{k} {v:.1f}" for k, v in r["stages_ms"].items())
        det = f"{r['latency_ms_detected']['p99']:7.1f}" if "latency_ms_detected" in r else f"{'':7s}"
        print(
            f"{name:44s} {r['fps']:7.1f} {r['fps'] / ref:7.2f} {r['latency_ms']['p50']:7.1f} "
            f"{r['latency_ms']['p99']:7.1f} {det}  {st}"
        )
    for name, live in lives.items():
        print(
            f"live {name}, camera at {live['camera_fps']:.0f} fps, latest-frame-wins: sustained "
            f"{live['fps']:.1f} fps, capture-to-result p50 {live['latency_ms']['p50']:.1f} ms, "
            f"p99 {live['latency_ms']['p99']:.1f} ms (max {live['latency_ms']['max']:.1f}, "
            f"n={live['latency_ms']['n']}), dropped {live['dropped']} of {live['frames_sent']} "
            f"({live['dropped'] / live['frames_sent']:.0%}); stages pose {live['stages_ms']['pose']:.1f} ms, "
            f"detect {live['stages_ms']['detect']:.1f} ms"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"cases": results, "live": lives, "load_average": {"start": load_start, "end": load_end}}
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
