"""Helpers shared by several test modules (not fixtures: those stay in the conftest.py files).

A test module imports what it needs from here, never from a conftest.py or from another test
module. Heavy dependencies (torch, the simulator) are imported inside the helpers that need
them, so a process test importing `spawn` does not pay for torch.

Sections: processes and the router; the demo report's recorded messages; the FSM; the model;
the robot.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from shared.schemas import Observation, RobotState

if TYPE_CHECKING:
    from services.recognizer.model import SSTGCN
    from services.recognizer.training.train_config import TrainConfig
    from services.robot_side.sim import SawyerSim

# --------------------------------------------------------------------------- processes

ROOT = Path(__file__).resolve().parents[1]  # the repository
PY = sys.executable


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _reader(proc: subprocess.Popen) -> list[str]:
    """Lines of proc's stdout, collected by a background thread (started on first use)."""
    lines = getattr(proc, "_lines", None)
    if lines is None:
        lines = []
        proc._lines = lines  # type: ignore[attr-defined]

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.append(line.rstrip("\n"))

        threading.Thread(target=pump, daemon=True).start()
    return lines


def output_of(proc: subprocess.Popen) -> str:
    return "\n".join(_reader(proc))


def wait_for_line(proc: subprocess.Popen, needle: str, timeout: float = 20.0, start: int = 0) -> str:
    """Wait until a line of proc's stdout (from index `start`) contains `needle`."""
    lines = _reader(proc)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in lines[start:]:
            if needle in line:
                return line
        if proc.poll() is not None and not any(needle in ln for ln in lines[start:]):
            time.sleep(0.2)
            if not any(needle in ln for ln in lines[start:]):
                raise RuntimeError(f"process exited ({proc.returncode}) before {needle!r}: {lines[-30:]}")
        time.sleep(0.05)
    raise TimeoutError(f"no {needle!r} within {timeout}s: {lines[-30:]}")


