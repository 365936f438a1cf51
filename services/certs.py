"""`teleop certs`: make the certificates of the secure mode (docs/protocol.md, Security).

    teleop certs --out certs/                  # a CA + router, operator, recognizer, robot, recorder, client
    teleop certs --out certs/ --days 30
    teleop certs --out certs/ --renew robot    # rotation: a new robot key + certificate, same CA
    teleop router --tls-dir certs/             # then every service with --tls-dir certs/

Private keys are written 0600. An existing CA is never replaced without --force: every
certificate it signed would stop verifying, and every service would be locked out at once.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import ClassVar

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.settings import TeleopSettings, add_settings_command, load_settings

log = logging.getLogger("teleop.certs")


def run_certs(out: Path, days: float, force: bool, renew: list[str]) -> int:
    from shared.tls import IDENTITIES, TlsError, describe, issue, make_certs

    try:
        if renew:
            unknown = sorted(set(renew) - set(IDENTITIES))
            if unknown:
                raise TlsError(f"--renew: unknown identity {unknown}; identities are {list(IDENTITIES)}")
            written = issue(out, tuple(renew), days)
        else:
            written = make_certs(out, days=days, force=force)
    except (TlsError, OSError) as exc:
        log.error("certs: %s", exc)
        return 2
    log.info("wrote %d files to %s (keys 0600)", len(written), out)
    for line in describe(out):
        print(line)
    print(f"run the router with --tls-dir {out} and every service with --tls-dir {out}")
    return 0


class CertsSettings(TeleopSettings):
    """`teleop certs`: defaults < TOML [certs] < TELEOP_CERTS_* < flags, as every command's."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_CERTS_")
    toml_table: ClassVar[str] = "certs"

    out: Path = Field(json_schema_extra={"metavar": "DIR"}, description="folder to write (made if missing)")
    days: float = Field(365.0, gt=0, lt=36500, description="validity of every certificate, days")
    force: bool = Field(False, description="replace an existing CA (and every certificate)")
    renew: list[str] = Field(
        default_factory=list,
        description="re-issue only these identities' keys and certificates with the existing CA (rotation)",
    )


def _cmd(args: argparse.Namespace) -> int:
    s = load_settings(CertsSettings, args)
    return run_certs(s.out, s.days, s.force, s.renew)


def register(sub: argparse._SubParsersAction) -> None:
    add_settings_command(
        sub,
        "certs",
        "make the CA, keys and certificates of the secure mode",
        __doc__,
        [(CertsSettings, "certs")],
        _cmd,
    )


if __name__ == "__main__":
    from services.cli import main_exit

    main_exit(["certs", *sys.argv[1:]])
