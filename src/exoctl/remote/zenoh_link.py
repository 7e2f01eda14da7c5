"""Eclipse Zenoh: the daemon's outside interface, and the clients' side of it.

The key space, under a robot name (`[robot] name`), is core/feeds.py's table: each
feed's key, who publishes it and how a client knows it is the daemon's, the queries
(params, status, robot_description, cmd/<command>) and a remote certificate's own space
(as/<CN>/, bound by the ACL: remote/access.py). The payloads: docs/operations.md.

Sessions are peers with multicast scouting off; the daemon listens on
`tcp/127.0.0.1:7447` (config/zenoh.json5), clients connect to it and listen on an
ephemeral loopback port, and gossip (over those loopback sessions only) lets clients
reach each other (a peer does not route between other peers: the emulator's truth
reaches a monitor that way). Remote access is the [remote] section's (mTLS and an
ACL, remote/access.py), never a default.

The daemon's side runs in its interface process (interface.py), never in the loop's:
its callbacks never block; reads (params, status) are answered from snapshots,
requests are handed to the loop through shared memory and answered when it has.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from exoctl.core.feeds import FEEDS, QUERIES, Vouch, base, identity_space, keys, remote_keys, split
from exoctl.remote.identity import DEFAULT_DIR as DEFAULT_IDENTITY_DIR
from exoctl.remote.identity import NONCE_BYTES, TrustedKey
from exoctl.remote.provenance import Provenance

log = logging.getLogger("exoctl.zenoh")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
URGENT = ("estop", "stop")  # never refused as busy: what makes the exoskeleton safe must get through


class ZenohError(RuntimeError):
    pass


SIGNED_FEEDS = frozenset(f.key for f in FEEDS if f.vouch is Vouch.SEALED)  # sealed by the daemon's key
TAGGED_FEEDS = frozenset(f.key for f in FEEDS if f.vouch is Vouch.TAGGED)  # the loop's rate: a source tag


LOCAL_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


def make_config(
    path: str | Path | None = None, listen: list[str] | None = None, connect: list[str] | None = None
) -> zenoh.Config:
    """A peer config: from the file if given, scouting off, endpoints as asked."""
    try:
        cfg = zenoh.Config.from_file(str(path)) if path else zenoh.Config()
    except Exception as exc:  # zenoh raises its own error type for bad files
        raise ZenohError(f"{path}: not a valid Zenoh config: {exc}") from None
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "true")
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 now (for a daemon of one's own: tests, benchmarks)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_loopback_config(path: Path, port: int) -> Path:
    """A daemon's Zenoh file listening on tcp/127.0.0.1:<port> only, scouting as shipped."""
    path.write_text(
        f'{{ mode: "peer", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }}, '
        "scouting: { multicast: { enabled: false }, gossip: { enabled: true } } }"
    )
    return path


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(cfg)
    except Exception as exc:
        raise ZenohError(f"cannot open a Zenoh session: {exc}") from None


def _endpoints(path: str | Path, which: str) -> list[str] | None:
    try:
        cfg = zenoh.Config.from_file(str(path))
        value = cfg.get_json(f"{which}/endpoints")
    except Exception:
        return None
    if isinstance(value, str):
        value = json.loads(value)
    if isinstance(value, dict):  # per-mode form {peer: [...], router: [...]}
        value = value.get("peer") or next(iter(value.values()), [])
    return [str(e) for e in value or []]


def listen_endpoints(path: str | Path) -> list[str]:
    """The endpoints a daemon config listens on (what clients should connect to)."""
    return _endpoints(path, "listen") or [DEFAULT_ENDPOINT]


