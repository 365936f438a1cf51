"""The compose topology on real interfaces: each service on its own host (a network namespace),
every host joined to the router by a veth pair and a bridge, links taken down for real.

One deployment serves the module (starting two recognizers costs a minute on two loaded cores):
router, an observer (tests/deploy/observer.py) and pair A (compose's robot and recognizer,
session "default") and pair B (session "b", robot without its camera) start once; each test
starts its own operators. Skipped, with the reason, where namespaces cannot be made (not root).
Link-drop lengths beyond these (10 s) and the figures against loopback: bench/netns.py.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator

import pytest

from tests.deploy.fleet import Deployment, compose_command, scripted_operator
from tests.deploy.netns import Topology, pids_in, skip_reason

_SKIP = skip_reason()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(_SKIP is not None, reason=f"netns: {_SKIP}"),
    pytest.mark.timeout(540),  # the first test's share includes the deployment's start (STARTUP_S)
]

HOSTS = [
    "router",
    "watch",
    "robot",
    "recognizer",
    "operator",
    "robot-b",
    "recognizer-b",
    "operator-b",
    "intruder",
]
A, B = "default", "b"  # compose's session id (its environment), and the second pair's
STARTUP_S = 240.0  # torch + PyBullet imports of four services on two loaded cores
WATCHDOG_S = 1.0  # the robot's default (compose passes none)
TTL_S = 0.5  # the recognizer's default command TTL
DELAY_LIMIT_S = 4.0  # action onset -> the robot starts it (see _check_verdict)
# the two pairs' scripts, played at once: other actions each, no action in common
SCRIPTS = {"default": "idle:3,stab:7,idle:3,cut:7,idle:3", "b": "idle:3,push:7,idle:3,flip:7,idle:3"}


@pytest.fixture(scope="module")
def deployment() -> Iterator[Deployment]:
    with Topology(HOSTS) as topo:
        d = Deployment(topo)
        d.start_router()
        d.start_observer([A, B])
        d.start_compose("robot")
        d.start_compose("recognizer")
        d.start_compose("robot", host="robot-b", session=B, extra=lambda c: c + ["--camera-hz", "0"])
        d.start_compose("recognizer", host="recognizer-b", session=B)
        d.wait_peers(A, {"robot", "recognizer"}, STARTUP_S)
        d.wait_peers(B, {"robot", "recognizer"}, STARTUP_S)
        time.sleep(0.5)  # the recognizers' subscriptions propagate (as the demo waits)
        yield d
        inodes = topo.inodes()
    assert pids_in(inodes) == [], "processes left in the test's namespaces"


def _check_verdict(report: dict, want: list[str], session: str) -> list[float]:
    actions = [s for s in report["segments"] if s["expected"]]
    assert [s["expected"] for s in actions] == want, (session, report)
    for seg in actions:
        # the right action, and only it; started twice counts as right, as in the demo's scoring
        # (the shipped file restarts a planar push after a mid-push pause on some seeds:
        # bench/recognition.py counts those as "repeated")
        assert seg["executed"] and set(seg["executed"]) == {seg["expected"]}, (session, report)
        # the shipped model's slowest demo segment starts 2.87 s after its onset on loopback and
        # in the namespaces alike (cut, seed 0, load 4: bench/netns.py; 2.86 s here at load 7-10):
        # 3.0 s left it 0.13 s for load; 4.0 s is still within every action segment (5.5-7 s)
        assert seg["delay_s"] is not None and seg["delay_s"] < DELAY_LIMIT_S, (session, report)
    assert report["false_commands"] == 0 and report["ok"], (session, report)
    return [s["delay_s"] for s in actions]


def test_demo_in_the_namespace_topology(deployment: Deployment) -> None:
    """compose's commands, router address aside, each service on its own host: the demo's script
    is executed right and nothing moves in its idle stretches, as on loopback (delays beside
    loopback's: bench/netns.py). The services talk over the bridge; the console answers another
    host."""
    d, rec = deployment, deployment.recording
    assert rec is not None
    op = d.start_script("operator", A, "demo")
    try:
        op.wait_for("operator console:", 60)
        # the router's connections come from the hosts' own addresses, over the veths
        ss = d.topo.run("router", ["ss", "-tnH", "state", "established", "sport", "= :7447"]).stdout
        peers = {line.split()[-1].rsplit(":", 1)[0] for line in ss.splitlines()}
        want = {
            d.topo[h].address for h in ("watch", "robot", "recognizer", "operator", "robot-b", "recognizer-b")
        }
        assert want <= peers, ss
        # the console (compose: 0.0.0.0:8080) answers another host over the bridge
        state = d.console("watch", f"{d.topo['operator'].address}:8080", operator="operator")
        assert state is not None and state["type"] == "state", state
        rec.wait(lambda: d.operator_done(A), 180, "the demo script's end", [*d.services.values()])
        time.sleep(1.5)  # the demo's --tail-s
    finally:
        d.services.pop("operator").stop()
    delays = _check_verdict(rec.score(A).to_json(), ["stab", "cut", "push", "flip"], A)
    print("netns demo delays:", delays)


def test_two_pairs_on_one_router_and_a_third_operator_is_refused(deployment: Deployment) -> None:
    """Pairs A and B play their scripts at once on the same router: both executed right, neither
    robot runs an action of the other's script. A third operator on a served session is
    refused (exit 2) and the served one runs on."""
    d, rec = deployment, deployment.recording
    assert rec is not None
    ops = {A: d.start_script("operator", A, SCRIPTS[A]), B: d.start_script("operator-b", B, SCRIPTS[B])}
    try:
        ops[A].wait_for("operator ready", 60)
        cmd, env = compose_command("operator", d.endpoint)
        third = d.start("intruder", "operator", scripted_operator(cmd, "stab:5"), env=env)
        third.wait_for(f"another operator is already alive on session '{A}'", 60)
        assert third.wait(20) == 2
        d.services.pop("intruder")
        rec.wait(
            lambda: d.operator_done(A) and d.operator_done(B),
            180,
            "both scripts' end",
            [*d.services.values()],
        )
        time.sleep(1.5)
        assert all(op.poll() is None for op in ops.values())
    finally:
        for name in ("operator", "operator-b", "intruder"):
            if name in d.services:
                d.services.pop(name).stop()
    delays = {}
    for session, want in ((A, ["stab", "cut"]), (B, ["push", "flip"])):
        delays[session] = _check_verdict(rec.score(session).to_json(), want, session)
        # nothing of the other session's reached this robot: it only ever ran its own actions
        ran = {s["ex"] for s in rec.get(session, "state") if s["ex"]}
        assert ran <= set(want), (session, ran)
    print("two pairs at once, delays:", delays)


def test_link_drops_robot_holds_and_recovers_operator_silence_holds_the_fsm(deployment: Deployment) -> None:
    d, rec = deployment, deployment.recording
    assert rec is not None
    op = d.start_script("operator", A, "idle:2,stab:60")
    try:
        rec.wait(
            lambda: (s := rec.latest(A, "state")) is not None and s["mode"] == "executing",
            120,
            "the robot executing stab",
            [op, *d.services.values()],
        )
        time.sleep(1.0)
        # the robot's link, down 2 s mid-action: the watchdog holds the arm 1 s after the last
        # command; the commands queued on the dead link arrive late and are refused as stale
        r = d.robot_drop(A, "robot", 2.0)
        print("robot link down 2 s:", r)
        assert r["watchdog_trips"] == 1 and r["hold_s"] is not None, r
        assert r["hold_s"] <= WATCHDOG_S + 0.3, r  # 1 s after the last command, checked each step
        assert r["recovery_s"] <= 2.0, r  # TCP's retransmit timer (after the link returns) is in it
        assert r["stale"] >= 1, r  # the dead link's backlog, refused
        assert r["max_applied_age_s"] is not None and r["max_applied_age_s"] <= TTL_S + 0.05, r
        for name, p in d.services.items():
            assert p.poll() is None, f"{name} died after the robot's link drop"

        # the operator's link, down 2 s: the recognizer's FSM holds (no observation), no command
        # comes from a window still filling after it, the operator's console says who is silent
        time.sleep(2.0)
        o = d.operator_drop(A, "operator", 2.0, "stab")
        print("operator link down 2 s:", {k: v for k, v in o.items() if k != "console"})
        assert o["fsm_hold_s"] is not None and o["fsm_hold_s"] <= 1.0 + 0.5, o  # lost_timeout_s 1 s
        assert "no classifiable observation" in o["hold_reason"], o
        assert o["resume_s"] <= 3.0, o
        assert o["partial_window_commands"] == 0, o
        seen = o["console"]
        assert seen is not None, "the operator's console did not answer on its own host"
        assert seen["recognition"]["stale"] and seen["robot"]["stale"], seen
        for name, p in d.services.items():
            assert p.poll() is None, f"{name} died after the operator's link drop"
    finally:
        d.services.pop("operator").stop()


def test_hosts_talk_over_their_link_only_and_a_downed_link_is_down() -> None:
    """Two hosts: TCP from one to the other's bridge address works, fails with the link down,
    works again once it is up; no 10.77.0.x address exists in the machine's own namespace."""
    import subprocess

    server = (
        "import socket\n"
        "s = socket.create_server(('0.0.0.0', 5000))\n"
        "print('listening', flush=True)\n"
        "while True:\n"
        "    c, a = s.accept(); c.sendall(a[0].encode()); c.close()\n"
    )

    def connect(topo: Topology) -> subprocess.CompletedProcess:
        client = (
            "import socket\n"
            f"c = socket.create_connection(('{topo['b'].address}', 5000), timeout=1.0)\n"
            "print(c.recv(64).decode())\n"
        )
        return topo.run("a", [sys.executable, "-c", client], timeout=10)

    with Topology(["a", "b"]) as topo:
        topo.run_python("b", ["-c", server], name="server").wait_for("listening", 30)
        first = connect(topo)
        assert first.returncode == 0 and first.stdout.strip() == topo["a"].address, first
        topo.link_down("a")
        assert connect(topo).returncode != 0
        topo.link_up("a")
        assert connect(topo).stdout.strip() == topo["a"].address
        inodes = topo.inodes()
    own = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
    assert "10.77.0." not in own, own
    assert pids_in(inodes) == []


def test_a_killed_owner_leaves_no_namespace_or_process(tmp_path) -> None:
    """SIGKILL the process that made a topology (no finally, no atexit runs): its keepers exit
    and its service gets SIGTERM from the kernel, so the namespaces, veths and bridge go."""
    import signal
    import subprocess

    from tests.deploy.netns import ROOT

    script = (
        "import sys, time\n"
        "from tests.deploy.netns import Topology\n"
        "t = Topology(['a', 'b']).__enter__()\n"
        "t.run_python('a', ['-c', 'import time; time.sleep(120)'])\n"
        "print(' '.join(map(str, sorted(t.inodes()))), flush=True)\n"
        "time.sleep(120)\n"
    )
    owner = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert owner.stdout is not None
        inodes = {int(x) for x in owner.stdout.readline().split()}
        assert len(inodes) == 3 and len(pids_in(inodes)) >= 4  # 3 keepers (+ their sleeps), a sleeper
        owner.send_signal(signal.SIGKILL)
        owner.wait()
        deadline = time.monotonic() + 15.0  # keeper poll 0.5 s, SIGTERM, 2 s, SIGKILL (a loaded machine)
        while pids_in(inodes) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert pids_in(inodes) == []
    finally:
        with contextlib.suppress(ProcessLookupError):
            owner.kill()
