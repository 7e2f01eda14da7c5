"""A clinic's fleet: robots and people meet at one Zenoh router, over mutual TLS, each
certificate held to what its role allows, per robot.

Who is who: every certificate is the clinic CA's (certs.py); its common name is its
identity. The router's ACL lets a robot's certificate publish, answer and declare
only under its own `exo/<robot>/`, and a person's query only under
`exo/<robot>/as/<their identity>/` on the robots their role covers (a viewer: status,
parameters read, e-stop; an operator: all of it). The identity survives the hop because
of that rule: a query on `exo/leg1/as/anna.1f2e/...` can only have come from anna's
certificate, and the robot's own ACL takes `as/` queries from the router's certificate
alone (never from loopback), then checks the role itself (access.py) and names the
person in its audit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from exoctl.core.feeds import ALIVE, FLEET_REGISTRY, QUERIES, base, identity_space, key, remote_keys
from exoctl.remote.access import _rule
from exoctl.remote.certs import ROLES, CertError, Client, valid_clients

# What a viewer may ask of a robot through the router (the daemon checks again, per request).
VIEWER_ASKS = (*QUERIES, "cmd/estop")


def router_acl(clients: list[Client]) -> dict[str, Any]:
    """The router's access_control: default deny; per certificate, what its role allows."""
    robots = sorted(c.name for c in clients if c.role == "robot")
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for c in sorted(clients, key=lambda c: c.name):
        sid = f"cn-{c.identity}"
        mine: list[dict[str, Any]] = []
        if c.role == "robot":
            own = base(c.name)
            mine += [
                _rule(f"{sid}-out", "ingress", ["put", "delete", "declare_queryable", "reply"], [f"{own}/**"]),
                _rule(f"{sid}-alive", "ingress", ["liveliness_token"], [key(c.name, ALIVE)]),
                _rule(f"{sid}-asked", "egress", ["query"], [f"{identity_space(c.name)}/**"]),
                _rule(f"{sid}-interest", "egress", ["declare_subscriber"], [f"{own}/**"]),
            ]
        elif c.role in ROLES:
            for robot in robots:
                role = c.role_on(robot)
                if role is None:
                    continue
                space = identity_space(robot, c.identity)
                asks = [f"{space}/**"] if role == "operator" else [f"{space}/{k}" for k in VIEWER_ASKS]
                feeds = remote_keys(robot)
                mine += [
                    _rule(f"{sid}-{robot}-ask", "ingress", ["query"], asks),
                    _rule(f"{sid}-{robot}-answers", "egress", ["reply", "declare_queryable"], asks),
                    _rule(f"{sid}-{robot}-watch", "ingress", ["declare_subscriber"], feeds),
                    _rule(f"{sid}-{robot}-feeds", "egress", ["put"], feeds),
                    _rule(
                        f"{sid}-{robot}-alive-ask",
                        "ingress",
                        ["liveliness_query", "declare_liveliness_subscriber"],
                        [key(robot, ALIVE), key("*", ALIVE)],
                    ),
                    _rule(f"{sid}-{robot}-alive", "egress", ["liveliness_token"], [key(robot, ALIVE)]),
                ]
            if mine:  # who may see a robot may see the list of robots
                mine += [
                    _rule(f"{sid}-registry", "ingress", ["query"], [FLEET_REGISTRY]),
                    _rule(f"{sid}-registry-answer", "egress", ["reply"], [FLEET_REGISTRY]),
                ]
        if not mine:
            continue
        rules += mine
        subjects.append({"id": sid, "cert_common_names": [c.identity], "link_protocols": ["tls"]})
        policies.append({"rules": [r["id"] for r in mine], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def certificate_files(certs_dir: Path, name: str) -> tuple[Path, Path, Path]:
    """(NAME.pem, NAME.key, ca.pem) in certs_dir, or a one-line CertError naming what is missing."""
    pem, key, ca = certs_dir / f"{name}.pem", certs_dir / f"{name}.key", certs_dir / "ca.pem"
    for f in (pem, key, ca):
        if not f.is_file():
            raise CertError(f"{f} missing (exoctl certs issue {certs_dir} {name} --role ...)")
    return pem, key, ca


def router_settings(certs_dir: Path, listen: list[str]) -> dict[str, str]:
    """json5 insertions for the router's Zenoh config: mTLS on `listen` only, the clinic's ACL."""
    bad = [e for e in listen if not e.startswith("tls/")]
    if bad or not listen:
        raise CertError(f"--listen: the router listens on tls/HOST:PORT only, got {', '.join(bad) or 'none'}")
    pem, key, ca = certificate_files(certs_dir, "router")
    tls = {
        "root_ca_certificate": str(ca),
        "listen_private_key": str(key),
        "listen_certificate": str(pem),
        "enable_mtls": True,
    }
    return {
        "mode": '"router"',
        "listen/endpoints": json.dumps(listen),
        "connect/endpoints": "[]",
        "transport/link/tls": json.dumps(tls),
        "access_control": json.dumps(router_acl(valid_clients(certs_dir))),
        "scouting/multicast/enabled": "false",
        "scouting/gossip/enabled": "false",
    }


def router_identity(certs_dir: Path) -> str:
    """The router certificate's identity (its CN), as the robots' ACL names it."""
    from exoctl.remote.certs import common_name

    return common_name(certificate_files(certs_dir, "router")[0])


__all__ = ["certificate_files", "router_acl", "router_identity", "router_settings"]
