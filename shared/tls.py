"""Certificates for the secure mode: one CA, one key and certificate per identity.

The router requires mutual TLS and reads the identity of each session from the common name (CN)
of the certificate it presented; its access-control list (shared/acl.py) says what each CN may
do. A TLS folder (`teleop certs --out DIR`, `--tls-dir DIR` of every service) holds:

    ca.pem                      the certificate authority every side trusts (CA key: ca.key)
    <identity>.pem / .key       one certificate and private key (0600) per identity

Keys are ECDSA P-256 (rustls, zenoh's TLS, takes them; RSA-2048 would be 10x slower to make).
Every certificate names the hosts clients reach the router by (localhost, 127.0.0.1, ::1 and
the compose service names) so that the router's certificate verifies whichever one is dialled.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

#: Every identity the router's ACL knows (docs/protocol.md, Security). `client`: an Intera-style
#: API client or an observer (queries robot/api, reads state, camera, recognitions, heartbeats).
IDENTITIES: tuple[str, ...] = ("router", "operator", "recognizer", "robot", "recorder", "client")
CA_CERT = "ca.pem"
CA_KEY = "ca.key"
#: Host names and addresses written into every certificate's subjectAltName.
SAN_DNS: tuple[str, ...] = ("localhost", "router", "zenoh-router", "teleop-router")
SAN_IP: tuple[str, ...] = ("127.0.0.1", "::1")


class TlsError(ValueError):
    """A TLS folder that cannot be used: a missing file, an existing CA, a bad identity."""


@dataclass(frozen=True)
class Identity:
    """Paths of one identity's files in a TLS folder."""

    name: str
    cert: Path
    key: Path
    ca: Path


def identity_files(tls_dir: Path, name: str) -> Identity:
    """The files of `name` in `tls_dir`, checked to exist (TlsError names the missing one)."""
    tls_dir = Path(tls_dir)
    ident = Identity(name, tls_dir / f"{name}.pem", tls_dir / f"{name}.key", tls_dir / CA_CERT)
    for path in (ident.ca, ident.cert, ident.key):
        if not path.is_file():
            raise TlsError(
                f"TLS folder {tls_dir} has no {path.name} (identity {name!r}); make one with `teleop certs --out {tls_dir}`"
            )
    return ident


def _write_key(path: Path, key) -> None:  # type: ignore[no-untyped-def]
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)  # an existing file kept its mode through O_CREAT


def _write_cert(path: Path, cert) -> None:  # type: ignore[no-untyped-def]
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _name(cn: str):  # type: ignore[no-untyped-def]
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [x509.NameAttribute(NameOID.ORGANIZATION_NAME, "teleop"), x509.NameAttribute(NameOID.COMMON_NAME, cn)]
    )


def _ca_extensions(builder, key):  # type: ignore[no-untyped-def]
    from cryptography import x509

    usage = x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=True,
        crl_sign=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )
    return (
        builder.add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage, critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
    )


def _validity(days: float, not_before: dt.datetime | None) -> tuple[dt.datetime, dt.datetime]:
    if not days > 0:
        raise TlsError(f"--days must be positive, got {days}")
    start = not_before or (dt.datetime.now(dt.UTC) - dt.timedelta(minutes=1))  # a minute for clock skew
    return start, start + dt.timedelta(days=days)


def _check_names(identities: tuple[str, ...]) -> None:
    for name in identities:
        if not name or not name.replace("-", "").replace("_", "").isalnum():
            raise TlsError(f"identity {name!r} must be letters, digits, - or _")


def make_certs(
    out: Path,
    days: float = 365.0,
    force: bool = False,
    identities: tuple[str, ...] = IDENTITIES,
    not_before: dt.datetime | None = None,
    ca_name: str = "teleop CA",
) -> list[Path]:
    """Write a new CA and a key + certificate per identity into `out`; returns the files written.

    Refuses (TlsError) to overwrite an existing CA unless `force`: certificates signed by the old
    CA would silently stop verifying against the new one. `not_before` (default now minus a
    minute) lets a test make an already expired set."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    out = Path(out)
    if (out / CA_CERT).exists() and not force:
        raise TlsError(
            f"{out / CA_CERT} exists: refusing to replace the CA (every certificate it signed would stop"
            " working); use --force, or --renew NAME to re-issue certificates with it"
        )
    _check_names(identities)
    start, end = _validity(days, not_before)
    out.mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    subject = _name(ca_name)
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
    )
    ca_cert = _ca_extensions(builder, ca_key).sign(ca_key, hashes.SHA256())
    _write_key(out / CA_KEY, ca_key)
    _write_cert(out / CA_CERT, ca_cert)
    return [out / CA_KEY, out / CA_CERT, *issue(out, identities, days, not_before)]


def issue(
    tls_dir: Path, identities: tuple[str, ...], days: float = 365.0, not_before: dt.datetime | None = None
) -> list[Path]:
    """(Re-)issue a key and certificate per identity with the CA already in `tls_dir` (rotation:
    the others keep working, nothing else needs to change); returns the files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    tls_dir = Path(tls_dir)
    _check_names(identities)
    start, end = _validity(days, not_before)
    try:
        ca_key = serialization.load_pem_private_key((tls_dir / CA_KEY).read_bytes(), password=None)
        ca_cert = x509.load_pem_x509_certificate((tls_dir / CA_CERT).read_bytes())
    except FileNotFoundError as exc:
        raise TlsError(
            f"{exc.filename} not found: make the CA first with `teleop certs --out {tls_dir}`"
        ) from None
    except ValueError as exc:
        raise TlsError(f"the CA in {tls_dir} cannot be read: {exc}") from None
    sans: list[x509.GeneralName] = [x509.DNSName(d) for d in SAN_DNS]
    sans += [x509.IPAddress(ipaddress.ip_address(a)) for a in SAN_IP]
    written: list[Path] = []
    for name in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        names = sans + ([x509.DNSName(name)] if name not in SAN_DNS else [])
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(name))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),  # type: ignore[arg-type]
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())  # type: ignore[arg-type]
        )
        _write_key(tls_dir / f"{name}.key", key)
        _write_cert(tls_dir / f"{name}.pem", cert)
        written += [tls_dir / f"{name}.key", tls_dir / f"{name}.pem"]
    return written


def describe(tls_dir: Path) -> list[str]:
    """One line per certificate in `tls_dir`: file, CN, expiry (for the CLI's summary)."""
    from cryptography import x509

    lines = []
    for path in sorted(Path(tls_dir).glob("*.pem")):
        cert = x509.load_pem_x509_certificate(path.read_bytes())
        cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)
        until = cert.not_valid_after_utc.strftime("%Y-%m-%d %H:%M UTC")
        lines.append(f"{path.name:16s} CN={cn[0].value if cn else '?'!s:12s} valid until {until}")
    return lines


def tls_config(tls_dir: Path, identity: str, listen: bool) -> dict[str, object]:
    """zenoh's `transport/link/tls` block for `identity`: mutual TLS, trust only our CA.

    The router (`listen`) presents its certificate to clients and requires theirs; a client
    presents its own and verifies the router's against the CA and the host it dialled."""
    ident = identity_files(tls_dir, identity)
    block: dict[str, object] = {
        "root_ca_certificate": str(ident.ca),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    side = "listen" if listen else "connect"
    block[f"{side}_certificate"] = str(ident.cert)
    block[f"{side}_private_key"] = str(ident.key)
    return block
