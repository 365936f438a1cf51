"""`teleop certs` as a real process, and the secure-mode settings of the services."""

from __future__ import annotations

import stat
import subprocess
from pathlib import Path

import pytest
from cryptography import x509

from services.certs import run_certs
from shared.settings import NetworkSettings, RouterSettings, SettingsError, load_settings
from shared.tls import IDENTITIES
from tests.helpers import PY, ROOT


def certs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PY, "-m", "services.certs", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
    )


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_certs_makes_a_ca_and_one_identity_each_and_keeps_the_ca(tmp_path: Path) -> None:
    out = tmp_path / "certs"
    r = certs("--out", str(out), "--days", "10")
    assert r.returncode == 0, r.stderr
    ca = _cert(out / "ca.pem")
    for name in IDENTITIES:
        cert = _cert(out / f"{name}.pem")
        assert cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value == name
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)
        days = (cert.not_valid_after_utc - cert.not_valid_before_utc).total_seconds() / 86400
        assert days == pytest.approx(10, abs=0.01)
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert {"localhost", "zenoh-router"} <= set(sans.get_values_for_type(x509.DNSName))
        assert stat.S_IMODE((out / f"{name}.key").stat().st_mode) == 0o600
        assert f"CN={name}" in r.stdout
    assert stat.S_IMODE((out / "ca.key").stat().st_mode) == 0o600
    # an existing CA is kept: refused (exit 2) and left as it was
    before = (out / "ca.pem").read_bytes()
    again = certs("--out", str(out))
    assert again.returncode == 2 and "refusing to replace the CA" in again.stderr
    assert (out / "ca.pem").read_bytes() == before
    # rotation: one identity re-issued with the same CA, the others untouched
    robot_before, op_before = (out / "robot.pem").read_bytes(), (out / "operator.pem").read_bytes()
    assert run_certs(out, 365, False, ["robot"]) == 0
    assert (out / "robot.pem").read_bytes() != robot_before
    assert (out / "operator.pem").read_bytes() == op_before
    _cert(out / "robot.pem").verify_directly_issued_by(_cert(out / "ca.pem"))
    assert run_certs(out, 365, False, ["robto"]) == 2
    # --force replaces the CA
    assert run_certs(out, 365, True, []) == 0
    assert (out / "ca.pem").read_bytes() != before
    bad = certs("--out", str(tmp_path / "x"), "--days", "0")
    assert bad.returncode == 2 and "--days" in bad.stderr and not (tmp_path / "x").exists()


def test_secure_mode_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the TLS endpoint becomes the default; a tcp/ endpoint is refused in secure mode, naming it
    assert NetworkSettings(tls_dir=tmp_path).connect == ["tls/127.0.0.1:7447"]
    assert RouterSettings(tls_dir=tmp_path).listen == ["tls/127.0.0.1:7447"]
    assert NetworkSettings().connect == ["tcp/127.0.0.1:7447"]
    with pytest.raises(SettingsError, match="connect.*must be tls/"):
        load_settings(NetworkSettings, tls_dir=str(tmp_path), connect="tcp/127.0.0.1:7447")
    with pytest.raises(SettingsError, match="listen.*must be tls/"):
        load_settings(RouterSettings, tls_dir=str(tmp_path), listen="tcp/127.0.0.1:7447")
    with pytest.raises(SettingsError, match="does not exist"):
        load_settings(NetworkSettings, tls_dir=str(tmp_path / "missing"))
    # like every setting: TELEOP_* env and the TOML file
    monkeypatch.setenv("TELEOP_NET_TLS_DIR", str(tmp_path))
    assert load_settings(NetworkSettings).tls_dir == tmp_path
    monkeypatch.delenv("TELEOP_NET_TLS_DIR")
    toml = tmp_path / "t.toml"
    toml.write_text(f'[router]\ntls_dir = "{tmp_path}"\n[network]\ntls_identity = "client"\n')
    import argparse

    args = argparse.Namespace(config=toml)
    assert load_settings(RouterSettings, args).tls_dir == tmp_path
    assert load_settings(NetworkSettings, args).tls_identity == "client"


def test_services_with_a_missing_certificate_exit_2(tmp_path: Path) -> None:
    (tmp_path / "ca.pem").write_text("")
    r = subprocess.run(
        [PY, "-m", "services.router", "--tls-dir", str(tmp_path), "--listen", "tls/127.0.0.1:1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "router.pem" in r.stderr and "teleop certs" in r.stderr
