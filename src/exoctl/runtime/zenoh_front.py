"""The daemon's Zenoh front, in its interface process: publishers and queryables.

Callbacks run on Zenoh's threads; none waits for the loop (see DaemonZenoh). Every
reply is signed with the interface's key (remote/identity.py), every payload parsed
by core/untrusted.py, and no input can end a callback without an answer.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from typing import Any, Protocol

import zenoh

from exoctl.config.params import KEYS, MAX_SET_BYTES
from exoctl.config.settings import ExoConfig
from exoctl.core.feeds import COMMANDS, FEEDS, IDENTITY_SPACE, Vouch, base, identity_of, keys
from exoctl.core.untrusted import BadInput, clean_text, parse_object, patient_id
from exoctl.record.strict_json import dumps
from exoctl.remote.access import daemon_settings, refusal
from exoctl.remote.identity import NONCE_BYTES, DaemonKey
from exoctl.remote.provenance import source_tag, zid_bytes
from exoctl.remote.zenoh_link import URGENT, listen_endpoints, make_config, open_session

log = logging.getLogger("exoctl.zenoh")

Reply = Callable[[dict[str, Any]], None]
BODY_KEYS = {
    "start": {"cmd", "by", "mode", "patient"},
    "stop": {"cmd", "by", "release"},
    "estop": {"cmd", "by"},
    "reset": {"cmd", "by"},
}
WILDCARD_CHARS = ("*", "$")  # Zenoh's wildcards: `*`, `**`, `$*`
# what the interface publishes (a feed of its own, on Zenoh): sealed, or tagged at the loop's rate
PUBLISHED = tuple(
    f.name for f in FEEDS if f.publisher == "exoctld" and f.key is not None and f.vouch in (Vouch.SEALED, Vouch.TAGGED)
)
TAGGED = frozenset(f.name for f in FEEDS if f.vouch is Vouch.TAGGED)


class FrontHost(Protocol):
    """What the front needs of the interface process that serves it."""

    cfg: ExoConfig
    counters: Any
    params: Any
    key: DaemonKey
    robot_description_json: bytes  # the URDF, std_msgs/String JSON

    @property
    def status_json(self) -> bytes: ...

    def admit(self, client: str) -> bool: ...

    def submit_set(self, changes: dict[str, Any], who: str, reply: Reply) -> str | None: ...

    def forward(self, cmd: str, arg: Any, who: str, reply: Reply) -> str | None: ...

    def on_started(self, answer: dict[str, Any], patient: str | None, who: str) -> None: ...


class DaemonZenoh:
    """Publishers and queryables of one daemon, served by its interface process.

    Callbacks run on Zenoh's threads; none waits for the loop: reads come from the
    interface's snapshot, requests are handed over and answered when the loop's answer
    comes back (on another thread). Each client (the tag a Client attaches to its
    queries) is bounded; an e-stop is never refused as busy.
    """

    def __init__(self, interface: FrontHost, cfg: ExoConfig) -> None:
        self.interface = interface
        self.cfg = cfg
        self.robot = cfg.robot.name
        self.k = keys(cfg.robot.name)
        self.published = self.publish_errors = self.queries = self.busy = 0
        self.roles: dict[str, str] = {}
        self._open()
        log.info(
            "zenoh: %s/** (listening on %s)%s",
            base(cfg.robot.name),
            ", ".join(self.listen),
            f"; remote: mTLS, {len(self.roles)} certificates in roles.toml" if cfg.remote.enabled else "",
        )

    def _open(self) -> None:
        """The session, its publishers and queryables, with the ACL of the certificates valid now."""
        zcfg_path = self.cfg.resolve(self.cfg.telemetry.zenoh_config)
        listen = listen_endpoints(zcfg_path)
        zcfg = make_config(zcfg_path)
        if self.cfg.remote.enabled or self.cfg.fleet.router:
            inserts, self.roles = daemon_settings(self.cfg)
            if self.cfg.remote.enabled:
                listen = (listen if self.cfg.remote.local else []) + list(self.cfg.remote.listen)
            inserts["listen/endpoints"] = json.dumps(listen)
            for path, value in inserts.items():
                zcfg.insert_json5(path, value)
        self.listen = listen
        self.session = open_session(zcfg)
        self.source_hex = str(self.session.info.zid())  # announced in the signed status (provenance.py)
        self.source = zid_bytes(self.source_hex)
        # at the clinic's router, this robot is there while this token is (exoctl fleet)
        self.alive = self.session.liveliness().declare_token(self.k["alive"]) if self.cfg.fleet.router else None
        js = zenoh.Encoding.APPLICATION_JSON
        self.pub = {
            name: self.session.declare_publisher(
                self.k[name], encoding=js, congestion_control=zenoh.CongestionControl.DROP
            )
            for name in PUBLISHED
        }
        reads = {"params": self._on_params, "status": self._on_status, "robot_description": self._on_robot_description}
        # each queryable answers on its own concrete key, also a wildcard's read of it
        self.queryables = [
            self.session.declare_queryable(self.k[name], self._read_handler(handler, self.k[name]))
            for name, handler in reads.items()
        ]
        for c in COMMANDS:
            own = f"{self.k['cmd']}/{c}"
            self.queryables.append(self.session.declare_queryable(own, self._cmd_handler(c, own)))
        if (
            self.cfg.remote.enabled or self.cfg.fleet.router
        ):  # each certificate speaks under its own name (the ACLs see to it)
            space = f"{base(self.robot)}/{IDENTITY_SPACE}/*"
            self.queryables += [
                self.session.declare_queryable(f"{space}/{name}", self._read_handler(handler, None))
                for name, handler in reads.items()
            ]
            for c in COMMANDS:
                own = f"{space}/cmd/{c}"
                self.queryables.append(self.session.declare_queryable(own, self._cmd_handler(c, own)))

    def reopen(self) -> None:
        """Close the session and open it again (after a revocation: Zenoh's ACL is fixed when a
        session opens, so a revoked certificate's subscriptions go only with its links)."""
        self._close_session()
        for attempt in range(20):  # its ports may take a moment to be free again
            try:
                self._open()
                return
            except Exception as exc:
                if attempt == 19:
                    raise
                log.warning("zenoh: reopening after a revocation: %s; again in 0.25 s", exc)
                time.sleep(0.25)

    def reload_roles(self) -> tuple[str, str]:
        """Re-read roles.toml and revoked.toml (SIGHUP): a revoked certificate is refused every
        request from now on. On a file that does not read, every certificate is refused.
        Returns the event to log (level, message)."""
        from exoctl.remote.access import daemon_roles

        try:
            fresh = daemon_roles(self.cfg)
        except Exception as exc:
            self.roles = {}
            return "error", f"remote: {exc}; every certificate is refused until it reads"
        gone = sorted(set(self.roles) - set(fresh))
        self.roles = fresh
        if gone and self.cfg.remote.enabled:
            self.reopen()  # their open subscriptions end with their links; the new ACL lets none back
        refused = f"; refused now: {', '.join(gone)} (their links closed)" if gone else ""
        return "info", f"remote: {len(fresh)} certificates valid{refused}"

    def _read_handler(self, handler: Callable[[Any, str | None], None], own_key: str | None) -> Callable[[Any], None]:
        return self._guarded(lambda query: handler(query, own_key))

    def _cmd_handler(self, cmd: str, own_key: str) -> Callable[[Any], None]:
        return self._guarded(lambda query: self._on_cmd(query, cmd, own_key))

    def _inexact(self, query: Any, own_key: str, what: str) -> bool:
        """Refuse (one line, nothing done) a command asked by a wildcard: a read of
        `exo/<robot>/**` reaches every queryable, and must never start, stop or reset."""
        key = str(query.key_expr)
        if not any(c in key for c in WILDCARD_CHARS):
            return False
        self.interface.counters.iface_refused += 1
        why = f"{what}: a command is asked on its own key ({own_key}), never by a wildcard ({clean_text(key, 60)})"
        self._reply(query, {"ok": False, "error": why}, on=own_key)
        return True

    def _guarded(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        """No input may end a Zenoh callback without an answer (nor kill its thread)."""

        def run(query: Any) -> None:
            try:
                handler(query)
            except Exception as exc:
                log.error("zenoh: a query on %s failed: %s: %s", query.key_expr, type(exc).__name__, exc)
                self._reply(query, {"ok": False, "error": "refused: the request could not be handled"})

        return run

    def publish(self, name: str, payload: bytes, seq: int = 0) -> None:
        """Put a sample; status and events are signed (a few a second: a local peer must not
        show the console a mode of its own making), telemetry at the loop's rate is not: it
        carries this session's id and its cycle (`seq`), which the signed status vouches for."""
        try:
            if name in TAGGED:
                self.pub[name].put(payload, attachment=source_tag(self.source, seq))
            else:
                self.pub[name].put(payload, attachment=self.interface.key.seal(self.k[name], payload))
            self.published += 1
        except Exception as exc:  # a network hiccup must not stop the record
            self.publish_errors += 1
            if self.publish_errors in (1, 10, 100) or self.publish_errors % 1000 == 0:
                log.warning("publish failed (%d so far): %s", self.publish_errors, exc)

    def _reply(self, query: Any, obj: dict[str, Any] | bytes, on: str | None = None) -> None:
        """Answer once, signed over the client's nonce, key and payload (identity.py); on the
        query's key, or `on` (a concrete key of ours: the answer to a wildcard query)."""
        try:
            payload = obj if isinstance(obj, bytes) else dumps(obj)
            att = query.attachment
            nonce = att.to_bytes()[:NONCE_BYTES] if att is not None else b""
            asked = query.payload.to_bytes() if query.payload is not None else b""
            key = str(query.key_expr)
            signature = self.interface.key.sign(nonce, key, asked, payload)
            query.reply(on or key, payload, encoding=zenoh.Encoding.APPLICATION_JSON, attachment=signature)
        except Exception as exc:
            log.warning("zenoh reply failed: %s", exc)
        finally:
            try:
                query.drop()
            except Exception:
                pass

    @staticmethod
    def client_of(query: Any) -> str:
        """The tag a local client attached after its nonce (its session id, as it says), else
        'anonymous'. Chosen by the client: it only shares out the local budget (Interface.admit)."""
        try:
            att = query.attachment
            tag = att.to_bytes()[NONCE_BYTES : NONCE_BYTES + 64].decode("utf-8", "replace") if att is not None else ""
        except Exception:
            tag = ""
        return clean_text(tag, 64) or "anonymous"

    def _admit(self, query: Any, client: str) -> bool:
        self.queries += 1
        self.interface.counters.iface_queries += 1
        if self.interface.admit(client):
            return True
        rate_hz = self.interface.cfg.interface.client_rate_hz
        self._busy(query, f"busy: client {client} is over {rate_hz:g} queries/s; retry in a moment")
        return False

    def _busy(self, query: Any, why: str) -> None:
        self.busy += 1
        self.interface.counters.iface_busy += 1
        self._reply(query, {"ok": False, "busy": True, "error": why})

    def identity(self, query: Any) -> tuple[str, str] | None:
        """(CN, role) of a query on a remote identity's key, else None (a local tool)."""
        name = identity_of(str(query.key_expr), self.robot)
        if name is None:
            return None
        return name, self.roles.get(name, "none")

    def _denied(self, query: Any, action: str) -> bool:
        """Refuse (one line, nothing done) what the sender's role may not do."""
        ident = self.identity(query)
        if ident is None:
            return False
        why = refusal(ident[1], ident[0], action)
        if why is None:
            return False
        self.interface.counters.iface_refused += 1
        self._reply(query, {"ok": False, "denied": True, "error": why})
        return True

    def _client(self, query: Any) -> str:
        """Whose budget a query spends: a certificate's name (the ACL binds it to the key),
        else 'local:' and the tag the client chose."""
        ident = self.identity(query)
        return f"cert:{ident[0]}" if ident else f"local:{self.client_of(query)}"

    def _who(self, stated: Any, query: Any) -> str:
        """The audit name: where the request came from first, then what a local client said
        of itself (control characters stripped), never a certificate's form."""
        ident = self.identity(query)
        if ident is not None:  # the certificate's name and role, never what the client typed
            return f"[cert] {ident[0]} ({ident[1]})"
        name = clean_text(stated)
        return f"[local] {name}" if name else "[local]"

    @staticmethod
    def _body(query: Any) -> tuple[dict[str, Any] | None, str | None]:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if not payload:
            return {}, None
        try:
            return parse_object(payload, MAX_SET_BYTES), None
        except BadInput as exc:
            return None, str(exc)

    def _on_status(self, query: Any, own_key: str | None) -> None:
        if self._admit(query, self._client(query)) and not self._denied(query, "status"):
            self._reply(query, self.interface.status_json, on=own_key)

    def _on_robot_description(self, query: Any, own_key: str | None) -> None:
        """The URDF (std_msgs/String), to whoever may read the status."""
        if self._admit(query, self._client(query)) and not self._denied(query, "status"):
            self._reply(query, self.interface.robot_description_json, on=own_key)

    def _on_params(self, query: Any, own_key: str | None) -> None:
        client = self._client(query)
        if not self._admit(query, client):
            return
        body, error = self._body(query)
        if error is not None or body is None:
            return self._reply(query, {"ok": False, "error": error}, on=own_key)
        if self._denied(query, "set" if body else "get"):
            return
        if not body:
            key = query.parameters.get("key") if query.parameters is not None else None
            params = self.interface.params.as_dict()
            if key:
                if key not in params:
                    why = f"{clean_text(key, 60)!r}: unknown parameter (known: {', '.join(KEYS)})"
                    return self._reply(query, {"ok": False, "error": why}, on=own_key)
                return self._reply(query, {"ok": True, "params": {key: params[key]}}, on=own_key)
            return self._reply(query, {"ok": True, "params": params}, on=own_key)
        if self._inexact(query, self.k["params"], "set"):
            return
        if not isinstance(body.get("set"), dict) or set(body) - {"set", "by"}:
            return self._reply(query, {"ok": False, "error": 'expected {"set": {key: value, ...}, "by": "who"}'})
        busy = self.interface.submit_set(body["set"], self._who(body.get("by"), query), lambda r: self._reply(query, r))
        if busy:
            self._busy(query, busy)

    def _on_cmd(self, query: Any, cmd: str, own_key: str) -> None:
        if self._inexact(query, own_key, cmd):
            return
        client = self._client(query)
        if cmd not in URGENT and not self._admit(query, client):
            return
        if self._denied(query, cmd):
            return
        body, error = self._body(query)
        if error is not None or body is None:
            return self._reply(query, {"ok": False, "error": error})
        if body.get("cmd") != cmd:  # an empty body, or one meant for another command, does nothing
            why = f'{cmd}: the body must name the command ({{"cmd": "{cmd}", ...}})'
            return self._reply(query, {"ok": False, "error": why})
        extra = set(body) - BODY_KEYS[cmd]
        if extra:
            first = clean_text(sorted(map(str, extra))[0], 40)
            why = f"{cmd}: unexpected {first!r} (it takes {', '.join(sorted(BODY_KEYS[cmd]))})"
            return self._reply(query, {"ok": False, "error": why})
        if not isinstance(body.get("release", False), bool):
            return self._reply(query, {"ok": False, "error": "release: expected true or false"})
        arg: Any = None
        if cmd == "start":
            arg = body.get("mode")
            if arg is not None and arg not in ("active", "passive"):
                return self._reply(query, {"ok": False, "error": f"mode: must be active or passive, got {arg!r}"})
            try:
                patient = None if body.get("patient") is None else patient_id(body["patient"])
            except BadInput as exc:
                return self._reply(query, {"ok": False, "error": str(exc)})
            who = self._who(body.get("by"), query)

            def started(answer: dict[str, Any]) -> None:  # the walk is this patient's once the loop says so
                self.interface.on_started(answer, patient, who)
                self._reply(query, answer)

            busy = self.interface.forward(cmd, arg, who, started)
            return self._busy(query, busy) if busy else None
        elif cmd == "stop" and body.get("release"):
            arg = {"release": True}
        busy = self.interface.forward(cmd, arg, self._who(body.get("by"), query), lambda r: self._reply(query, r))
        if busy:
            self._busy(query, busy)

    def close(self) -> None:
        self._close_session()

    def _close_session(self) -> None:
        if self.alive is not None:
            try:
                self.alive.undeclare()
            except Exception:
                pass
        for q in self.queryables:
            try:
                q.undeclare()
            except Exception:
                pass
        for p in self.pub.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self.session.close()
