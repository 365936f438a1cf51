"""The router's access-control list: default deny, each identity allowed what docs/protocol.md says.

zenoh's ACL (`access_control` in the router's config) filters each message by its type, its key,
its direction at the router (`ingress`: from the session to the router, `egress`: from the
router to the session) and the session's subject, here the common name of the certificate the
session presented over mutual TLS (shared/tls.py). A publication needs an ingress `put` from its
publisher and an egress `put` to each subscriber, so a message reaches a subscriber only when
both ends are allowed. Keys use `*` for the session chunk: the ACL separates roles, the session
id separates operator-robot pairs (see docs/protocol.md, Security, for what this does not do).
"""

from __future__ import annotations

from typing import Any

from shared import keys

ALL_SESSIONS = f"{keys.ROOT}/*"


def _k(stream: str) -> str:
    return f"{ALL_SESSIONS}/{stream}"


#: What each identity publishes (ingress put), per docs/protocol.md's key table. The recognizer
#: publishes observations too when it runs perception on the operator's frames.
PUBLISHES: dict[str, tuple[str, ...]] = {
    "operator": (keys.FRAME, keys.OBSERVATION, keys.OPERATOR_CONTROL),
    "recognizer": (keys.COMMAND, keys.RECOGNITION, keys.OBSERVATION),
    "robot": (keys.STATE, keys.CAMERA),
    "recorder": (),
    "client": (),
}
#: What each identity subscribes to (ingress declare_subscriber, egress put).
SUBSCRIBES: dict[str, tuple[str, ...]] = {
    # the operator's feedback line and the console (frames, skeleton, every service's heartbeat)
    "operator": (keys.RECOGNITION, keys.STATE, keys.CAMERA, keys.OBSERVATION, keys.FRAME, "status/*"),
    "recognizer": (keys.FRAME, keys.OBSERVATION, keys.STATE),
    "robot": (keys.COMMAND, keys.OPERATOR_CONTROL, "status/recognizer"),
    "recorder": ("**",),
    "client": (keys.RECOGNITION, keys.STATE, keys.CAMERA, "status/*"),
}
#: Who may query robot/api (the robot answers it): Intera-style API clients only. The operator's
#: console pings the robot through it outside secure mode; here its round-trip figure stays blank.
QUERIES_API: tuple[str, ...] = ("client",)
#: Services that declare status/<name> Heartbeats and an alive/<name> liveliness token.
SERVICES: tuple[str, ...] = ("operator", "recognizer", "robot", "recorder")
#: Who watches and asks about alive/* (watch_peers, the duplicate check, --wait-for, the API client).
WATCHES_ALIVE: tuple[str, ...] = ("operator", "recognizer", "robot", "recorder", "client")


def rules_for(identity: str) -> list[dict[str, Any]]:
    """The allow rules of one identity (ids prefixed with it)."""
    rules: list[dict[str, Any]] = []

    def add(name: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> None:
        if key_exprs:
            rules.append(
                {
                    "id": f"{identity}-{name}",
                    "messages": messages,
                    "flows": flows,
                    "permission": "allow",
                    "key_exprs": sorted(set(key_exprs)),
                }
            )

    pubs = [_k(s) for s in PUBLISHES.get(identity, ())]
    subs = [_k(s) for s in SUBSCRIBES.get(identity, ())]
    if identity in SERVICES:
        pubs.append(_k(keys.HEARTBEAT.format(service=identity)))
        subs.append(_k(keys.HEARTBEAT.format(service=identity)))  # the duplicate watch
    # A publisher learns of matching subscribers (egress declare_subscriber) and puts (ingress).
    add("publish", ["put"], ["ingress"], pubs)
    add("publish-interest", ["declare_subscriber"], ["egress"], pubs)
    add("subscribe", ["declare_subscriber"], ["ingress"], subs)
    add("receive", ["put"], ["egress"], subs)
    if identity == "robot":
        add("serve-api", ["declare_queryable", "reply"], ["ingress"], [_k(keys.ROBOT_API)])
        add("serve-api-queries", ["query"], ["egress"], [_k(keys.ROBOT_API)])
    if identity in QUERIES_API:
        add("query-api", ["query"], ["ingress"], [_k(keys.ROBOT_API)])
        add("query-api-replies", ["reply", "declare_queryable"], ["egress"], [_k(keys.ROBOT_API)])
    if identity in SERVICES:
        add("alive-token", ["liveliness_token"], ["ingress"], [_k(keys.ALIVE.format(service=identity))])
    if identity in WATCHES_ALIVE:
        alive = [_k("alive/*")]
        add("watch-alive", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], alive)
        add("watch-alive-tokens", ["liveliness_token"], ["egress"], alive)
    return rules


def access_control(identities: tuple[str, ...] = tuple(PUBLISHES)) -> dict[str, Any]:
    """The router's `access_control` block: enabled, default deny, one policy per identity."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for ident in identities:
        mine = rules_for(ident)
        rules += mine
        subjects.append({"id": ident, "cert_common_names": [ident]})
        policies.append({"id": f"{ident}-policy", "rules": [r["id"] for r in mine], "subjects": [ident]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(cert_dir: str = "/certs", listen: str = "tls/[::]:7447") -> dict[str, Any]:
    """A whole zenohd (eclipse/zenoh image) configuration for the secure mode, the same TLS and
    ACL as `teleop router --tls-dir`: deploy/zenoh-router.secure.json5 is this, written out
    (`python -m shared.acl > deploy/zenoh-router.secure.json5`; a test keeps them equal)."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{cert_dir}/ca.pem",
                    "listen_certificate": f"{cert_dir}/router.pem",
                    "listen_private_key": f"{cert_dir}/router.key",
                    "enable_mtls": True,
                },
            }
        },
        "access_control": access_control(),
    }


if __name__ == "__main__":
    import json

    print(
        "// Generated by `python -m shared.acl` (shared/acl.py): the secure router of deploy/compose.secure.yaml."
    )
    print(json.dumps(router_config(), indent=2))
