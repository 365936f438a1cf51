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


def _cmd(args: argparse.Namespace) -> int:
    renew = [n.strip() for n in (args.renew or "").split(",") if n.strip()]
    return run_certs(args.out, args.days, args.force, renew)


def _days(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--days must be a number, got {text!r}") from None
    if not 0 < value < 36500:
        raise argparse.ArgumentTypeError(f"--days must be in (0, 36500), got {text!r}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "certs",
        help="make the CA, keys and certificates of the secure mode",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write (made if missing)")
    p.add_argument(
        "--days", type=_days, default=365.0, help="validity of every certificate, days (default: 365)"
    )
    p.add_argument("--force", action="store_true", help="replace an existing CA (and every certificate)")
    p.add_argument(
        "--renew",
        default="",
        metavar="A,B",
        help="re-issue only these identities' keys and certificates with the existing CA (rotation)",
    )
    p.set_defaults(func=_cmd)


if __name__ == "__main__":
    from services.cli import main_exit

    main_exit(["certs", *sys.argv[1:]])
