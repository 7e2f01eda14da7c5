"""The interface process's parameter thread: live sets and SIGHUP reloads, one at a time,
each checked against what the previous one left and applied by the loop all or nothing."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import fields, replace
from typing import Any, Protocol

from exoctl.config.params import LIVE_GAIT_FIELDS, LiveParams, ParamError, apply_changes
from exoctl.config.settings import ExoConfig, load_config
from exoctl.core.spec import ConfigError
from exoctl.engine.preflight import torque_refusal

log = logging.getLogger("exoctld")
Reply = Callable[[dict[str, Any]], None]
# The daemon's config sections a SIGHUP cannot apply: every one not marked live or unread
# (settings.py), so a new section is never missed. remote's and fleet's roles.toml and
# revoked.toml are re-read on SIGHUP; their endpoints and ACL are not.
RESTART_NEEDED = tuple(f.name for f in fields(ExoConfig) if f.metadata["spec"].on_reload == "restart")


class SetterHost(Protocol):
    """What the setter needs of the interface process."""

    params: LiveParams
    counters: Any

    def forward(self, kind: str, payload: Any, by: str, on_answer: Reply) -> str | None: ...

    def event(self, level: str, message: str, stamp_ns: int | None = None) -> None: ...

    def record_params(self, record: dict[str, Any]) -> None: ...

    def reload_roles(self) -> None: ...


class ParamSetter:
    """Live parameter sets and reloads, queued (bounded) and applied one at a time on a
    thread of their own: none is lost between two, and no input ends the thread."""

    def __init__(self, cfg: ExoConfig, host: SetterHost) -> None:
        self.cfg = cfg
        self.host = host
        self.envelope = cfg.safety  # the config file's limits: a set may tighten them, loosen back to them
        self._q: queue.Queue[tuple[str, Any, Any, str]] = queue.Queue(maxsize=cfg.interface.max_pending)
        self._thread = threading.Thread(target=self._work, name="params", daemon=True)
        self._thread.start()

    def submit(self, changes: Any, by: str, reply: Reply) -> str | None:
        try:
            self._q.put_nowait(("set", changes, reply, by))
        except queue.Full:
            return "busy: parameter changes are queued; retry in a moment"
        return None

    def reload(self, by: str) -> None:
        try:
            self._q.put_nowait(("reload", None, None, by))
        except queue.Full:
            self.host.event("warning", "reload refused: parameter changes are queued; send SIGHUP again")

    def _work(self) -> None:
        host = self.host
        while True:
            kind, changes, reply, by = self._q.get()
            try:
                if kind == "reload":
                    self._reload(by)
                    continue
                try:
                    new = apply_changes(host.params, changes, self.envelope)
                except ParamError as exc:
                    host.counters.iface_refused += 1
                    reply({"ok": False, "error": str(exc)})
                    continue
                refusal = self._budget(new)
                if refusal:
                    host.counters.iface_refused += 1
                    reply({"ok": False, "error": refusal})
                    continue
                self._apply(new, by, reply)
            except Exception as exc:  # this thread serves every later set and reload: it must not die
                log.error("parameter %s by %s failed: %s: %s", kind, by, type(exc).__name__, exc)
                host.counters.iface_refused += 1
                if reply is not None:
                    reply({"ok": False, "error": "refused, nothing changed: the request could not be handled"})

    def _budget(self, new: LiveParams) -> str | None:
        """A faster or wider walk the motors cannot carry (engine/preflight.py), refused here,
        in the interface's parameter thread: the loop never computes it."""
        if new.gait == self.host.params.gait and new.safety.torque_max_nm == self.host.params.safety.torque_max_nm:
            return None
        return torque_refusal(replace(self.cfg, safety=new.safety), new.gait)

    def _apply(self, new: LiveParams, by: str, reply: Reply | None) -> None:
        """Hand the loop the new parameters and wait for its answer (this thread only)."""
        done = threading.Event()
        result: dict[str, Any] = {}
        host = self.host

        def on_answer(body: dict[str, Any]) -> None:
            result.update(body)
            if body.get("ok"):
                host.params = new
                host.record_params(
                    {
                        "v": 1,
                        "stamp_ns": time.time_ns(),
                        "by": by,
                        "changed": body.get("changed", {}),
                        "params": body.get("params", new.as_dict()),
                    }
                )
            done.set()

        busy = host.forward("set", new, by, on_answer)
        if busy:
            if reply:
                reply({"ok": False, "busy": True, "error": busy})
            return
        done.wait(self.cfg.interface.answer_timeout_s + 1.0)
        if reply:
            reply(result if result else {"ok": False, "error": "the control loop did not answer"})

    def _reload(self, by: str) -> None:
        host = self.host
        try:
            fresh = load_config(list(self.cfg.paths) or self.cfg.path)
        except ConfigError as exc:
            host.event("error", f"reload refused, parameters unchanged: {exc}")
            return
        needs = [name for name in RESTART_NEEDED if getattr(fresh, name) != getattr(self.cfg, name)]
        needs += [  # of [gait], a reload applies the speeds and the amplitude; the rest shapes the walk
            f"gait.{f.name}"
            for f in fields(fresh.gait)
            if f.name not in LIVE_GAIT_FIELDS and getattr(fresh.gait, f.name) != getattr(self.cfg.gait, f.name)
        ]
        if needs:
            host.event("warning", f"reload: {', '.join(needs)} changed; those need a restart")
        refusal = torque_refusal(fresh)  # a file asking for a walk its motors cannot carry
        if refusal:
            host.event("error", f"reload refused, parameters unchanged: {refusal}")
            return
        self.envelope = fresh.safety
        host.reload_roles()
        live = LiveParams.from_config(fresh, mode=host.params.mode)

        def done(body: dict[str, Any]) -> None:
            if body.get("ok"):
                host.event(
                    "info", f"parameters reloaded from {self.cfg.path} ({by}): {body.get('changed') or 'no change'}"
                )

        self._apply(live, f"{by} (reload)", done)
