"""The compose services on namespace hosts (tests/deploy/netns.py), and what an observer host
records of them: shared by tests/deploy/test_netns.py and bench/netns.py.

The commands are deploy/compose.yaml's, parsed here (tests/deploy/test_compose.py reads the same
file through `compose()`), with only the router's address changed: compose's `zenoh-router` is
the router host's address on the bridge. The router itself is `teleop router`, listening on
that address, in the role of the official eclipse/zenoh image.
"""

from __future__ import annotations

import datetime
import json
import re
import socket
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from services.demo_report import ObservationSample, Report, StateSample, score
from tests.deploy.netns import Proc, Topology

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "deploy" / "compose.yaml"
SERVICES = ("robot", "recognizer", "operator")
ROUTER_PORT = 7447


def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def compose_command(name: str, endpoint: str) -> tuple[list[str], dict[str, str]]:
    """Service `name`'s compose command (without the leading `teleop`), its --connect set to
    `endpoint`, and its compose environment."""
    svc = compose()["services"][name]
    cmd = list(svc["command"])
    if cmd[:2] != ["teleop", name] or "--connect" not in cmd:
        raise ValueError(f"compose service {name}: expected 'teleop {name} --connect ...', got {cmd}")
    cmd[cmd.index("--connect") + 1] = endpoint
    return cmd[1:], {k: str(v) for k, v in (svc.get("environment") or {}).items()}


def scripted_operator(cmd: list[str], script: str, seed: int = 0) -> list[str]:
    """The compose operator command for a finite, scored run as the demo makes it
    (services/demo.py): compose's --loop dropped, the script, its seed and no linger added."""
    return [a for a in cmd if a != "--loop"] + ["--script", script, "--seed", str(seed), "--linger-s", "0"]


def set_flag(cmd: list[str], flag: str, value: str) -> list[str]:
    out = list(cmd)
    if flag in out:
        out[out.index(flag) + 1] = value
    else:
        out += [flag, value]
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def log_time(line: str) -> float:
    """Unix time of a service log line ('HH:MM:SS.mmm L [name] ...', local time, today)."""
    hms = datetime.datetime.strptime(line[:12], "%H:%M:%S.%f").time()
    now = datetime.datetime.now()
    t = datetime.datetime.combine(now.date(), hms)
    if t - now > datetime.timedelta(hours=12):  # written just before midnight
        t -= datetime.timedelta(days=1)
    return t.timestamp()


class Recording:
    """What the observer process printed, parsed on demand (see tests/deploy/observer.py)."""

    def __init__(self, proc: Proc) -> None:
        self.proc = proc
        self._read = 0
        self.lines: dict[tuple[str, str], list[dict]] = {}
        self.peers: dict[str, set[str]] = {}
        self.ready = False

    def update(self) -> Recording:
        lines = self.proc.lines
        end = len(lines)
        for text in lines[self._read : end]:
            if not text.startswith("{"):
                continue  # a log line
            try:
                line = json.loads(text)
            except json.JSONDecodeError:
                continue
            kind = line["k"]
            if kind == "ready":
                self.ready = True
            elif kind == "peers":
                self.peers[line["s"]] = set(line["peers"])
            else:
                self.lines.setdefault((line["s"], kind), []).append(line)
        self._read = end
        if self.proc.poll() is not None and not self.ready:
            raise RuntimeError(f"the observer exited ({self.proc.poll()}):\n{self.proc.output(30)}")
        return self

    def get(self, session: str, kind: str) -> list[dict]:
        return self.update().lines.get((session, kind), [])

    def latest(self, session: str, kind: str) -> dict | None:
        got = self.get(session, kind)
        return got[-1] if got else None

    def wait(self, pred: Callable[[], object], timeout: float, what: str, procs: list[Proc] = ()) -> float:
        """Seconds until `pred()` is true; raises naming `what` (and a dead process) otherwise."""
        t0 = time.monotonic()
        while True:
            self.update()
            value = pred()
            if value:
                return time.monotonic() - t0
            for p in procs:
                if p.poll() is not None:
                    raise AssertionError(
                        f"{p.name} exited ({p.poll()}) while waiting for {what}:\n{p.output(30)}"
                    )
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
            time.sleep(0.05)

    def clear(self, session: str) -> None:
        """Forget what was recorded of `session` (a new scored run starts)."""
        self.update()
        for key in [k for k in self.lines if k[0] == session]:
            del self.lines[key]

    def score(self, session: str) -> Report:
        """The demo's verdict (services/demo_report.score) over what was recorded of `session`."""
        obs = [
            ObservationSample(o["seq"], o["ft"], o["truth"], np.zeros((2, 2), np.float32))
            for o in self.get(session, "obs")
        ]
        states = [
            StateSample(s["t"], s["mode"], s["ex"], s["st"], tuple(s["pos"]))
            for s in sorted(self.get(session, "state"), key=lambda s: s["t"])
        ]
        return score(obs, states)