def is_loopback_endpoint(endpoint: str) -> bool:
    """tcp/127.0.0.1:7447, tcp/localhost:0, tcp/[::1]:7447 (and a Unix socket): this host only."""
    proto, _, address = endpoint.partition("/")
    if proto.startswith("unixsock"):
        return True
    address = address.split("#", 1)[0].split("?", 1)[0]
    host = address[1 : address.find("]")] if address.startswith("[") else address.rpartition(":")[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def plain_links_off_loopback(path: str | Path) -> list[str]:
    """The config's listen and connect endpoints that are neither TLS nor on loopback: each
    gives whoever is on that network what a local tool has."""
    ends = (_endpoints(path, "listen") or []) + (_endpoints(path, "connect") or [])
    return [e for e in ends if not e.startswith("tls/") and not is_loopback_endpoint(e)]


# -- the clients' side -------------------------------------------------------------------------
def command_payload(cmd: str, body: dict[str, Any] | None = None) -> bytes:
    """A command's query body: it names the command (the daemon refuses a body that does not)."""
    return json.dumps({**(body or {}), "cmd": cmd}).encode()


class Client:
    """What the CLI (and tests) use: queries with a timeout, subscriptions."""

    def __init__(
        self,
        robot: str,
        connect: list[str],
        timeout_s: float = 2.0,
        cert: Path | None = None,
        identity_dir: Path | None = None,
        daemon_user: str | None = None,
    ) -> None:
        """A local client (loopback TCP), or with `cert` (DIR/NAME: NAME.pem, NAME.key and
        the CA's ca.pem in DIR) a remote one over mutual TLS, speaking as the certificate's name.

        A local client believes only replies signed with the daemon's key from
        `identity_dir` (identity.py); a remote one, only its TLS link to the robot's
        certificate (the daemon's ACL lets no other session answer on it)."""
        self.robot = robot
        self.k = keys(robot)
        self.timeout_s = timeout_s
        self.identity: str | None = None
        self.trusted: TrustedKey | None = None
        self.foreign_replies = 0  # answers not the daemon's, ignored
        self.bad_samples = 0  # published samples a subscriber could not take, or not the daemon's
        self.provenance: dict[str, Provenance] = {}  # per robot: whose telemetry is the daemon's
        if cert is None:
            cfg = make_config(listen=["tcp/127.0.0.1:0"], connect=connect)
            # Loopback retries are cheap: a console or monitor is live again within ~0.5 s of
            # a daemon's return, not after Zenoh's default backoff of up to 4 s.
            cfg.insert_json5("connect/retry", json.dumps(LOCAL_RETRY))
            self.trusted = TrustedKey(identity_dir or Path(DEFAULT_IDENTITY_DIR), robot, daemon_user)
        else:
            from exoctl.remote.access import client_settings

            inserts, self.identity = client_settings(cert, connect)
            cfg = make_config(listen=[], connect=connect)
            # a client, not a peer: every query goes to the session it connects to (a robot, or the
            # clinic's router), which routes it; a peer would ask only where it had seen a
            # queryable declared, and the router's ACL shows a person no robot's declarations
            cfg.insert_json5("mode", '"client"')
            # a refused handshake (another CA, an expired certificate) fails here, not forever
            inserts.update({"connect/timeout_ms": str(int(timeout_s * 1000) + 2000), "connect/exit_on_failure": "true"})
            for path, value in inserts.items():
                cfg.insert_json5(path, value)
            space = identity_space(robot, self.identity)  # the ACL lets this certificate ask here only
            self.k.update({name: f"{space}/{name}" for name in (*QUERIES, "cmd")})
        try:
            self.session = open_session(cfg)
        except ZenohError as exc:
            if cert is None:
                raise
            raise ZenohError(
                f"no TLS session with {', '.join(connect)} as {self.identity!r}: the daemon refused "
                f"the certificate (another CA, expired, or not its endpoint) or is not there"
            ) from exc
        self.tag = str(self.session.info.zid()).encode()  # the daemon bounds queries per tag

    def feeds(self) -> list[str]:
        """The keys that carry everything published: exo/<robot>/** locally; a remote
        client may subscribe to the daemon's feeds by their exact keys only."""
        if self.identity is None:
            return [f"{base(self.robot)}/**"]
        return remote_keys(self.robot)

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def query(self, key: str, payload: bytes | None = None, timeout_s: float | None = None) -> dict[str, Any] | None:
        """The daemon's reply as JSON; None if nothing answered within the timeout; an
        `unconfirmed` refusal if only others answered (an impostor's reply is never taken).

        The query goes to every matching queryable (a peer that declares the same key gets
        it too, and cannot keep it from the daemon)."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        asked = key.split("?", 1)[0]
        sent = payload or b""
        foreign = 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            nonce = os.urandom(NONCE_BYTES)
            replies = self.session.get(
                key,
                payload=payload,
                timeout=left,
                attachment=nonce + self.tag,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            for reply in replies:
                sample = reply.ok
                if sample is None and self.trusted is None:  # the TLS link is the daemon's own
                    err = reply.err
                    return {"ok": False, "error": err.payload.to_string() if err else "error reply"}
                body = self._daemons(sample, nonce, asked, sent)
                if body is None:
                    foreign += 1
                    self.foreign_replies += 1
                    continue
                try:
                    answer = json.loads(body)
                except ValueError:
                    return {"ok": False, "error": "the daemon sent malformed JSON"}
                return answer if isinstance(answer, dict) else {"ok": False, "error": "the daemon sent no object"}
            # No answer of the daemon's yet (a session still connecting): ask again until the deadline.
            time.sleep(0.05)
        if foreign:
            why = self.trusted.problem if self.trusted is not None and self.trusted.problem else "not signed by it"
            return {
                "ok": False,
                "unconfirmed": True,
                "error": f"NOT confirmed by the daemon: {foreign} answer(s) came from others, ignored ({why})",
            }
        return None

    def _daemons(self, sample: Any, nonce: bytes, asked: str, sent: bytes) -> bytes | None:
        """The reply's payload if it is the daemon's own (signed over this query), else None."""
        if sample is None:
            return None
        body = sample.payload.to_bytes()
        if self.trusted is None:
            return body
        att = sample.attachment
        return body if att is not None and self.trusted.verify(att.to_bytes(), nonce, asked, sent, body) else None

    def status(self) -> dict[str, Any] | None:
        st = self.query(self.k["status"])
        if st is not None and "source" in st:
            self._provenance(self.robot).learn(st)  # the daemon's answer: its telemetry's session
        return st

    def robot_description(self) -> str | None:
        """The robot's URDF, as the daemon answers it (None: no answer)."""
        r = self.query(self.k["robot_description"])
        data = r.get("data") if isinstance(r, dict) else None
        return data if isinstance(data, str) else None

    def params(self, key: str | None = None) -> dict[str, Any] | None:
        return self.query(f"{self.k['params']}?key={key}" if key else self.k["params"])

    def set(self, changes: dict[str, Any], by: str) -> dict[str, Any] | None:
        return self.query(self.k["params"], json.dumps({"set": changes, "by": by}).encode())

    def set_raw(self, payload: bytes) -> dict[str, Any] | None:
        return self.query(self.k["params"], payload)

    def command(self, cmd: str, body: dict[str, Any] | None = None) -> dict[str, Any] | None:
        return self.query(f"{self.k['cmd']}/{cmd}", command_payload(cmd, body))

    def subscribe(self, key: str, callback: Callable[[str, bytes], None], from_daemon: bool = False) -> Any:
        """Samples of key (an expression) to callback(key, payload). With `from_daemon`, each
        sample of a robot's daemon feed must be the daemon's: its signed feeds (status, events,
        strides, parameter changes) of its running launch, fresh and in order (identity.py);
        its telemetry and joint states of the session that status vouches for, each cycle
        once (provenance.py). Others under the expression (the emulator's truth) pass. A
        sample refused, or that the callback cannot take (any local peer may publish under
        exo/**), is counted (`bad_samples`, `foreign_samples`, `duplicate_samples`), dropped."""

        def on_sample(s: Any) -> None:
            try:
                payload = s.payload.to_bytes()
                sample_key = str(s.key_expr)
                if from_daemon and not self._from_daemon(sample_key, s.attachment, payload):
                    return
                callback(sample_key, payload)
            except Exception:
                self.bad_samples += 1

        return self.session.declare_subscriber(key, on_sample)

    def _from_daemon(self, key: str, attachment: Any, payload: bytes) -> bool:
        where = split(key)
        if where is None:
            return True
        robot, feed = where
        att = attachment.to_bytes() if attachment is not None else None
        if feed in SIGNED_FEEDS:
            if self.trusted is not None and (
                robot != self.robot or att is None or not self.trusted.verify_published(att, key, payload)
            ):
                self.bad_samples += 1
                return False
            if feed == "status":
                self._provenance(robot).learn(json.loads(payload))
            return True
        if feed in TAGGED_FEEDS:
            # a local client checks the source; through TLS the ACL admits only the robot there
            return self._provenance(robot).take(feed, att, vouched=self.trusted is not None)
        return True

    def _provenance(self, robot: str) -> Provenance:
        p = self.provenance.get(robot)
        if p is None:
            p = self.provenance[robot] = Provenance()
        return p

    @property
    def foreign_samples(self) -> int:
        """Telemetry not of the daemon's vouched session (or before its first status), dropped."""
        return sum(p.foreign for p in self.provenance.values())

    @property
    def duplicate_samples(self) -> int:
        """Telemetry cycles already taken, dropped."""
        return sum(p.duplicates for p in self.provenance.values())
