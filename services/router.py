"""`teleop router`: an embedded Zenoh router (a zenoh-python session in router mode).

    teleop router                                  # listens on tcp/127.0.0.1:7447
    teleop router --listen tcp/0.0.0.0:7447        # reachable from other machines
    teleop router --tls-dir certs/                 # secure: tls/127.0.0.1:7447, mutual TLS + ACL
    python -m services.router

Since zenoh 1.9 a router no longer relays between peers, so every service runs in client mode
and connects here. In deployment the official `eclipse/zenoh` image plays this role.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from shared.settings import RouterSettings, add_settings_command, load_settings

log = logging.getLogger("teleop.router")


def run_router(settings: RouterSettings, stop: threading.Event | None = None) -> int:
    import zenoh

    from shared.service import print_line
    from shared.transport import zenoh_config

    stop = stop or threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    from shared.tls import TlsError

    try:  # an endpoint zenoh refuses (the settings check only its form) is an error, not a traceback
        cfg = zenoh_config(
            "router", listen=settings.listen, multicast=settings.multicast_scouting, **secure(settings)
        )
    except TlsError as exc:
        log.error("router: %s", exc)
        return 2
    except zenoh.ZError as exc:
        log.error("router cannot use listen endpoints %s: %s", ",".join(settings.listen), exc)
        return 2
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        log.error("router could not listen on %s: %s", ",".join(settings.listen), exc)
        return 1
    try:
        log.info("zenoh router %s listening on %s", session.info.zid(), ",".join(settings.listen))
        if settings.tls_dir is not None:
            log.info(
                "secure mode: mutual TLS with the CA of %s, ACL default deny (docs/protocol.md)",
                settings.tls_dir,
            )
        print_line(f"router ready on {','.join(settings.listen)}")  # a closed stdout is no failure
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
        log.info("router stopped")
    return 0


def secure(settings: RouterSettings) -> dict[str, object]:
    """zenoh_config's `tls` and `access_control` for a router in secure mode, else nothing."""
    if settings.tls_dir is None:
        return {}
    from shared.acl import access_control
    from shared.tls import tls_config

    return {"tls": tls_config(settings.tls_dir, "router", listen=True), "access_control": access_control()}


def _cmd(args: argparse.Namespace) -> int:
    return run_router(load_settings(RouterSettings, args))


def register(sub: argparse._SubParsersAction) -> None:
    add_settings_command(
        sub, "router", "run the embedded zenoh router", __doc__, [(RouterSettings, "router settings")], _cmd
    )


if __name__ == "__main__":
    from services.cli import main_exit

    main_exit(["router", *sys.argv[1:]])
