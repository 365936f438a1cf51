"""The one robot an SDK script talks to inside `teleop intera-run`: the robot service over Zenoh
(`RemoteRobot`, the default) or a simulation in this process (`LocalRobot`, `--sim`).

Both answer the same `call(method, **args)` as the robot's request/reply API (`RobotApi`), so a
script behaves the same either way: the arguments are checked by the same strict models and
refused with the same messages. They differ in their clock: `--sim` runs on the simulation's
(each `rospy.sleep` steps it, as fast as the machine goes unless `--realtime`), the remote robot
on the wall clock while the robot service steps its sim in real time.
"""

from __future__ import annotations

import abc
import threading
import time
from typing import Any

from ..client import RemoteError, RobotClient
from ..intera.errors import CommandRefused

#: Seconds a call that does not move the arm may take to answer (generous: on a 2-core machine
#: under a load average of 45 the robot service took over 10 s to answer a getter).
QUICK_S = 30.0


class Robot(abc.ABC):
    """The robot behind the SDK classes of one `intera-run`."""

    is_sim: bool

    def __init__(self) -> None:
        self.shutdown = threading.Event()
        self.notes: set[str] = set()

    @abc.abstractmethod
    def call(self, method: str, wait_s: float | None = None, **args: Any) -> Any:
        """One API call; RemoteError carries a refusal."""

    @abc.abstractmethod
    def now(self) -> float:
        """The run's clock, s (rospy.get_time)."""

    @abc.abstractmethod
    def sleep(self, seconds: float) -> None:
        """Let `seconds` of the run's clock pass."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the robot (the in-process sim, or the Zenoh session)."""

    def note_once(self, key: str, text: str) -> None:
        """Print `text` the first time `key` is seen (a stand-in saying what the sim lacks)."""
        if key not in self.notes:
            self.notes.add(key)
            print(f"[intera-run] {text}", flush=True)


class LocalRobot(Robot):
    """An in-process SawyerSim behind the robot service's own API object (no network)."""

    is_sim = True

    def __init__(self, realtime: bool = False) -> None:
        super().__init__()
        from ..service import RobotApi, RobotRuntime
        from ..settings import RobotSettings

        self.runtime = RobotRuntime(RobotSettings(realtime=realtime, camera_hz=0), "intera-run")
        self.sim = self.runtime.sim
        self.api = RobotApi(self.runtime)

    def call(self, method: str, wait_s: float | None = None, **args: Any) -> Any:
        why = self.api.check(method)
        if why:
            raise RemoteError(f"{method}: {why}")
        try:
            return self.api.run(method, args)
        except (CommandRefused, TypeError, ValueError) as exc:
            raise RemoteError(f"{method}: {type(exc).__name__}: {exc}") from None

    def now(self) -> float:
        return self.sim.sim_time

    def sleep(self, seconds: float) -> None:
        # steps even after shutdown: the shutdown hooks' waits (a head turning back) need time
        end = self.sim.sim_time + max(0.0, seconds)
        while self.sim.sim_time < end - 1e-9:
            self.sim.step(max(1, min(24, int(round((end - self.sim.sim_time) / self.sim.dt)))))

    def close(self) -> None:
        self.runtime.close()


class RemoteRobot(Robot):
    """The robot service (`teleop robot`) over Zenoh request/reply."""

    is_sim = False

    def __init__(self, session_id: str, connect: list[str]) -> None:
        super().__init__()
        self.client = RobotClient(session_id=session_id, connect=connect, timeout_s=QUICK_S)

    def call(self, method: str, wait_s: float | None = None, **args: Any) -> Any:
        return self.client.call(method, wait_s=wait_s, **args)

    def now(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))

    def close(self) -> None:
        self.client.close()


_current: Robot | None = None


def current() -> Robot:
    """The run's robot (set by intera-run before the script starts)."""
    if _current is None:
        raise RuntimeError("no robot: the Intera compatibility modules run only inside `teleop intera-run`")
    return _current


def set_current(robot: Robot | None) -> None:
    global _current
    _current = robot
