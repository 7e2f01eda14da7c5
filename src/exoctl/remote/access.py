"""Who may do what from afar: the daemon's Zenoh config for mutual TLS and its ACL.

A remote client proves who it is with a certificate of the lab's CA; the ACL lets the
certificate's common name (CN) query only under `exo/<robot>/as/<CN>/`, so the key a
request arrives on names its sender and no client can speak for another. The role
(viewer, operator) is then the daemon's to check, per request, with a one-line refusal.
Loopback tools on the robot keep the plain TCP endpoint, minus the `as/` space.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from exoctl.config.settings import ExoConfig
from exoctl.core.feeds import ALIVE, ROOT, base, identity_space, key, remote_keys
from exoctl.remote.certs import ROLES, CertError, read_revoked, valid_identities

#: what each role may ask of the daemon (status and telemetry are everyone's; anyone who
#: can see the patient may stop the exoskeleton)
ALLOWED = {
    "viewer": frozenset({"status", "get", "estop"}),
    "operator": frozenset({"status", "get", "set", "start", "stop", "estop", "reset"}),
}
WHAT = {
    "set": "set parameters",
    "start": "start a walk",
    "stop": "stop a walk",
    "reset": "reset a fault",
    "get": "read parameters",
    "status": "read the status",
    "estop": "e-stop",
}
log = logging.getLogger("exoctld")


def refusal(role: str, name: str, action: str) -> str | None:
    """None if `role` may do `action`, else the one-line reason."""
    if action in ALLOWED.get(role, frozenset()):
        return None
    if role not in ALLOWED:
        return f"certificate '{name}' is revoked or not issued here: refused"
    return f"{role} '{name}' may not {WHAT.get(action, action)}"


def acl(robot: str, clients: dict[str, str], local: bool, revoked: tuple[str, ...] = ()) -> dict[str, Any]:
    """The access_control section: default deny; loopback TCP as before (but never the
    `as/` space); each client its own identity space, the feeds, nothing else; a revoked
    identity its own space only, where the daemon refuses it in one line, and no feed."""
    feeds, space = remote_keys(robot), identity_space(robot)
    rules: list[dict[str, Any]] = [
        {
            "id": "local-all",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "key_exprs": [f"{ROOT}/**"],
            "messages": [
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "reply",
                "declare_queryable",
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
        },
        {
            "id": "local-no-identity",
            "permission": "deny",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": [f"{space}/**"],
        },
        # peers route a query only to queryables declared to them: the daemon's go out to all
        {
            "id": "queryables",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["declare_queryable"],
            "key_exprs": [f"{base(robot)}/**"],
        },
        {
            "id": "feeds-subscribe",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_subscriber"],
            "key_exprs": feeds,
        },
        {
            "id": "feeds-put",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put"],
            "key_exprs": feeds,
        },
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    if local:  # the loopback interface, not "any TCP": a tcp endpoint on a LAN address gets nothing
        subjects.append({"id": "loopback", "interfaces": ["lo"], "link_protocols": ["tcp"]})
        policies.append({"rules": ["local-all", "local-no-identity"], "subjects": ["loopback"]})
    for name in sorted(clients):
        rules.append(
            {
                "id": f"as-{name}-query",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["query"],
                "key_exprs": [f"{identity_space(robot, name)}/**"],
            }
        )
        rules.append(
            {
                "id": f"as-{name}-reply",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["reply"],
                "key_exprs": [f"{identity_space(robot, name)}/**"],
            }
        )
        subjects.append({"id": f"cn-{name}", "cert_common_names": [name], "link_protocols": ["tls"]})
        policies.append(
            {
                "rules": [f"as-{name}-query", f"as-{name}-reply", "queryables", "feeds-subscribe", "feeds-put"],
                "subjects": [f"cn-{name}"],
            }
        )
    for name in sorted(set(revoked) - set(clients)):
        for what, flow in (("query", "ingress"), ("reply", "egress")):
            rules.append(_rule(f"revoked-{name}-{what}", flow, [what], [f"{identity_space(robot, name)}/**"]))
        subjects.append({"id": f"revoked-{name}", "cert_common_names": [name], "link_protocols": ["tls"]})
        policies.append({"rules": [f"revoked-{name}-query", f"revoked-{name}-reply"], "subjects": [f"revoked-{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def daemon_fleet_rules(robot: str, router_cn: str) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
    """(rules, subject, policy) of the robot's own ACL for its link to the router: the
    identity space (as/) from the router alone, the feeds out, its liveliness token."""
    space, feeds = identity_space(robot), remote_keys(robot)
    rules = [
        _rule("router-asks", "ingress", ["query"], [f"{space}/**"]),
        _rule("router-answers", "egress", ["reply"], [f"{space}/**"]),
        _rule("router-queryables", "egress", ["declare_queryable"], [f"{base(robot)}/**"]),
        _rule("router-watch", "ingress", ["declare_subscriber"], feeds),
        _rule("router-feeds", "egress", ["put"], feeds),
        _rule("router-alive", "egress", ["liveliness_token"], [key(robot, ALIVE)]),
    ]
    subject = {"id": "router", "cert_common_names": [router_cn], "link_protocols": ["tls"]}
    policy = {"rules": [r["id"] for r in rules], "subjects": ["router"]}
    return rules, subject, policy


def load_roles(certs_dir: Path) -> dict[str, str]:
    """CN → role of every certificate in certs_dir/roles.toml that revoked.toml does not name."""
    return valid_identities(certs_dir)


def daemon_roles(cfg: ExoConfig) -> dict[str, str]:
    """CN → role on this robot: remote clients' (cfg.remote's roles.toml) and the clinic's
    people through its router (cfg.fleet's roles.toml, per-robot roles)."""
    roles: dict[str, str] = {}
    if cfg.remote.enabled:
        roles.update(load_roles(cfg.resolve(cfg.remote.certs_dir)))
    if cfg.fleet.router:
        roles.update(valid_identities(cfg.resolve(cfg.fleet.certs_dir), robot=cfg.robot.name))
    return roles


def daemon_settings(cfg: ExoConfig) -> tuple[dict[str, str], dict[str, str]]:
    """(json5 insertions for the daemon's Zenoh config, CN → role) of cfg.remote (clients
    straight to the robot) and cfg.fleet (the robot joins the clinic's router); a one-line
    CertError when the certificates are not there."""
    r, fl = cfg.remote, cfg.fleet
    tls: dict[str, Any] = {"enable_mtls": True}
    remote_roles: dict[str, str] = {}
    if r.enabled:
        folder = cfg.resolve(r.certs_dir)
        for f in ("ca.pem", "robot.pem", "robot.key"):
            if not (folder / f).is_file():
                raise CertError(f"remote: {folder / f} missing (exoctl certs init {folder})")
        remote_roles = load_roles(folder)
        if (folder / "ca.key").exists():
            log.warning(
                "remote: %s is on the robot: whoever reads it can issue certificates; keep it on the "
                "machine that issues them (exoctl certs)",
                folder / "ca.key",
            )
        tls |= {
            "root_ca_certificate": str(folder / "ca.pem"),
            "listen_private_key": str(folder / "robot.key"),
            "listen_certificate": str(folder / "robot.pem"),
        }
    revoked = tuple(x.cn for x in read_revoked(cfg.resolve(r.certs_dir))) if r.enabled else ()
    doc = acl(cfg.robot.name, remote_roles, r.local or not r.enabled, revoked)
    inserts: dict[str, str] = {}
    if fl.router:
        folder = cfg.resolve(fl.certs_dir)
        name = cfg.robot.name
        pem, key, ca = (folder / f"{name}.pem", folder / f"{name}.key", folder / "ca.pem")
        for need in (pem, key, ca, folder / "router.pem"):
            if not need.is_file():
                raise CertError(f"fleet: {need} missing (the clinic's certs: ca.pem, router.pem, {name}.pem/.key)")
        if (
            r.enabled
            and tls["root_ca_certificate"] != str(ca)
            and ca.read_bytes() != Path(tls["root_ca_certificate"]).read_bytes()
        ):
            raise CertError(f"fleet: {ca} is not remote's CA ({tls['root_ca_certificate']}): one CA for both")
        tls |= {
            "root_ca_certificate": str(ca),
            "connect_private_key": str(key),
            "connect_certificate": str(pem),
            "verify_name_on_connect": True,
        }
        from exoctl.remote.certs import common_name

        rules, subject, policy = daemon_fleet_rules(name, common_name(folder / "router.pem"))
        doc["rules"] += rules
        doc["subjects"].append(subject)
        doc["policies"].append(policy)
        # the router may be down or not yet up: the session opens at once and connects when it can
        inserts |= {
            "connect/endpoints": json.dumps([fl.router]),
            "connect/timeout_ms": "0",
            "connect/exit_on_failure": "false",
            "connect/retry": json.dumps({"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}),
            "transport/link/tx/lease": "2000",
        }
    inserts |= {
        "transport/link/tls": json.dumps(tls),
        "access_control": json.dumps(doc),
        # gossip would let a remote peer learn of, and connect to, other peers: off on the secure side
        "scouting/gossip/enabled": "false",
    }
    return inserts, daemon_roles(cfg)


def client_settings(cert: Path, endpoints: list[str]) -> tuple[dict[str, str], str]:
    """(json5 insertions for a remote client's Zenoh config, its CN): the CA beside the
    certificate (DIR/ca.pem for --cert DIR/NAME), mTLS, the name checked on connect."""
    from exoctl.remote.certs import common_name

    stem = cert.with_suffix("") if cert.suffix in (".pem", ".key") else cert
    pem, key, ca = stem.with_suffix(".pem"), stem.with_suffix(".key"), stem.parent / "ca.pem"
    for f in (pem, key, ca):
        if not f.is_file():
            raise CertError(f"--cert {cert}: {f} missing")
    bad = [e for e in endpoints if not e.startswith("tls/")]
    if bad:
        raise CertError(f"--cert needs tls/HOST:PORT endpoints, got {', '.join(bad)}")
    tls = {
        "root_ca_certificate": str(ca),
        "connect_private_key": str(key),
        "connect_certificate": str(pem),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    return {"transport/link/tls": json.dumps(tls), "scouting/gossip/enabled": "false"}, common_name(pem)


__all__ = ["ALLOWED", "ROLES", "acl", "client_settings", "daemon_settings", "refusal"]
