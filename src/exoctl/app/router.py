"""`exoctl router`: the clinic's Zenoh router, mutual TLS only, the clinic's ACL, and the
register of every robot it has seen (for `exoctl fleet`).

The router is Zenoh's own (the eclipse-zenoh package runs one in process in mode
"router"); with --zenohd the Rust `zenohd` is run instead on the same config (written to
a file beside the certificates), without the register. SIGHUP re-reads roles.toml and
revoked.toml (the session is reopened with the new ACL: clients and robots reconnect
within a few seconds; the robots walk on meanwhile); SIGTERM ends it.
"""

from __future__ import annotations

import json
import logging
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from exoctl.core.errors import EXIT_USAGE, ExoError
from exoctl.core.feeds import ALIVE, FLEET_REGISTRY, key, split
from exoctl.record.strict_json import dumps
from exoctl.remote.fleet import router_settings

log = logging.getLogger("exoctl.router")


class Register:
    """Every robot whose liveliness token the router has seen: alive now, or since when gone."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.robots: dict[str, dict[str, Any]] = {}

    def on_token(self, sample: Any) -> None:
        where = split(str(sample.key_expr))
        if where is None or where[1] != ALIVE:
            return
        name, now = where[0], time.time()
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            r = self.robots.setdefault(name, {"name": name, "first_seen": now})
            r["alive"] = alive
            r["since" if alive else "gone_since"] = now
            if alive:
                r.pop("gone_since", None)
        log.info("robot %s %s", name, "joined" if alive else "left")

    def snapshot(self) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(r) for _, r in sorted(self.robots.items())]


class FleetRouter:
    """One router session (reopened on reload) with the register's subscriber and queryable."""

    def __init__(self, certs_dir: Path, listen: list[str]) -> None:
        self.certs_dir = certs_dir
        self.listen = listen
        self.register = Register()
        self.session: zenoh.Session | None = None
        self._held: list[Any] = []
        self.open()

    def config(self) -> zenoh.Config:
        cfg = zenoh.Config()
        for path, value in router_settings(self.certs_dir, self.listen).items():
            cfg.insert_json5(path, value)
        return cfg

    def open(self) -> None:
        cfg = self.config()  # before the old session closes: a bad roles.toml keeps the router up
        self.close()
        try:
            self.session = zenoh.open(cfg)
        except Exception as exc:
            raise ExoError(f"router: cannot listen on {', '.join(self.listen)}: {exc}") from None
        s = self.session
        self._held = [
            s.liveliness().declare_subscriber(key("*", ALIVE), self.register.on_token, history=True),
            s.declare_queryable(FLEET_REGISTRY, self._on_register),
        ]

    def _on_register(self, query: Any) -> None:
        try:
            query.reply(FLEET_REGISTRY, dumps({"robots": self.register.snapshot(), "stamp_s": time.time()}))
        except Exception as exc:  # a query must never end the router's thread
            log.warning("register query failed: %s", exc)

    def close(self) -> None:
        for h in self._held:
            try:
                h.undeclare()
            except Exception:
                pass
        self._held = []
        if self.session is not None:
            self.session.close()
            self.session = None


def run_zenohd(certs_dir: Path, listen: list[str]) -> int:
    """The Rust router on the same settings (no register: `exoctl fleet` then lists robots by liveliness only)."""
    exe = shutil.which("zenohd")
    if exe is None:
        raise ExoError("--zenohd: no zenohd on PATH (install it, or run without --zenohd)", EXIT_USAGE)
    doc: dict[str, Any] = {}
    for path, value in router_settings(certs_dir, listen).items():
        node = doc
        *head, last = path.split("/")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = json.loads(value)
    cfg_path = certs_dir / "zenohd.json5"
    cfg_path.write_text(json.dumps(doc, indent=2))
    return subprocess.call([exe, "--config", str(cfg_path)])


def serve(certs_dir: Path, listen: list[str], zenohd: bool = False) -> int:
    if zenohd:
        return run_zenohd(certs_dir, listen)
    router = FleetRouter(certs_dir, listen)
    stop = threading.Event()
    reload = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGHUP, lambda *_: reload.set())
    print(f"exoctl router: listening on {', '.join(listen)} (mTLS, the ACL of {certs_dir}/roles.toml)", flush=True)
    retry_at_s: float | None = None  # set while closed with a port that would not reopen: the next try
    try:
        while not stop.wait(0.2):
            if not (reload.is_set() or (retry_at_s is not None and time.monotonic() >= retry_at_s)):
                continue
            reload.clear()
            try:
                router.open()
            except ExoError as exc:
                if router.session is not None:  # the new files did not parse: nothing was closed
                    log.error("%s; the previous ACL stays", exc)
                    continue
                if retry_at_s is None:
                    log.error("%s; retrying each second", exc)
                retry_at_s = time.monotonic() + 1.0
                continue
            retry_at_s = None
            log.warning("router: roles.toml and revoked.toml re-read; clients reconnect")
    finally:
        router.close()
    return 0


if __name__ == "__main__":
    sys.exit(serve(Path(sys.argv[1]), sys.argv[2:]))
