"""A secure router (mutual TLS + ACL) as a real process, with its certificates, for tests/security."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from shared.tls import make_certs, tls_config
from tests.helpers import PY, ROOT, free_port, wait_for_line


@dataclass
class SecureRouter:
    endpoint: str
    certs: Path
    proc: subprocess.Popen


@pytest.fixture(scope="package")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    make_certs(out, days=2)
    return out


@pytest.fixture(scope="package")
def secure_router(certs: Path) -> Iterator[SecureRouter]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [PY, "-m", "services.router", "--tls-dir", str(certs), "--listen", endpoint],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_for_line(proc, "router ready", timeout=30)
        yield SecureRouter(endpoint, certs, proc)
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def client_config(endpoint: str, tls: dict[str, object] | None) -> zenoh.Config:
    """A raw zenoh client config (what a third party would write), no retries: it fails at once."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("connect/timeout_ms", "3000")
    if tls is not None:
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    return cfg


def open_as(router: SecureRouter, identity: str, tls_dir: Path | None = None) -> zenoh.Session:
    return zenoh.open(
        client_config(router.endpoint, tls_config(tls_dir or router.certs, identity, listen=False))
    )


def past(days: float) -> dt.datetime:
    return dt.datetime.now(dt.UTC) - dt.timedelta(days=days)
