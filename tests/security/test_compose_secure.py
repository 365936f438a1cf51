"""deploy/compose.secure.yaml and deploy/zenoh-router.secure.json5 without Docker: the router's
configuration is what `teleop router --tls-dir` uses and zenoh runs it; every service command is
a valid `teleop` invocation in secure mode and mounts only its own identity."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
import zenoh

from services.cli import build_parser
from services.operator_side.settings import OperatorSettings
from shared.acl import router_config
from shared.settings import NetworkSettings, load_settings
from shared.tls import CA_CERT, tls_config
from tests.security.conftest import ROOT, client_config, free_port

DEPLOY = ROOT / "deploy"
SERVICES = ("robot", "recognizer", "operator")


def _compose() -> dict:
    return yaml.safe_load((DEPLOY / "compose.secure.yaml").read_text())


def _json5(path: Path) -> dict:
    return json.loads("\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("//")))


def test_the_router_file_is_the_generated_configuration_and_zenoh_runs_it(certs: Path) -> None:
    text = (DEPLOY / "zenoh-router.secure.json5").read_text()
    assert _json5(DEPLOY / "zenoh-router.secure.json5") == router_config()
    port = free_port()
    text = text.replace("/certs/", f"{certs}/").replace("tls/[::]:7447", f"tls/127.0.0.1:{port}")
    with zenoh.open(zenoh.Config.from_json5(text)):
        ep = f"tls/127.0.0.1:{port}"
        with zenoh.open(client_config(ep, tls_config(certs, "robot", listen=False))):
            pass
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config(ep, {"root_ca_certificate": str(certs / CA_CERT)}))


@pytest.mark.parametrize("name", SERVICES)
def test_each_secure_service_is_valid_and_holds_only_its_identity(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    c = _compose()
    svc = c["services"][name]
    mounts = {m.split(":")[1] for m in svc["volumes"]}
    assert mounts == {"/certs/ca.pem", f"/certs/{name}.pem", f"/certs/{name}.key"}
    assert all(m.endswith(":ro") for m in svc["volumes"])
    env = svc["environment"]
    assert env["TELEOP_NET_CONNECT"].startswith("tls/zenoh-router:")
    for k, v in env.items():
        monkeypatch.setenv(k, str(tmp_path) if k == "TELEOP_NET_TLS_DIR" else v)
    args = build_parser().parse_args(svc["command"][1:])
    assert args.command == name
    net = load_settings(NetworkSettings, args)
    assert net.tls_dir == tmp_path and net.connect == ["tls/zenoh-router:7447"]
    if name == "operator":
        assert load_settings(OperatorSettings, args).console_host == "0.0.0.0"  # so: token required
    router = c["services"]["zenoh-router"]
    assert {m.split(":")[1] for m in router["volumes"]} >= {"/certs/router.key", "/etc/zenoh/router.json5"}