class RouterProc:
    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 20.0) -> None:
        """Start it and wait `timeout` s for its ready line (the recorder's suites give 140: a
        machine at load 40 needed more than 20)."""
        self.proc = subprocess.Popen(
            [PY, "-m", "services.router", "--listen", self.endpoint],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        wait_for_line(self.proc, "router ready", timeout=timeout)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


def spawn(args: list[str], env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    """Start a project process (python -m ...) with its output captured as text."""
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    return subprocess.Popen(
        [PY, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=full_env, **kw
    )


def stop_proc(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def second_instance_refusal(
    cmd: list[str],
    ready: str,
    refusal: str,
    other_cmd: list[str],
    refusal_timeout: float = 30.0,
    exit_timeout: float = 10.0,
) -> tuple[str, str]:
    """Start `cmd` until `ready`, the same command again until its `refusal` line, and check what
    every "refuse" policy promises: the second exits 2, the first runs on, and `other_cmd` (the
    same on another session) starts. Returns the refusal line and the second's output."""
    first = spawn(cmd)
    second = None
    try:
        wait_for_line(first, ready, timeout=30)
        second = spawn(cmd)
        line = wait_for_line(second, refusal, timeout=refusal_timeout)
        assert second.wait(exit_timeout) == 2
        assert first.poll() is None  # the one running goes on
        other = spawn(other_cmd)
        try:
            wait_for_line(other, ready, timeout=30)  # another session is no duplicate
        finally:
            stop_proc(other)
        return line, output_of(second)
    finally:
        stop_proc(first)
        if second is not None:
            stop_proc(second)


# --------------------------------------------------------------------------- demo report

REPORT_FPS = 20.0


def report_observations(labels: list[int]) -> list[Observation]:
    """One Observation a frame at FPS, its `truth` the label (as the demo records them)."""
    return [
        Observation(
            session="s",
            seq=i,
            frame_time=100.0 + i / REPORT_FPS,
            nodes=np.zeros((8, 2), np.float32),
            source="synthetic",
            truth=lab,
        )
        for i, lab in enumerate(labels)
    ]


def report_states(timeline: list[tuple[float, str | None]], end: float) -> list[RobotState]:
    """timeline: (relative time, executing action or None) change points, sampled at 50 Hz."""
    out = []
    t = 0.0
    while t < end:
        current = None
        for when, action in timeline:
            if when <= t:
                current = action
        started = max((w for w, a in timeline if w <= t and a == current), default=t) + 100.0
        out.append(
            RobotState(
                session="s",
                time=100.0 + t,
                joint_names=["j"],
                positions=[0.0],
                velocities=[0.0],
                endpoint_position=[0, 0, 0],
                endpoint_orientation=[0, 0, 0, 1],
                executing=current,
                mode="executing" if current else "hold",
                started_time=started if current else None,
            )
        )
        t += 0.02
    return out


REPORT_LABELS = (
    [-1] * 60 + [1] * 100 + [-1] * 60 + [0] * 100 + [-1] * 60
)  # idle, stab, idle, cut, idle (19 s)


# --------------------------------------------------------------------------- FSM


def run_fsm(labels, k=5, floor=0.6, dt=0.05, conf=0.9):
    """Step an ActionFSM through `labels` (a label, or (label, confidence)); returns it and the
    desired action after each step."""
    from services.recognizer.fsm import ActionFSM, FSMConfig

    fsm = ActionFSM(FSMConfig(k=k, confidence_floor=floor))
    out = []
    for i, lab in enumerate(labels):
        c = conf
        if isinstance(lab, tuple):
            lab, c = lab
        out.append(fsm.step(lab, c, i * dt).desired)
    return fsm, out


# --------------------------------------------------------------------------- model


def random_model(n_classes: int = 5, seed: int = 0, position_window: int = 0) -> SSTGCN:
    """An eval-mode model with non-trivial BatchNorm statistics (so folding is really tested).

    `position_window` > 0: the position pool over that many frames, with far-from-uniform weights.
    """
    import torch

    from services.recognizer.model import SSTGCN, ModelConfig
    from services.recognizer.preprocess import PreprocessConfig

    torch.manual_seed(seed)
    pool = {"pool": "position", "window": position_window} if position_window else {}
    m = SSTGCN(ModelConfig(in_channels=PreprocessConfig().n_features, n_classes=n_classes, **pool))
    with torch.no_grad():
        if position_window:
            m.time_logits.normal_(0.0, 1.5)
        for bn in m.norms:
            bn.running_mean.normal_(0.0, 0.1)
            bn.running_var.uniform_(0.5, 2.0)
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.normal_(0.0, 0.1)
    return m.eval()


def tiny_train_config(out: Path, **overrides: object) -> TrainConfig:
    """Small windows and batches: many cheap steps, so a few seconds of training suffice."""
    from services.recognizer.training.train_config import TrainConfig

    base: dict[str, object] = dict(
        data=out,
        out=out,
        window=10,
        idle=False,
        epochs=6,
        batch_size=8,
        train_stride=2,
        eval_stride=2,
        split=(0.5, 0.25, 0.25),
        progress=False,
        plots=True,
        seed=0,
    )
    return TrainConfig(**{**base, **overrides})  # type: ignore[arg-type]


# --------------------------------------------------------------------------- robot


def snapshot(sim: SawyerSim) -> tuple:
    """The controller's setpoint (copied), its motion and the sim time."""
    q, qd = sim.setpoint()
    return q.copy(), qd.copy(), sim.motion, sim.sim_time


def unchanged(sim: SawyerSim, snap: tuple) -> bool:
    """Whether nothing moved since `snapshot`: same setpoint, same motion, no step taken."""
    q, qd, motion, t = snap
    q2, qd2 = sim.setpoint()
    return np.array_equal(q, q2) and np.array_equal(qd, qd2) and sim.motion is motion and sim.sim_time == t
