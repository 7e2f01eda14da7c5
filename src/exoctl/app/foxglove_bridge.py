"""`exoctl foxglove`: a session live in Foxglove. A Foxglove WebSocket server (the
foxglove-sdk package) on loopback, fed as a Zenoh client like `exoctl monitor`: it never
touches the loop. Channels: the cycle, joint states and the links' frames (/tf) decimated
to --rate, the status, the events, the robot description (URDF), and the emulator's truth
where one publishes it.

The server is read-only: it advertises no capability (no client publishing, parameters or
services), so a page that reaches the port (any web page can open a WebSocket to
loopback) can watch, never move or stop the exoskeleton.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from typing import Any

from exoctl.core.errors import EXIT_USAGE, ExoError
from exoctl.core.feeds import key, topic
from exoctl.record.records import joint_states, row_joints
from exoctl.record.schemas import for_sample
from exoctl.record.strict_json import dumps, loads
from exoctl.record.urdf import LegDescription, frame_transforms, legs_from_urdf
from exoctl.remote.zenoh_link import Client

log = logging.getLogger("exoctl.foxglove")
LOOPBACK = ("127.0.0.1", "localhost", "::1")
MAX_RATE_HZ = 500.0


class Bridge:
    """Zenoh samples of one robot to Foxglove channels (created as each kind first arrives:
    a schema names the robot's joints)."""

    def __init__(self, client: Client, context: Any, rate_hz: float) -> None:
        if not (0.0 < rate_hz <= MAX_RATE_HZ):
            raise ExoError(f"--rate must be in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz:g}", EXIT_USAGE)
        self.client = client
        self.context = context
        self.rate_hz = rate_hz
        self.channels: dict[str, Any] = {}
        self.description: str | None = None
        self.legs: list[LegDescription] = []
        self.joints: list[str] = []  # the robot's, from its URDF (the daemon's signed answer)
        self.keep_every: int | None = None  # cycles between two samples shown
        self._first: tuple[int, float] | None = None  # (seq, t_s) of the first sample seen
        self.forwarded = 0
        self.bad_samples = 0
        self._lock = threading.Lock()  # Zenoh delivers on its own threads

    def channel(self, feed: str, payload: Any) -> Any:
        """The Foxglove channel of a feed (core/feeds.py), its schema from its first sample."""
        import foxglove

        ch = self.channels.get(feed)
        if ch is None:
            name, schema = for_sample(key(self.client.robot, feed), payload)
            ch = self.channels[feed] = foxglove.Channel(
                topic(feed),
                schema=foxglove.Schema(name=name, encoding="jsonschema", data=dumps(schema)),
                message_encoding="json",
                context=self.context,
            )
        return ch

    def describe(self) -> None:
        """Ask the daemon for the robot's URDF (again on every new subscriber: it is latched)."""
        text = self.client.robot_description()
        if text:
            self.description = text
            self.legs = legs_from_urdf(text)
            self.joints = [j for leg in self.legs for j in (leg.hip, leg.knee)]
        if self.description:
            self.channel("robot_description", None).log(dumps({"data": self.description}))

    def _keep(self, seq: int, t_s: float) -> bool:
        """One sample in every keep_every cycles, at about rate_hz (from two samples' spacing)."""
        if self.keep_every is None:
            if self._first is None:
                self._first = (seq, t_s)
                return False
            seq0, t0 = self._first
            if seq <= seq0 or t_s <= t0:
                self._first = (seq, t_s)
                return False
            period_s = (t_s - t0) / (seq - seq0)
            step = seq - seq0  # the daemon's own decimation (or a lost sample: a multiple of it)
            self.keep_every = step * max(1, round(1.0 / (self.rate_hz * period_s * step)))
            log.info("showing one cycle in %d (%.0f Hz of %.0f Hz)", self.keep_every, self.rate_hz, 1.0 / period_s)
        return seq % self.keep_every == 0

    def on_telemetry(self, _key: str, payload: bytes) -> None:
        try:
            row = loads(payload)
            seq, t_s = int(row["seq"]), float(row["t_s"])
            stamp = int(row["stamp_ns"])
            joints = row_joints(row)
        except (ValueError, KeyError, TypeError):
            self.bad_samples += 1
            return
        if joints != self.joints:  # telemetry is unsigned: only a sample of this robot's joints
            self.bad_samples += 1  # (its schema names them; none before the URDF came)
            return
        with self._lock:
            if not self._keep(seq, t_s):
                return
            self.channel("telemetry", row).log(payload, log_time=stamp)
            js = joint_states(row)
            self.channel("joint_states", js).log(dumps(js), log_time=stamp)
            if self.legs:
                tf = frame_transforms(self.legs, [float(x) for x in row["q_rad"]], stamp)
                self.channel("tf", tf).log(dumps(tf), log_time=stamp)
            self.forwarded += 1

    def on_feed(self, feed: str) -> Any:
        def forward(_key: str, payload: bytes) -> None:
            try:
                body = loads(payload)
            except ValueError:
                self.bad_samples += 1
                return
            with self._lock:
                self.channel(feed, body).log(payload)

        return forward


def serve(client: Client, host: str, port: int, rate_hz: float, duration_s: float | None, say: Any = print) -> int:
    """Run the server until SIGINT / SIGTERM (or duration_s); prints where to point Foxglove."""
    import foxglove
    from foxglove.websocket import ServerListener

    if host not in LOOPBACK:
        raise ExoError(f"--host {host}: loopback only ({', '.join(LOOPBACK)})", EXIT_USAGE)
    if not (0 <= port <= 65535):
        raise ExoError(f"--port must be 0..65535, got {port}", EXIT_USAGE)
    context = foxglove.Context()
    bridge = Bridge(client, context, rate_hz)

    class Listener(ServerListener):
        def on_subscribe(self, _client: Any, channel: Any) -> None:
            if channel.topic == topic("robot_description"):  # latched: the newcomer gets it now
                threading.Thread(target=bridge.describe, daemon=True).start()

    try:
        server = foxglove.start_server(
            name=f"exoctl {client.robot}",
            host=host,
            port=port,
            capabilities=[],  # read-only: no client publishing, parameters or services
            server_listener=Listener(),
            context=context,
        )
    except Exception as exc:
        raise ExoError(f"foxglove: cannot listen on {host}:{port}: {exc}") from None
    robot = client.robot  # the feeds' keys (a remote certificate subscribes to them as they are)
    subs = [
        client.subscribe(key(robot, "telemetry"), bridge.on_telemetry, from_daemon=True),
        client.subscribe(key(robot, "status"), bridge.on_feed("status"), from_daemon=True),
        client.subscribe(key(robot, "events"), bridge.on_feed("events"), from_daemon=True),
        client.subscribe(key(robot, "truth"), bridge.on_feed("truth")),
    ]
    bridge.describe()
    say(
        f"foxglove: ws://{host}:{server.port} — in Foxglove: Open connection → Foxglove WebSocket → that URL "
        f"({client.robot}, {rate_hz:g} Hz; Ctrl-C to leave)"
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    deadline = None if duration_s is None else time.monotonic() + duration_s
    ask_again = time.monotonic() + 2.0
    try:
        while not stop.wait(0.2):
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if bridge.description is None and now >= ask_again:
                bridge.describe()  # a daemon that came up after the bridge
                ask_again = now + 2.0
    finally:
        for sub in subs:
            sub.undeclare()
        server.stop()
    refused = client.bad_samples + client.foreign_samples + client.duplicate_samples
    say(
        f"foxglove: {bridge.forwarded} samples shown, {refused + bridge.bad_samples} dropped "
        f"({refused} not the daemon's or not new, {bridge.bad_samples} malformed)"
    )
    return 0
