"""`rospy` for `teleop intera-run`: node, clock, rate, sleep, logging, shutdown, parameters and
the two services the SDK's examples call (IK and FK), on the run's one robot.

The clock is the robot's (`connection.Robot.now`): sim time with `--sim`, the wall clock against
the robot service. `--duration S` (or Ctrl-C, or `signal_shutdown`) makes `is_shutdown()` true;
a `sleep` or `Rate.sleep` under way then raises `ROSInterruptException`, as rospy's does, and
intera-run treats that as the script's end. Topics are stand-ins: a publisher or subscriber
says once that the simulated robot has no such topic.
"""

from __future__ import annotations

import logging
import sys
import threading
import time as _time
from collections.abc import Callable
from typing import Any

from . import messages as m
from .connection import current

log = logging.getLogger("rospy")


class ROSException(Exception):
    pass


class ROSInterruptException(ROSException, KeyboardInterrupt):
    """Raised by sleep() when the node shuts down (rospy's is also a KeyboardInterrupt)."""


class ROSInitException(ROSException):
    pass


class ServiceException(ROSException):
    pass


Time = m.Time
Duration = m.Duration


class _Node:
    def __init__(self) -> None:
        self.name = "/unnamed"
        self.initialized = False
        self.deadline: float | None = None
        self.hooks: list[Callable[..., Any]] = []
        self.reason = ""
        self.params: dict[str, Any] = {}
        self.hooks_run = False
        self.lock = threading.Lock()


_node = _Node()


def _reset(deadline: float | None) -> None:
    """A fresh node state for one run (intera-run calls it before the script starts)."""
    global _node
    _node = _Node()
    _node.deadline = deadline
    m.Time._clock = staticmethod(lambda: current().now())


def init_node(name: str, argv: Any = None, anonymous: bool = False, log_level: Any = None, **_: Any) -> None:
    _node.name = "/" + name.lstrip("/") + (f"_{int(_time.time() * 1000) % 100000}" if anonymous else "")
    _node.initialized = True


def get_name() -> str:
    return _node.name


def myargv(argv: list[str] | None = None) -> list[str]:
    """The arguments without ROS remappings (name:=value)."""
    return [a for a in (sys.argv if argv is None else argv) if ":=" not in a]


def get_time() -> float:
    return current().now()


def get_rostime() -> m.Time:
    return m.Time.now()


def is_shutdown() -> bool:
    robot = current()
    if not robot.shutdown.is_set() and _node.deadline is not None and robot.now() >= _node.deadline:
        signal_shutdown("--duration reached")
    return robot.shutdown.is_set()


def on_shutdown(hook: Callable[..., Any]) -> None:
    _node.hooks.append(hook)


def signal_shutdown(reason: str) -> None:
    robot = current()
    if not robot.shutdown.is_set():
        _node.reason = reason
        robot.shutdown.set()


def run_shutdown_hooks() -> None:
    """The on_shutdown hooks, once, in the order registered (intera-run calls it at the end)."""
    with _node.lock:
        if _node.hooks_run:
            return
        _node.hooks_run = True
    current().shutdown.set()
    for hook in _node.hooks:
        try:
            try:
                hook(_node.reason)
            except TypeError:
                hook()
        except Exception as exc:  # a failing hook must not hide the others
            logerr("shutdown hook %s failed: %r", getattr(hook, "__name__", hook), exc)


def _seconds(d: Any) -> float:
    return d.to_sec() if isinstance(d, m.Time) else float(d)


def sleep(duration: Any) -> None:
    """Sleep on the run's clock; ROSInterruptException if the node shuts down meanwhile."""
    robot = current()
    if is_shutdown():
        raise ROSInterruptException("ROS shutdown request")
    s = _seconds(duration)
    if _node.deadline is not None:
        s = min(s, max(0.0, _node.deadline - robot.now()))
    _tick_until(robot.now() + s)
    if is_shutdown():
        raise ROSInterruptException("ROS shutdown request")


def _tick_until(t: float) -> None:
    robot = current()
    while True:
        left = t - robot.now()
        if left <= 1e-9 or robot.shutdown.is_set():
            return
        step = min(left, 0.05)
        robot.sleep(step)
        for fire in list(getattr(robot, "on_tick", [])):
            fire(robot.now())


class Rate:
    """Sleeps so that a loop runs at `hz` on the run's clock (rospy.Rate)."""

    def __init__(self, hz: float, reset: bool = False) -> None:
        self.period = 1.0 / float(hz)
        self.last = current().now()

    def remaining(self) -> m.Duration:
        return m.Duration(max(0.0, self.last + self.period - current().now()))

    def sleep(self) -> None:
        now = current().now()
        if now - self.last > self.period * 2:  # fell behind (or the clock jumped): start over
            self.last = now
        sleep(max(0.0, self.last + self.period - now))
        self.last += self.period


def spin() -> None:
    while not is_shutdown():
        try:
            sleep(0.1)
        except ROSInterruptException:
            return


# ---------------------------------------------------------------- logging


