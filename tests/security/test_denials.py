"""The secure router as a real process: who cannot open a session, and what the ACL drops.

A real router (`teleop router --tls-dir`) and a real robot (`teleop robot --tls-dir`); the other
sides are raw zenoh sessions presenting one identity's certificate, as a third party would."""

from __future__ import annotations

import shutil
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import pytest
import zenoh

from shared import keys
from shared.codec import decode, encode
from shared.schemas import ActionCommand, Heartbeat, Reply, Request, RobotState
from shared.tls import CA_CERT, issue, make_certs, tls_config
from tests.helpers import spawn, stop_proc, wait_for_line
from tests.security.conftest import SecureRouter, client_config, open_as, past

pytestmark = pytest.mark.slow
SESSION = "sec"
ATTEMPTS = 10_000


def _cmd(i: int, action: str = "stab", origin: str = "recognizer") -> bytes:
    return encode(
        ActionCommand(
            session=SESSION,
            command_id=i,
            action=action,  # type: ignore[arg-type]
            issued_time=time.time(),
            ttl_s=1.0,
            origin=origin,
            epoch=int(time.time() * 1000),
        )
    )


@pytest.fixture(scope="module")
def robot(secure_router: SecureRouter):
    proc = spawn(
        [
            "-m",
            "services.robot_side",
            "--tls-dir",
            str(secure_router.certs),
            "--connect",
            secure_router.endpoint,
            "--session-id",
            SESSION,
        ]
    )
    try:
        wait_for_line(proc, "robot ready", timeout=90)
        yield proc
    finally:
        stop_proc(proc)


def _refused(cfg: zenoh.Config) -> bool:
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError:
        return True
    s.close()
    return False


def test_sessions_without_a_valid_certificate_are_refused(
    secure_router: SecureRouter, tmp_path: Path
) -> None:
    ep, certs = secure_router.endpoint, secure_router.certs
    # the control: a valid certificate opens a session (so the refusals below are about the certificate)
    assert not _refused(client_config(ep, tls_config(certs, "client", listen=False)))
    # no certificate at all (the router's CA trusted, nothing presented)
    assert _refused(client_config(ep, {"root_ca_certificate": str(certs / CA_CERT)}))
    # a certificate of another CA, trusting our router's CA (only the client side is foreign)
    other = tmp_path / "other"
    make_certs(other, days=2, ca_name="other CA")
    shutil.copy(certs / CA_CERT, other / "trusted.pem")
    foreign = tls_config(other, "client", listen=False) | {"root_ca_certificate": str(other / "trusted.pem")}
    assert _refused(client_config(ep, foreign))
    # an expired certificate from the right CA
    expired = tmp_path / "expired"
    expired.mkdir()
    for name in (CA_CERT, "ca.key"):
        shutil.copy(certs / name, expired / name)
    issue(expired, ("client",), days=1, not_before=past(3))
    assert _refused(client_config(ep, tls_config(expired, "client", listen=False)))
    # plain tcp to the TLS port: no session (the router listens on tls/ only)
    assert _refused(client_config(ep.replace("tls/", "tcp/"), None))


def test_only_the_recognizer_commands_the_robot(secure_router: SecureRouter, robot) -> None:
    state_key = keys.key(SESSION, keys.STATE)
    cmd_key = keys.key(SESSION, keys.COMMAND)
    seen: Counter[str] = Counter()
    states: list[RobotState] = []
    beats: list[Heartbeat] = []
    lock = threading.Lock()

    def on_any(sample: zenoh.Sample) -> None:
        with lock:
            seen[str(sample.key_expr)] += 1

    recorder = open_as(secure_router, "recorder")  # may subscribe to everything: our witness
    client = open_as(secure_router, "client")
    operator = open_as(secure_router, "operator")
    recognizer = open_as(secure_router, "recognizer")
    robot_id = open_as(secure_router, "robot")
    try:
        recorder.declare_subscriber(f"teleop/{SESSION}/**", on_any)
        client.declare_subscriber(
            state_key, lambda s: states.append(decode(s.payload.to_bytes(), RobotState))
        )
        client.declare_subscriber(
            keys.heartbeat_key(SESSION, "robot"),
            lambda s: beats.append(decode(s.payload.to_bytes(), Heartbeat)),
        )
        deadline = time.monotonic() + 20
        while not (states and beats) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert states and beats, "the client identity reads robot/state and status/robot"
        q0 = states[-1].positions.copy()
        # every identity but the recognizer, 10^4 valid commands each on robot/command (and a
        # frame from the robot on operator/frame: a put on a key the identity may not write)
        # ("robot" is no command origin: the robot's certificate poses as the recognizer)
        denied = [(operator, "operator"), (client, "client"), (robot_id, "recognizer")]
        for session, origin in denied:
            pub = session.declare_publisher(cmd_key)
            for i in range(ATTEMPTS):
                pub.put(_cmd(i, origin=origin))
            pub.undeclare()
        for _ in range(1000):
            robot_id.put(keys.key(SESSION, keys.FRAME), msgpack.packb({"schema": "teleop.Frame/1"}))
        time.sleep(1.5)
        with lock:
            assert seen[cmd_key] == 0, "a denied identity's command reached a subscriber"
            assert seen[keys.key(SESSION, keys.FRAME)] == 0
        hb = beats[-1]
        assert hb.counters.get("robot_command_received", 0) == 0
        assert hb.counters.get("robot_command_bad", 0) == 0
        st = states[-1]
        assert st.mode == "idle" and st.executing is None and st.last_command_id == -1
        assert abs(st.positions - q0).max() < 1e-6, "the arm moved"
        # the control: the recognizer's commands do arrive (a hold: nothing moves)
        epoch = int(time.time() * 1000)
        for i in range(5):
            recognizer.put(
                cmd_key,
                encode(
                    ActionCommand(
                        session=SESSION,
                        command_id=i,
                        action="hold",
                        issued_time=time.time(),
                        ttl_s=1.0,
                        epoch=epoch,
                    )
                ),
            )
            time.sleep(0.1)
        deadline = time.monotonic() + 10
        while states[-1].last_command_origin != "recognizer" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert states[-1].last_command_origin == "recognizer"
        with lock:
            assert seen[cmd_key] == 5
    finally:
        for s in (recorder, client, operator, recognizer, robot_id):
            s.close()


def test_robot_api_answers_client_identities_only(secure_router: SecureRouter, robot) -> None:
    api = keys.key(SESSION, keys.ROBOT_API)
    req = encode(Request(session=SESSION, method="joint_names"))

    def ask(identity: str) -> list[zenoh.Reply]:
        s = open_as(secure_router, identity)
        try:
            deadline = time.monotonic() + (10 if identity == "client" else 2)
            while True:
                replies = list(s.get(api, payload=req, timeout=1.0))
                if replies or time.monotonic() > deadline:
                    return replies
                time.sleep(0.1)
        finally:
            s.close()

    replies = ask("client")
    assert replies and replies[0].ok is not None
    reply = decode(replies[0].ok.payload.to_bytes(), Reply)
    assert reply.ok and reply.result[0] == "right_j0"
    for identity in ("operator", "recognizer", "recorder"):
        assert ask(identity) == [], f"{identity} got an answer from robot/api"
