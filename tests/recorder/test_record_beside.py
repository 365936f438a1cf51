"""`teleop operator --record FILE`: the recorder runs beside the operator, from before its first
frame to after its last, and closes the file when the operator stops (real processes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.recorder.reading import messages, scan
from shared import keys
from shared.record_beside import network_env
from shared.schemas import Observation
from shared.settings import NetworkSettings
from tests.helpers import RouterProc, free_port, output_of, spawn

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


@pytest.fixture
def router():
    r = RouterProc(f"tcp/127.0.0.1:{free_port()}")
    r.start(timeout=140)  # the default 20 s are not enough on a machine at load 40
    yield r
    r.stop()


def test_operator_record_flag_records_every_frame_it_sent(router, tmp_path: Path) -> None:
    out = tmp_path / "op.mcap"
    env = {"TELEOP_NET_CONNECT": router.endpoint, "TELEOP_NET_SESSION_ID": "beside"}
    op = spawn(
        ["-m", "services.operator_side", "--source", "synthetic", "--script", "idle:2", "--wait-for", ""]
        + ["--record", str(out), "--linger-s", "0.5"],
        env=env,
    )
    assert op.wait(300) == 0, output_of(op)[-3000:]
    rec = scan(out)
    assert rec.truncated is None  # closed with its summary when the operator stopped
    obs = [info.decode(m.data) for info, m in messages(rec, {keys.OBSERVATION})]
    seqs = [o.seq for o in obs]
    # every frame, in order, but for zenoh's best-effort drops on a loaded machine (one of 40 at
    # load 48: see tests/recorder/test_record_replay.py and docs/recording.md)
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(range(40)) and len(seqs) >= 37, seqs
    assert all(isinstance(o, Observation) for o in obs)
    assert all(o.session == "beside" for o in obs)
    assert rec.by_stream().get("status/operator", 0) >= 1
    # a second run onto the same file is refused, before the operator streams anything
    again = spawn(["-m", "services.operator_side", "--source", "synthetic", "--record", str(out)], env=env)
    said, _ = again.communicate(timeout=300)
    assert again.returncode == 2 and "exists" in said and "did not start" in said, said


def test_network_env_gives_the_child_the_same_network_but_not_the_listen_or_identity() -> None:
    net = NetworkSettings(
        connect=["tcp/127.0.0.1:7000", "tcp/10.0.0.2:7447"], session_id="lab", heartbeat_hz=4
    )
    env = network_env(net)
    assert env["TELEOP_NET_CONNECT"] == "tcp/127.0.0.1:7000,tcp/10.0.0.2:7447"
    assert env["TELEOP_NET_SESSION_ID"] == "lab" and env["TELEOP_NET_HEARTBEAT_HZ"] == "4.0"
    assert "TELEOP_NET_LISTEN" not in env and "TELEOP_NET_TLS_IDENTITY" not in env


def test_demo_record_refuses_an_existing_file_before_anything_starts(tmp_path: Path) -> None:
    out = tmp_path / "demo.mcap"
    out.write_bytes(b"an earlier recording")
    p = spawn(
        ["-m", "services.cli", "demo", "--no-console", "--record", str(out), "--log-dir", str(tmp_path)]
    )
    said, _ = p.communicate(timeout=300)
    assert p.returncode == 2 and "--record" in said and "exists" in said, said
    assert out.read_bytes() == b"an earlier recording"
    assert not (tmp_path / "router.log").exists()  # nothing was started