class Deployment:
    """A router host, service hosts and an observer host on one Topology."""

    def __init__(self, topo: Topology, router_host: str = "router", observer_host: str = "watch") -> None:
        self.topo = topo
        self.router_host = router_host
        self.observer_host = observer_host
        address = topo[router_host].address
        # compose's port on the bridge; on loopback a free one (this machine's 7447 may be taken)
        self.port = _free_port() if topo.loopback else ROUTER_PORT
        self.endpoint = f"tcp/{address}:{self.port}"
        self.router: Proc | None = None
        self.observer: Proc | None = None
        self.recording: Recording | None = None
        self.services: dict[str, Proc] = {}

    def start_router(self, timeout: float = 60.0) -> Proc:
        self.router = self.topo.start(self.router_host, ["router", "--listen", self.endpoint], name="router")
        self.router.wait_for("router ready", timeout)
        return self.router

    def start_observer(self, sessions: list[str], timeout: float = 60.0) -> Recording:
        args = ["-m", "tests.deploy.observer", "--connect", self.endpoint]
        for s in sessions:
            args += ["--session", s]
        self.observer = self.topo.run_python(self.observer_host, args, name="observer")
        self.recording = Recording(self.observer)
        self.recording.wait(lambda: self.recording.ready, timeout, "the observer", [self.observer])
        return self.recording

    def start(
        self, host: str, service: str, args: list[str], env: dict[str, str] | None = None, name: str = ""
    ) -> Proc:
        proc = self.topo.start(host, args, env=env, name=name or host)
        self.services[name or host] = proc
        return proc

    def start_compose(
        self,
        service: str,
        host: str | None = None,
        session: str | None = None,
        extra: Callable[[list[str]], list[str]] | None = None,
        name: str = "",
        env: dict[str, str] | None = None,
    ) -> Proc:
        """Compose's `service` on `host` (default: the host named like it), `extra` applied to
        its command, `env` over compose's environment."""
        cmd, compose_env = compose_command(service, self.endpoint)
        if extra is not None:
            cmd = extra(cmd)
        full_env = {**compose_env, **(env or {})}
        if session is not None:
            full_env["TELEOP_NET_SESSION_ID"] = session
        if service == "operator" and self.topo.loopback:  # compose's 8080 is this machine's own
            cmd = set_flag(set_flag(cmd, "--console-port", str(_free_port())), "--console-host", "127.0.0.1")
        return self.start(host or service, service, cmd, env=full_env, name=name or host or service)

    def wait_peers(self, session: str, services: set[str], timeout: float, procs: list[Proc] = ()) -> float:
        assert self.recording is not None
        try:
            return self.recording.wait(
                lambda: services <= self.recording.peers.get(session, set()),
                timeout,
                f"{sorted(services)} on session {session}",
                list(procs) or list(self.services.values()),
            )
        except AssertionError as exc:
            tails = "\n".join(f"--- {n}:\n{p.output(8)}" for n, p in self.services.items())
            raise AssertionError(f"{exc}; the services' last lines:\n{tails}") from None

    # ---------------------------------------------------------------- scored runs and faults
    def operator_done(self, session: str) -> bool:
        """The operator's heartbeat says its source ended (the demo's end-of-script signal)."""
        assert self.recording is not None
        return any(
            h["service"] == "operator" and h["status"] == "done" for h in self.recording.get(session, "hb")
        )

    def wait_still(self, session: str, timeout: float = 30.0, quiet_s: float = 0.5) -> float:
        """Until `session`'s robot has not been executing for `quiet_s` (an earlier run's action
        carried into a new recording reads as a command during its first idle stretch)."""
        rec = self.recording
        assert rec is not None

        def still() -> bool:
            states = rec.get(session, "state")
            if not states or states[-1]["rx"] < time.time() - 1.0:
                return False
            recent = [s for s in states if s["t"] > states[-1]["t"] - quiet_s]
            return states[-1]["t"] - states[0]["t"] >= quiet_s and all(
                s["mode"] != "executing" for s in recent
            )

        return rec.wait(
            still, timeout, f"session {session}'s robot to stop executing", list(self.services.values())
        )

    def start_script(
        self, host: str, session: str, script: str, env: dict[str, str] | None = None, seed: int = 0
    ) -> Proc:
        """Compose's operator on `host` playing `script` once the robot is still, the recording
        of `session` started afresh."""
        assert self.recording is not None
        self.wait_still(session)
        self.recording.clear(session)
        return self.start_compose(
            "operator",
            host=host,
            session=session,
            extra=lambda c: scripted_operator(c, script, seed),
            env=env,
        )

    def run_script(
        self,
        host: str,
        session: str,
        script: str,
        env: dict[str, str] | None = None,
        timeout: float = 240.0,
        seed: int = 0,
    ) -> Report:
        """Compose's operator on `host` playing `script` to its end (+ the demo's 1.5 s tail),
        then stopped; the demo's verdict over what the observer recorded meanwhile."""
        assert self.recording is not None
        op = self.start_script(host, session, script, env, seed)
        try:
            self.recording.wait(
                lambda: self.operator_done(session),
                timeout,
                f"the end of {script!r}",
                list(self.services.values()),
            )
            time.sleep(1.5)
        finally:
            op.stop()
            del self.services[op.name]
        return self.recording.score(session)

    def robot_drop(self, session: str, robot: str, seconds: float, timeout: float = 30.0) -> dict:
        """Take the `robot` host's link down for `seconds` while it executes; what it did.

        hold_s: link down -> the robot's watchdog decision (its log line; the states it published
        meanwhile may never arrive); recovery_s: link up -> the first state executing again;
        stale: commands refused as older than their TTL (the dead link's backlog, delivered late);
        max_applied_age_s: the oldest command, at the moment it was applied, among those the robot
        followed after the link returned (its state's last_command_id, matched to the observer's
        copy of the command); carried_command: the id the robot's first state after the return
        still acknowledged from before the drop (left out of max_applied_age_s; None if none)."""
        rec, proc = self.recording, self.services[robot]
        assert rec is not None
        before = rec.latest(session, "state")
        if before is None or before["mode"] != "executing":
            raise AssertionError(f"the robot is not executing before the drop: {before}")
        n_states, n_log = len(rec.get(session, "state")), len(proc.lines)
        down, up = self.topo.drop_link(robot, seconds)

        def back() -> dict | None:
            return next(
                (s for s in rec.get(session, "state")[n_states:] if s["t"] > up and s["mode"] == "executing"),
                None,
            )

        rec.wait(back, timeout, f"the robot executing again after a {seconds} s drop", [proc])
        states = rec.get(session, "state")[n_states:]
        trips = [ln for ln in proc.lines[n_log:] if "watchdog: " in ln and "holding" in ln]
        after = rec.latest(session, "state")
        assert after is not None
        cmds = {c["id"]: c for c in rec.get(session, "cmd")}
        # each command the robot took after the link came back: a last_command_id first seen then
        followed_before = {s["lc"] for s in rec.get(session, "state") if s["t"] <= up}
        first_seen: dict[int, float] = {}
        for s in states:
            if s["t"] > up and s["lc"] not in followed_before:
                first_seen.setdefault(s["lc"], s["t"])
        # After a drop longer than zenoh's lease the session closed and the states the robot
        # published meanwhile were never delivered: the first state after the link returns still
        # acknowledges the last command it applied before the drop. That one (issued before the
        # link went down) was not applied after the return; it is left out, and named.
        carried = None
        lost = not any(down < s["t"] <= up for s in states)  # nothing published in the drop arrived
        if first_seen and lost:
            first = min(first_seen, key=first_seen.get)
            if first in cmds and cmds[first]["issued"] < down:
                carried = first
                del first_seen[first]
        ages = [first_seen[i] - cmds[i]["issued"] for i in first_seen if i in cmds]
        return {
            "link_down_s": round(up - down, 3),
            "hold_s": round(log_time(trips[0]) - down, 3) if trips else None,
            "recovery_s": round(back()["t"] - up, 3),
            "stale": after["c"].get("stale", 0) - before["c"].get("stale", 0),
            "watchdog_trips": after["c"].get("watchdog", 0) - before["c"].get("watchdog", 0),
            "max_applied_age_s": round(max(ages), 3) if ages else None,
            "carried_command": carried,
        }

    def operator_drop(
        self, session: str, operator: str, seconds: float, action: str, timeout: float = 30.0
    ) -> dict:
        """Take the `operator` host's link down for `seconds` while `action` is commanded.

        fsm_hold_s: link down -> the recognizer's first hold command (no observation);
        resume_s: link up -> `action` commanded again; partial_window_commands: recognitions
        with the FSM executing from a window not yet full (must be none); console: the
        operator's own console (/api/state, from its host) 1.6 s into the drop."""
        rec = self.recording
        assert rec is not None
        n_cmd, n_rec = len(rec.get(session, "cmd")), len(rec.get(session, "rec"))
        down = self.topo.link_down(operator)
        time.sleep(min(1.6, seconds))
        console = self.console(operator, "127.0.0.1:8080")
        time.sleep(max(0.0, seconds - (time.time() - down)))
        up = self.topo.link_up(operator)

        def resumed() -> dict | None:
            return next(
                (c for c in rec.get(session, "cmd")[n_cmd:] if c["rx"] > up and c["action"] == action), None
            )

        rec.wait(resumed, timeout, f"{action} commanded again after the operator's link returned")
        cmds = rec.get(session, "cmd")[n_cmd:]
        holds = [c for c in cmds if c["action"] == "hold" and c["issued"] > down]
        recs = rec.get(session, "rec")[n_rec:]
        return {
            "link_down_s": round(up - down, 3),
            "fsm_hold_s": round(holds[0]["issued"] - down, 3) if holds else None,
            "hold_reason": holds[0]["reason"] if holds else None,
            "resume_s": round(resumed()["issued"] - up, 3),
            "partial_window_commands": sum(1 for r in recs if r["fsm"] == "executing" and r["fill"] < 1.0),
            "console": console,
        }

    def console(self, host: str, at: str, operator: str | None = None) -> dict | None:
        """GET /api/state of the operator console at `at` (host:port) from `host`, with the token
        the `operator` process (default: the one on `host`) printed in its console URL (bound off
        loopback, as compose binds it, the console makes one); None if it did not answer."""
        proc = self.services[operator or host]
        urls = [ln for ln in proc.lines if "operator console: http" in ln]
        token = re.search(r"[?&]token=([^\s&]+)", urls[-1]) if urls else None
        auth = ["-H", f"Authorization: Bearer {token.group(1)}"] if token else []
        out = self.topo.run(
            host, ["curl", "-sS", "-m", "3", "-H", "Host: 127.0.0.1", *auth, f"http://{at}/api/state"]
        )
        if out.returncode != 0:
            return None
        return json.loads(out.stdout)
