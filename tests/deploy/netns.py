"""Hosts as Linux network namespaces joined by veth pairs to a bridge: the compose topology
without Docker, with links that can really go down.

    with Topology(["router", "robot", "recognizer", "operator"]) as topo:
        router = topo.start("router", ["router", "--listen", f"tcp/{topo['router'].address}:7447"])
        topo.link_down("robot"); ...; topo.link_up("robot")

Nothing is added to the machine's own (root) namespace. Every host, and the "switch" that holds
the bridge, is an *anonymous* namespace held open by a keeper process (`unshare --net sh -c ...`)
that exits within half a second of the process that made it, however that one ends (SIGKILL
included). The namespaces have no names (no /var/run/netns entry, nothing to sweep): a namespace
is freed by the kernel, with its veth ends and bridge, once no process is left in it. Processes
started on a host (`Topology.start`) run under `nsenter --net=/proc/KEEPER/ns/net`, ask the
kernel for SIGTERM when their parent dies (services/cli.py die_with_parent), and on close every
process still in one of this topology's namespaces is killed (found by the namespace's inode,
which only this topology's processes have). Addresses are 10.77.0.x/24, on the veths inside
these namespaces only; the traffic never leaves them.

`skip_reason()` says why namespaces cannot be made here (not root, no `unshare`/`nsenter`/`ip`,
a kernel or container that refuses CLONE_NEWNET), or None.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SUBNET = "10.77.0"  # /24 on the bridge; host i gets SUBNET.(i + 1)
IFACE = "eth0"  # each host's end of its veth pair (names are per namespace: no clash)
# The keeper: polls its owner; once that is gone, it ends every other process in its namespace
# (SIGTERM, SIGKILL 2 s later; `-ef` compares the namespaces' inodes without a fork per process)
# and exits, and the kernel frees the namespace. sh stays (no exec).
_KEEPER = """
while kill -0 {owner} 2>/dev/null; do sleep 0.5; done
for sig in TERM KILL; do
  for p in /proc/[0-9]*; do
    [ "${{p#/proc/}}" != $$ ] && [ $p/ns/net -ef /proc/$$/ns/net ] && kill -$sig ${{p#/proc/}} 2>/dev/null
  done
  [ $sig = TERM ] && sleep 2
done
"""
_TOOLS = ("ip", "unshare", "nsenter")


class NetnsError(RuntimeError):
    """A namespace, link or address could not be set up (the command and its error are named)."""


def skip_reason() -> str | None:
    """Why this machine cannot run namespace tests (a pytest skip message), or None if it can."""
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_SYS_ADMIN + CAP_NET_ADMIN); run as root, as CI does"
    missing = [t for t in _TOOLS if shutil.which(t) is None]
    if missing:
        return f"missing {', '.join(missing)} (iproute2 / util-linux)"
    probe = subprocess.run(
        ["unshare", "--net", "ip", "link", "add", "probe0", "type", "veth", "peer", "name", "probe1"],
        capture_output=True,
        text=True,
        timeout=10,
    )
    if probe.returncode != 0:
        return f"cannot create a network namespace with a veth pair here: {probe.stderr.strip()}"
    return None


def _run(argv: list[str], timeout: float = 10.0) -> str:
    out = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    if out.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: {out.stderr.strip() or out.stdout.strip()}")
    return out.stdout


def _ns_inode(pid: int) -> int | None:
    try:
        return os.stat(f"/proc/{pid}/ns/net").st_ino
    except OSError:
        return None


def pids_in(inodes: set[int]) -> list[int]:
    """Live processes whose network namespace is one of `inodes` (zombies have none)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and _ns_inode(int(entry)) in inodes:
            found.append(int(entry))
    return found


class Proc:
    """A process on a host: its Popen, and its output lines collected by a thread."""

    def __init__(self, name: str, popen: subprocess.Popen) -> None:
        self.name = name
        self.popen = popen
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._pump, daemon=True, name=f"out-{name}")
        self._thread.start()

    def _pump(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def output(self, last: int | None = None) -> str:
        lines = self.lines if last is None else self.lines[-last:]
        return "\n".join(lines)

    def wait_for(self, needle: str, timeout: float, start: int = 0) -> str:
        """The first output line (from index `start`) containing `needle`; raises on exit or timeout."""
        deadline = time.monotonic() + timeout
        while True:
            for line in self.lines[start:]:
                if needle in line:
                    return line
            if self.popen.poll() is not None:
                self._thread.join(2.0)
                for line in self.lines[start:]:
                    if needle in line:
                        return line
                raise RuntimeError(
                    f"{self.name} exited ({self.popen.returncode}) before {needle!r}:\n{self.output(30)}"
                )
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.name}: no {needle!r} within {timeout:.0f} s:\n{self.output(30)}")
            time.sleep(0.05)

    def wait(self, timeout: float) -> int:
        rc = self.popen.wait(timeout)
        self._thread.join(2.0)
        return rc

    def stop(self, timeout: float = 8.0) -> int:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._thread.join(2.0)
        return self.popen.returncode


@dataclass
class Host:
    """One namespace: its keeper process, its address on the bridge (None for the switch)."""

    name: str
    keeper: subprocess.Popen | None  # None: the machine's own namespace (Topology(loopback=True))
    address: str | None
    inode: int

    @property
    def netns(self) -> str:
        assert self.keeper is not None, "a loopback host has no namespace of its own"
        return f"/proc/{self.keeper.pid}/ns/net"

    def wrap(self, argv: list[str]) -> list[str]:
        """`argv` as run inside this host's namespace."""
        return argv if self.keeper is None else ["nsenter", f"--net={self.netns}", *argv]

    def ip(self, *args: str) -> str:
        return _run(self.wrap(["ip", *args]))


@dataclass
class Topology:
    """Hosts on one bridge, each in its own namespace (see the module docstring).

    `loopback=True`: the same hosts, all in this machine's namespace at 127.0.0.1 (the baseline
    the namespace figures are compared with; no links to take down)."""

    hosts_wanted: list[str]
    loopback: bool = False
    hosts: dict[str, Host] = field(default_factory=dict)
    procs: list[Proc] = field(default_factory=list)
    switch: Host | None = None
    _closed: bool = False

    # ---------------------------------------------------------------- set-up and tear-down
    def __enter__(self) -> Topology:
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def _namespace(self, name: str, address: str | None) -> Host:
        keeper = subprocess.Popen(
            ["unshare", "--net", "sh", "-c", _KEEPER.format(owner=os.getpid())],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        # unshare execs sh in the new namespace: wait until the pid's namespace is no longer ours
        ours = _ns_inode(os.getpid())
        deadline = time.monotonic() + 5.0
        while (inode := _ns_inode(keeper.pid)) in (None, ours):
            if keeper.poll() is not None or time.monotonic() > deadline:
                raise NetnsError(f"the namespace keeper of {name} did not start (exit {keeper.poll()})")
            time.sleep(0.01)
        assert inode is not None
        host = Host(name, keeper, address, inode)
        host.ip("link", "set", "lo", "up")
        return host

    def _build(self) -> None:
        if len(set(self.hosts_wanted)) != len(self.hosts_wanted) or len(self.hosts_wanted) > 250:
            raise NetnsError(f"host names must be unique, at most 250: {self.hosts_wanted}")
        if self.loopback:
            inode = _ns_inode(os.getpid())
            assert inode is not None
            self.hosts = {name: Host(name, None, "127.0.0.1", inode) for name in self.hosts_wanted}
            return
        self.switch = self._namespace("switch", None)
        self.switch.ip("link", "add", "br0", "type", "bridge")
        self.switch.ip("link", "set", "br0", "up")
        for i, name in enumerate(self.hosts_wanted):
            host = self._namespace(name, f"{SUBNET}.{i + 1}")
            self.hosts[name] = host
            port = f"p{i}"  # the switch's end; per-namespace names, so no clash with anyone's
            self.switch.ip(
                "link", "add", port, "type", "veth", "peer", "name", IFACE, "netns", str(host.keeper.pid)
            )
            self.switch.ip("link", "set", port, "master", "br0", "up")
            host.ip("addr", "add", f"{host.address}/24", "dev", IFACE)
            host.ip("link", "set", IFACE, "up")
        for host in self.hosts.values():  # a link is up once its carrier is (both ends up)
            self._wait_carrier(host)

    def _wait_carrier(self, host: Host, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while "LOWER_UP" not in host.ip("link", "show", IFACE):
            if time.monotonic() > deadline:
                raise NetnsError(f"{host.name}: {IFACE} has no carrier after {timeout:.0f} s")
            time.sleep(0.02)

    def _namespaces(self) -> list[Host]:
        """The hosts with a namespace (and keeper) of their own, the switch included."""
        every = [*self.hosts.values(), *([self.switch] if self.switch else [])]
        return [h for h in every if h.keeper is not None]

    def inodes(self) -> set[int]:
        return {h.inode for h in self._namespaces()}

    def close(self) -> None:
        """Stop every process (SIGTERM, then SIGKILL after 8 s), then the keepers: the kernel
        frees the namespaces, their veths and the bridge. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for proc in reversed(self.procs):
            with contextlib.suppress(Exception):
                proc.stop()
        inodes = self.inodes()
        keepers = {h.keeper.pid for h in self._namespaces() if h.keeper is not None}
        # anything else still in our namespaces (a service's child, a process started by hand)
        for pid in pids_in(inodes):
            if pid not in keepers:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        for host in self._namespaces():
            assert host.keeper is not None
            if host.keeper.poll() is None:
                host.keeper.kill()
            host.keeper.wait()
        deadline = time.monotonic() + 5.0
        while pids_in(inodes) and time.monotonic() < deadline:
            time.sleep(0.05)

    # ---------------------------------------------------------------- processes and links
    def start(self, host: str, args: list[str], env: dict[str, str] | None = None, name: str = "") -> Proc:
        """`python -m services.cli ARGS` on `host`, stdout and stderr captured as lines."""
        return self.run_python(host, ["-m", "services.cli", *args], env=env, name=name or args[0])

    def run_python(
        self, host: str, args: list[str], env: dict[str, str] | None = None, name: str = ""
    ) -> Proc:
        from services.cli import DIE_WITH_PARENT_ENV

        full_env = {
            **os.environ,
            "PYTHONUNBUFFERED": "1",
            "TELEOP_LOG_NAME": name or host,
            **(env or {}),
            # nsenter execs python in place: its parent is this process, and it dies with it
            DIE_WITH_PARENT_ENV: str(os.getpid()),
        }
        popen = subprocess.Popen(
            self.hosts[host].wrap([sys.executable, *args]),
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=full_env,
        )
        proc = Proc(name or host, popen)
        self.procs.append(proc)
        return proc

    def run(self, host: str, argv: list[str], timeout: float = 10.0) -> subprocess.CompletedProcess:
        """A short command on `host` (curl, ip), its output captured."""
        return subprocess.run(self.hosts[host].wrap(argv), capture_output=True, text=True, timeout=timeout)

    def link_down(self, host: str) -> float:
        """Take `host`'s link down (its end of the veth: the bridge side loses carrier too);
        returns the wall-clock time it went down."""
        if self.loopback:
            raise NetnsError("a loopback topology has no links to take down")
        self.hosts[host].ip("link", "set", IFACE, "down")
        return time.time()

    def link_up(self, host: str) -> float:
        """Bring `host`'s link back; returns the wall-clock time it has its carrier again
        (the connected route is back then too)."""
        h = self.hosts[host]
        h.ip("link", "set", IFACE, "up")
        self._wait_carrier(h)
        return time.time()

    def drop_link(self, host: str, seconds: float) -> tuple[float, float]:
        """Hold `host`'s link down for `seconds` (blocking); returns (down, up) wall-clock times."""
        down = self.link_down(host)
        time.sleep(max(0.0, seconds - (time.time() - down)))
        return down, self.link_up(host)
