"""The compose topology without Docker: parse deploy/compose.yaml, validate each service's command
against the real `teleop` CLI, then run those same commands as local processes against an
embedded router (the official image's role) and check the system comes up and talks."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
import yaml

from services.cli import build_parser
from services.operator_side.settings import OperatorSettings
from services.recognizer.perception.settings import PerceptionSettings
from services.recognizer.settings import RecognizerSettings
from services.robot_side.settings import RobotSettings
from shared import keys
from shared.schemas import Recognition, RobotState
from shared.settings import NetworkSettings, SettingsError, load_settings
from shared.transport import open_transport
from tests.helpers import ROOT, RouterProc, spawn, stop_proc

COMPOSE = ROOT / "deploy" / "compose.yaml"
SERVICES = ("robot", "recognizer", "operator")


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_topology() -> None:
    c = _compose()
    router = c["services"]["zenoh-router"]
    assert router["image"].startswith("eclipse/zenoh:")
    assert "--no-multicast-scouting" in router["command"]
    for name in SERVICES:
        svc = c["services"][name]
        assert svc["image"] == "teleop-har:latest" and svc["build"]["dockerfile"] == "deploy/Dockerfile"
        assert "zenoh-router" in svc["depends_on"]
        cmd = svc["command"]
        assert cmd[:2] == ["teleop", name]
        assert cmd[cmd.index("--connect") + 1] == "tcp/zenoh-router:7447"
    assert c["services"]["operator"]["ports"] == ["127.0.0.1:8080:8080"]
    assert (ROOT / "deploy" / "Dockerfile").is_file()


@pytest.mark.parametrize("name", SERVICES)
def test_each_command_is_a_valid_teleop_invocation(name: str) -> None:
    cmd = _compose()["services"][name]["command"]
    args = build_parser().parse_args(cmd[1:])  # argparse exits (SystemExit) on any unknown flag
    assert args.command == name and callable(args.func)
    # ... and every value must validate, as the service would load it at start-up
    models = {
        "robot": [RobotSettings],
        "recognizer": [RecognizerSettings, PerceptionSettings],
        "operator": [OperatorSettings],
    }[name]
    for model in (NetworkSettings, *models):
        load_settings(model, args)  # SettingsError names the field


def test_the_command_check_catches_bad_values_and_abbreviations() -> None:
    parser = build_parser()
    with pytest.raises(SettingsError, match="source"):
        load_settings(OperatorSettings, parser.parse_args(["operator", "--source", "synthetc"]))
    with pytest.raises(SystemExit):  # no prefix matching: a truncated flag is not a flag
        parser.parse_args(["operator", "--console-po", "8080"])


@pytest.mark.slow
async def test_compose_commands_run_as_local_processes(router: RouterProc, tmp_path: Path) -> None:
    c = _compose()
    procs = {}
    try:
        for name in SERVICES:
            cmd = list(c["services"][name]["command"])
            cmd[cmd.index("--connect") + 1] = router.endpoint
            if "--console-port" in cmd:
                from tests.helpers import free_port

                cmd[cmd.index("--console-port") + 1] = str(free_port())
                cmd[cmd.index("--console-host") + 1] = "127.0.0.1"
            env = dict(c["services"][name].get("environment", {}))
            procs[name] = spawn(["-m", "services.cli", *cmd[1:]], env=env)
        net = NetworkSettings(connect=[router.endpoint], session_id="default")
        async with open_transport(net, "compose-test", alive=False) as t:
            t.watch_peers()
            recs = t.subscribe(keys.RECOGNITION, Recognition, policy="latest")
            states = t.subscribe(keys.STATE, RobotState, policy="latest")
            deadline = time.monotonic() + 90
            while set(SERVICES) - t.peers and time.monotonic() < deadline:
                await asyncio.sleep(0.2)
            assert set(SERVICES) <= t.peers, f"missing {set(SERVICES) - t.peers}"
            state = await states.get(timeout=20)
            assert len(state.joint_names) == 7
            rec = await recs.get(timeout=30)
            assert rec.window_size == 40
        for name, p in procs.items():
            assert p.poll() is None, f"{name} exited"
    finally:
        for p in procs.values():
            stop_proc(p)
