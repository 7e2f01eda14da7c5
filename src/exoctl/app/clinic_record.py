"""The clinic's record: `exoctl record --keys 'exo/**' --out DIR` on the server writes one MCAP
per robot and session (DIR/<robot>/<robot>-<UTC start>.mcap), as robots come and go.

A robot's session here is its presence: its file opens at its first sample and is finished
(summary written: complete) when the robot leaves (its liveliness token gone at the router,
or nothing from it for GONE_S), and rotated by size or age as the daemon's records are
([telemetry] rotate_mib / rotate_s). Through the clinic's router (a --cert), the robots come
from the router's register and each one's feeds are subscribed by their keys (the ACL takes
no wildcard there); on the robot's loopback, one subscription to the key expression.
"""

from __future__ import annotations

import json
import queue
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exoctl.core.errors import EXIT_OK, EXIT_UNREACHABLE, ExoError
from exoctl.core.feeds import FLEET_REGISTRY, remote_keys, split
from exoctl.core.untrusted import ROBOT_NAME
from exoctl.record.mcaplog import ChannelSpec, McapFile
from exoctl.record.schemas import for_sample
from exoctl.record.strict_json import loads
from exoctl.remote.zenoh_link import Client

GONE_S = 10.0  # nothing from a robot this long (and no token): its session's file is finished
REGISTER_EVERY_S = 1.0


@dataclass
class RobotFile:
    """One robot's file under way."""

    robot: str
    path: Path
    writer: McapFile
    last_sample_mono: float
    messages: int = 0


class ClinicRecorder:
    def __init__(self, client: Client, out: Path, key_expr: str, rotate_mib: float, rotate_s: float) -> None:
        self.client = client
        self.out = out
        self.key_expr = key_expr
        self.rotate_bytes = int(rotate_mib * 1024 * 1024)
        self.rotate_s = rotate_s
        self.items: queue.Queue[tuple[str, int, bytes]] = queue.Queue(maxsize=200_000)
        self.dropped = 0
        self.refused = 0  # samples under a key that names no robot of ours
        self.files: dict[str, RobotFile] = {}
        self.finished: list[dict[str, Any]] = []
        self.via_router = client.identity is not None
        self._global_subs: list[Any] = []
        self.subs: dict[str, list[Any]] = {}  # through the router: each robot's feeds, while it is there

    def on_sample(self, key: str, payload: bytes) -> None:
        try:
            self.items.put_nowait((key, time.time_ns(), payload))
        except queue.Full:
            self.dropped += 1

    def start(self) -> None:
        if not self.via_router:
            self._global_subs.append(self.client.subscribe(self.key_expr, self.on_sample, from_daemon=True))

    def _robots_alive(self) -> set[str] | None:
        """The robots alive at the router (None: it did not answer: keep what is open)."""
        reg = self.client.query(FLEET_REGISTRY, timeout_s=2.0)
        if reg is None or not isinstance(reg.get("robots"), list):
            return None
        return {str(r["name"]) for r in reg["robots"] if r.get("alive") and isinstance(r.get("name"), str)}

    def _open(self, robot: str) -> RobotFile:
        folder = self.out / robot
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        path = folder / f"{robot}-{stamp}.mcap"
        k = 1
        while path.exists():
            path = folder / f"{robot}-{stamp}-{k:03d}.mcap"
            k += 1
        writer = McapFile(path, {}, chunk_kib=256, library="exoctl record", metadata={"robot": robot})
        f = self.files[robot] = RobotFile(robot, path, writer, time.monotonic())
        return f

    def _subscribe(self, robot: str) -> None:
        self.subs[robot] = [
            self.client.subscribe(feed, self.on_sample, from_daemon=True) for feed in remote_keys(robot)
        ]

    def _unsubscribe(self, robot: str) -> None:
        for sub in self.subs.pop(robot, []):
            try:
                sub.undeclare()
            except Exception:
                pass

    def _finish(self, robot: str, why: str) -> None:
        f = self.files.pop(robot)
        f.writer.close()
        self.finished.append({"robot": robot, "file": str(f.path), "messages": f.messages, "ended": why})

    def write(self, key: str, t_ns: int, payload: bytes) -> None:
        where = split(key)
        if where is None or where[0] in ("*", "**") or key.startswith(FLEET_REGISTRY):
            return
        robot = where[0]
        if not ROBOT_NAME.fullmatch(robot) or (self.via_router and robot not in self.subs):
            self.refused += 1  # a file's name never comes from a key unchecked (exo/../telemetry)
            return
        f = self.files.get(robot) or self._open(robot)
        w = f.writer
        if w.size_bytes() >= self.rotate_bytes or time.monotonic() - w.opened_monotonic >= self.rotate_s:
            self._finish(robot, "rotated")
            f = self._open(robot)
            w = f.writer
        if key not in w.topics:
            try:
                body = loads(payload)
            except ValueError:
                body = None
            name, schema = for_sample(key, body)
            w.add_channel(ChannelSpec(key, name, schema))
        w.write(key, t_ns, payload)
        f.messages += 1
        f.last_sample_mono = time.monotonic()

    def tick(self, now: float) -> None:
        """Robots that came (through the router) and robots that left."""
        if self.via_router:
            alive = self._robots_alive()
            if alive is not None:
                for robot in sorted(alive - set(self.subs)):
                    self._subscribe(robot)
                for robot in sorted(set(self.subs) - alive):
                    self._unsubscribe(robot)
                    if robot in self.files:
                        self._finish(robot, "left (its liveliness token is gone)")
        for robot, f in list(self.files.items()):
            if now - f.last_sample_mono > GONE_S:
                self._finish(robot, f"silent {GONE_S:.0f} s")
            else:
                f.writer.flush()

    def close(self) -> None:
        for sub in self._global_subs:
            sub.undeclare()
        for robot in list(self.subs):
            self._unsubscribe(robot)
        while True:
            try:
                self.write(*self.items.get_nowait())
            except queue.Empty:
                break
        for robot in list(self.files):
            self._finish(robot, "recorder stopped")


def record_clinic(
    client: Client, out: Path, key_expr: str, duration_s: float | None, as_json: bool, rotate: tuple[float, float]
) -> int:
    rec = ClinicRecorder(client, out, key_expr, *rotate)
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rec.start()
    t0 = next_tick = time.monotonic()
    try:
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            if now >= next_tick:
                next_tick = now + REGISTER_EVERY_S
                rec.tick(now)
            try:
                rec.write(*rec.items.get(timeout=0.1))
            except queue.Empty:
                continue
    finally:
        rec.close()
    from exoctl.app.operator import not_the_daemons

    summary = {
        "folder": str(out),
        "files": rec.finished,
        "dropped": rec.dropped,
        "refused": rec.refused,
        "not_the_daemons": not_the_daemons(rec.client),
    }
    if as_json:
        print(json.dumps(summary, indent=2))
    else:
        for f in rec.finished:
            print(f"{f['robot']}: {f['messages']} messages in {f['file']} ({f['ended']})")
    if not any(f["messages"] for f in rec.finished):
        raise ExoError(f"nothing was published under {key_expr} (are robots up?)", EXIT_UNREACHABLE)
    return EXIT_OK


__all__ = ["ClinicRecorder", "record_clinic"]
