"""Eclipse Zenoh: the daemon's outside interface, and the clients' side of it.

Key space, under a robot name (`[robot] name`):
  exo/<robot>/telemetry      every cycle (or every Nth): exoctl.Cycle JSON (records.py)
  exo/<robot>/status         a few Hz, and queryable: exoctl.Status JSON
  exo/<robot>/events         mode changes, faults, parameter changes: foxglove.Log JSON
  exo/<robot>/params         queryable: no payload → all; ?key=K → one; payload
                             {"set": {K: V, ...}, "by": "who"} → set (all or nothing)
  exo/<robot>/cmd/<start|stop|estop|reset>   queryable; replies {"ok": bool, ...}
  exo/<robot>/sim/truth      exo-motorsim's ground truth (exoctl.SimTruth JSON)

Sessions are peers with multicast scouting off; the daemon listens on
`tcp/127.0.0.1:7447` (config/zenoh.json5), clients connect to it and listen on an
ephemeral loopback port, and gossip (over those loopback sessions only) lets clients
reach each other (a peer does not route between other peers: the emulator's truth
reaches a monitor that way). Remote access is a config choice (another endpoint in
that file), never a default.

The daemon's Zenoh callbacks never block and never touch the loop: they hand a
request to the loop's queue; the loop answers between cycles; a responder thread
sends the reply. Reads (params, status) are answered from immutable snapshots.
"""
from __future__ import annotations

import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import zenoh

from .params import KEYS, MAX_SET_BYTES

if TYPE_CHECKING:
    from .daemon import Daemon

log = logging.getLogger("exoctl.zenoh")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
COMMANDS = ("start", "stop", "estop", "reset")


class ZenohError(RuntimeError):
    pass


def keys(robot: str) -> dict[str, str]:
    base = f"exo/{robot}"
    return {"telemetry": f"{base}/telemetry", "status": f"{base}/status", "events": f"{base}/events",
            "params": f"{base}/params", "cmd": f"{base}/cmd", "truth": f"{base}/sim/truth"}


def make_config(path: str | Path | None = None, listen: list[str] | None = None,
                connect: list[str] | None = None) -> zenoh.Config:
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
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:%d"] }, '
                    'scouting: { multicast: { enabled: false }, gossip: { enabled: true } } }' % port)
    return path


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(cfg)
    except Exception as exc:
        raise ZenohError(f"cannot open a Zenoh session: {exc}") from None


def listen_endpoints(path: str | Path) -> list[str]:
    """The endpoints a daemon config listens on (what clients should connect to)."""
    try:
        cfg = zenoh.Config.from_file(str(path))
        value = cfg.get_json("listen/endpoints")
    except Exception:
        return [DEFAULT_ENDPOINT]
    if isinstance(value, str):
        value = json.loads(value)
    if isinstance(value, dict):  # per-mode form {peer: [...], router: [...]}
        value = value.get("peer") or next(iter(value.values()), [])
    return list(value) or [DEFAULT_ENDPOINT]