def _log(level: str, msg: Any, *args: Any) -> None:
    text = str(msg) % args if args else str(msg)
    stream = sys.stderr if level in ("WARN", "ERROR", "FATAL") else sys.stdout
    print(f"[{level}] [{current().now():.3f}]: {text}", file=stream, flush=True)


def loginfo(msg: Any, *args: Any, **_: Any) -> None:
    _log("INFO", msg, *args)


def logwarn(msg: Any, *args: Any, **_: Any) -> None:
    _log("WARN", msg, *args)


def logerr(msg: Any, *args: Any, **_: Any) -> None:
    _log("ERROR", msg, *args)


def logfatal(msg: Any, *args: Any, **_: Any) -> None:
    _log("FATAL", msg, *args)


def logdebug(msg: Any, *args: Any, **_: Any) -> None:
    if log.isEnabledFor(logging.DEBUG):
        _log("DEBUG", msg, *args)


_throttled: dict[tuple[str, str], float] = {}


def _throttle(level: Callable[..., None], period: float, msg: Any, *args: Any) -> None:
    key = (level.__name__, str(msg))
    now = _time.monotonic()
    if now - _throttled.get(key, -1e9) >= period:
        _throttled[key] = now
        level(msg, *args)


def loginfo_throttle(period: float, msg: Any, *args: Any) -> None:
    _throttle(loginfo, period, msg, *args)


def logwarn_throttle(period: float, msg: Any, *args: Any) -> None:
    _throttle(logwarn, period, msg, *args)


def logerr_throttle(period: float, msg: Any, *args: Any) -> None:
    _throttle(logerr, period, msg, *args)


def loginfo_once(msg: Any, *args: Any) -> None:
    _throttle(loginfo, 1e18, msg, *args)


# ---------------------------------------------------------------- parameters

_DEFAULT_PARAMS = {
    "/manifest/robot_class": "sawyer",
    "/robot_config/jointnames": [f"right_j{i}" for i in range(7)],
    "/robot_config/limb_names": ["right"],
}


def get_param(name: str, default: Any = KeyError) -> Any:
    key = "/" + name.lstrip("/~")
    if key in _node.params:
        return _node.params[key]
    if key in _DEFAULT_PARAMS:
        return _DEFAULT_PARAMS[key]
    if default is KeyError:
        raise KeyError(name)
    return default


def set_param(name: str, value: Any) -> None:
    _node.params["/" + name.lstrip("/~")] = value


def has_param(name: str) -> bool:
    key = "/" + name.lstrip("/~")
    return key in _node.params or key in _DEFAULT_PARAMS


def search_param(name: str) -> str | None:
    return "/" + name.lstrip("/~") if has_param(name) else None


# ---------------------------------------------------------------- topics: stand-ins


class Publisher:
    """Accepts publish() and says once that the simulated robot has no such topic."""

    def __init__(self, name: str, data_class: Any = None, queue_size: int | None = None, **_: Any) -> None:
        self.name = name

    def publish(self, *args: Any, **kwargs: Any) -> None:
        current().note_once(
            f"pub:{self.name}",
            f"topic {self.name!r}: the simulated robot has no such topic; messages are dropped",
        )

    def get_num_connections(self) -> int:
        return 0

    def unregister(self) -> None:
        pass


class Subscriber:
    def __init__(self, name: str, data_class: Any = None, callback: Any = None, **_: Any) -> None:
        self.name = name
        current().note_once(f"sub:{name}", f"topic {name!r}: the simulated robot publishes no such topic")

    def unregister(self) -> None:
        pass


def wait_for_message(topic: str, topic_type: Any, timeout: float | None = None) -> Any:
    raise ROSException(f"topic {topic!r}: the simulated robot publishes no such topic")


# ---------------------------------------------------------------- services: IK and FK

_SERVICES = {
    "ExternalTools/right/PositionKinematicsNode/IKService": "ik",
    "ExternalTools/right/PositionKinematicsNode/FKService": "fk",
}


def _service_kind(name: str) -> str | None:
    return _SERVICES.get(name.lstrip("/"))


def wait_for_service(service: str, timeout: float | None = None) -> None:
    if _service_kind(service) is None:
        raise ROSException(f"service {service!r}: the simulated robot has only {sorted(_SERVICES)}")


class ServiceProxy:
    """The IK and FK services of the robot (others: ServiceException naming what exists)."""

    def __init__(self, name: str, service_class: Any, persistent: bool = False, **_: Any) -> None:
        self.name = name
        self.kind = _service_kind(name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.call(*args, **kwargs)

    def call(self, req: Any = None, **kwargs: Any) -> Any:
        from .interface import solve_fk, solve_ik

        if self.kind is None:
            raise ServiceException(f"service {self.name!r}: the simulated robot has only {sorted(_SERVICES)}")
        return solve_ik(req) if self.kind == "ik" else solve_fk(req)

    def wait_for_service(self, timeout: float | None = None) -> None:
        wait_for_service(self.name, timeout)

    def close(self) -> None:
        pass