# -- the daemon's side -------------------------------------------------------------------------
class DaemonZenoh:
    """Publishers, queryables and the responder thread of one daemon."""

    def __init__(self, daemon: "Daemon") -> None:
        from .daemon import Request

        self._Request = Request
        self.daemon = daemon
        cfg = daemon.cfg
        self.k = keys(cfg.robot.name)
        self.session = open_session(make_config(cfg.resolve(cfg.telemetry.zenoh_config)))
        js = zenoh.Encoding.APPLICATION_JSON
        self.pub = {name: self.session.declare_publisher(self.k[name], encoding=js,
                                                         congestion_control=zenoh.CongestionControl.DROP)
                    for name in ("telemetry", "status", "events")}
        self._replies: queue.Queue[tuple[Any, dict[str, Any]] | None] = queue.Queue()
        self._status_json = b"{}"
        self.queryables = [self.session.declare_queryable(self.k["params"], self._on_params),
                           self.session.declare_queryable(self.k["status"], self._on_status)]
        for c in COMMANDS:
            self.queryables.append(self.session.declare_queryable(f"{self.k['cmd']}/{c}",
                                                                  lambda q, c=c: self._on_cmd(q, c)))
        self._responder = threading.Thread(target=self._respond, name="zenoh-replies", daemon=True)
        self._responder.start()
        log.info("zenoh: %s/** (listening on %s)", f"exo/{cfg.robot.name}",
                 ", ".join(listen_endpoints(cfg.resolve(cfg.telemetry.zenoh_config))))

    # publisher for Telemetry (runs on the telemetry thread)
    def publish(self, kind: str, payload: bytes) -> None:
        if kind == "status":
            self._status_json = payload
            self.pub["status"].put(payload)
        elif kind == "telemetry":
            self.pub["telemetry"].put(payload)
        elif kind in ("event", "params"):
            self.pub["events"].put(payload)

    @staticmethod
    def _reply(query: Any, obj: dict[str, Any]) -> None:
        try:
            query.reply(query.key_expr, json.dumps(obj), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:
            log.warning("zenoh reply failed: %s", exc)
        finally:
            try:
                query.drop()
            except Exception:
                pass

    def _respond(self) -> None:
        while True:
            item = self._replies.get()
            if item is None:
                return
            self._reply(*item)

    def _hand_over(self, query: Any, kind: str, payload: Any, by: str) -> None:
        req = self._Request(kind, payload, by=by)
        req.on_done = lambda result, q=query: self._replies.put((q, result))
        self.daemon.submit(req)

    def _who(self, query: Any, stated: Any = None) -> str:
        who = stated if isinstance(stated, str) and 0 < len(stated) <= 100 else None
        try:
            src = query.source_info
            zid = str(src.source_id.zid) if src is not None and src.source_id is not None else None
        except Exception:
            zid = None
        return " ".join(x for x in (who, f"zid {zid}" if zid else None) if x) or "zenoh"

    def _on_params(self, query: Any) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if not payload:
            key = query.parameters.get("key") if query.parameters is not None else None
            params = self.daemon.params.as_dict()
            if key:
                if key not in params:
                    return self._reply(query, {"ok": False, "error": f"{key}: unknown parameter (known: {', '.join(KEYS)})"})
                return self._reply(query, {"ok": True, "params": {key: params[key]}})
            return self._reply(query, {"ok": True, "params": params})
        if len(payload) > MAX_SET_BYTES:
            return self._reply(query, {"ok": False, "error": f"payload of {len(payload)} bytes refused "
                                                              f"(at most {MAX_SET_BYTES})"})
        try:
            body = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return self._reply(query, {"ok": False, "error": f"malformed JSON: {exc}"})
        if not isinstance(body, dict) or not isinstance(body.get("set"), dict) or set(body) - {"set", "by"}:
            return self._reply(query, {"ok": False, "error": 'expected {"set": {key: value, ...}, "by": "who"}'})
        self._hand_over(query, "set", body["set"], self._who(query, body.get("by")))

    def _on_status(self, query: Any) -> None:
        try:
            query.reply(query.key_expr, self._status_json, encoding=zenoh.Encoding.APPLICATION_JSON)
        finally:
            query.drop()

    def _on_cmd(self, query: Any, cmd: str) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        body: dict[str, Any] = {}
        if payload:
            if len(payload) > MAX_SET_BYTES:
                return self._reply(query, {"ok": False, "error": "payload too large"})
            try:
                body = json.loads(payload)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                return self._reply(query, {"ok": False, "error": f"malformed JSON: {exc}"})
            if not isinstance(body, dict):
                return self._reply(query, {"ok": False, "error": "expected a JSON object"})
        arg = body.get("mode") if cmd == "start" else None
        if arg is not None and arg not in ("active", "passive"):
            return self._reply(query, {"ok": False, "error": f"mode: must be active or passive, got {arg!r}"})
        self._hand_over(query, cmd, arg, self._who(query, body.get("by")))

    def close(self) -> None:
        self._replies.put(None)
        self._responder.join(2)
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


def daemon_publisher_factory(daemon: "Daemon") -> Callable[[str, bytes], None]:
    link = DaemonZenoh(daemon)
    daemon.closers.append(link.close)
    return link.publish


# -- the clients' side -------------------------------------------------------------------------
class Client:
    """What the CLI (and tests) use: queries with a timeout, subscriptions."""

    def __init__(self, robot: str, connect: list[str], timeout_s: float = 2.0) -> None:
        self.robot = robot
        self.k = keys(robot)
        self.timeout_s = timeout_s
        self.session = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=connect))

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def query(self, key: str, payload: bytes | None = None, timeout_s: float | None = None) -> dict[str, Any] | None:
        """The first reply's JSON, or None if nothing answered within the timeout."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            replies = self.session.get(key, payload=payload, timeout=left) if payload is not None \
                else self.session.get(key, timeout=left)
            for reply in replies:
                sample = reply.ok
                if sample is None:
                    err = reply.err
                    return {"ok": False, "error": err.payload.to_string() if err else "error reply"}
                try:
                    return json.loads(sample.payload.to_bytes())
                except json.JSONDecodeError:
                    return {"ok": False, "error": "the daemon sent malformed JSON"}
            # No queryable yet (a session still connecting): try again until the deadline.
            time.sleep(0.05)

    def status(self) -> dict[str, Any] | None:
        return self.query(self.k["status"])

    def params(self, key: str | None = None) -> dict[str, Any] | None:
        return self.query(f"{self.k['params']}?key={key}" if key else self.k["params"])

    def set(self, changes: dict[str, Any], by: str) -> dict[str, Any] | None:
        return self.query(self.k["params"], json.dumps({"set": changes, "by": by}).encode())

    def set_raw(self, payload: bytes) -> dict[str, Any] | None:
        return self.query(self.k["params"], payload)

    def command(self, cmd: str, body: dict[str, Any] | None = None) -> dict[str, Any] | None:
        return self.query(f"{self.k['cmd']}/{cmd}", json.dumps(body or {}).encode())

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> Any:
        return self.session.declare_subscriber(key, lambda s: callback(str(s.key_expr), s.payload.to_bytes()))
