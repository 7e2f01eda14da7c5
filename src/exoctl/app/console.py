"""`exoctl console`: the therapist's screen, a web page served on loopback.

The server is a Zenoh client of the daemon like any other (`--connect`, `--cert`): it
never touches the loop. Zenoh's threads only append to bounded deques (telemetry is
decoded one sample in `every`, ~60 Hz for the page); an asyncio task pushes what came
in to every open page over a WebSocket at `push_hz`, and the page's commands go to the
daemon from a small thread pool (an e-stop has a thread of its own, never queued
behind a slow request).

It binds 127.0.0.1 only. To use the console from another machine, run it there, with
`--connect tls/HOST:PORT --cert DIR/NAME` (remote operation): the page itself is never
served beyond loopback, so no browser elsewhere reaches a daemon without a certificate.

Loopback is not trust: any page in the therapist's browser can reach it. So the server
answers only a Host header that names it (no DNS rebinding), serves its page and socket
only with the per-launch token of the URL it prints (as Jupyter does), upgrades a
WebSocket only from its own Origin, forbids framing, forwards only the live keys it
shows, and bounds what one socket may have in flight; Stop and E-stop have threads of
their own and never wait behind other requests.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import hmac
import json
import logging
import math
import secrets
import threading
import time
from collections.abc import Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from exoctl.app.operator import who
from exoctl.core.errors import EXIT_USAGE, ExoError
from exoctl.core.feeds import FLEET_REGISTRY, identity_key, key
from exoctl.core.untrusted import ROBOT_NAME, BadInput, parse_object, patient_id
from exoctl.remote.zenoh_link import Client, command_payload

log = logging.getLogger("exoctl.console")
STATIC = Path(str(resources.files("exoctl.app") / "console_static"))
HISTORY_S = 10.0
UNREACHABLE_S = 1.5  # no status for this long: the daemon is said to be unreachable
LIVE_KEYS = ("admittance.kd", "admittance.bd", "admittance.md", "gait.speed", "gait.speed_kmh", "gait.amplitude")
WALKING = ("active", "passive")
MAX_MESSAGE_BYTES = 16384  # a page's request is a few hundred bytes: larger ones are refused, answered
MAX_FRAME_BYTES = 262144  # larger still: the socket is closed (aiohttp)
MAX_IN_FLIGHT = 4  # requests of one socket waiting for the daemon (Stop and E-stop apart), then "busy"
MAX_TILES = 64  # robots on the fleet overview
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


def _num(v: Any) -> float | None:
    return v if isinstance(v, (int, float)) and math.isfinite(v) else None


class Feed:
    """What the daemon publishes, kept for the page: fed by Zenoh threads, read by asyncio."""

    def __init__(self, every: int) -> None:
        self.every = max(1, every)
        self.seen = 0
        self.points: collections.deque[list[Any]] = collections.deque(maxlen=4000)  # for the page, decimated
        self.fresh: collections.deque[list[Any]] = collections.deque(maxlen=4000)  # not yet pushed
        self.status: dict[str, Any] | None = None
        self.status_mono = 0.0
        self.events: collections.deque[dict[str, Any]] = collections.deque(maxlen=200)
        self.new_events: collections.deque[dict[str, Any]] = collections.deque(maxlen=200)
        self.clock: tuple[int, float] | None = None  # (stamp_ns, t_s) of the latest sample: truth's time base
        self.truth: collections.deque[list[Any]] = collections.deque(maxlen=2000)
        self.joints: list[str] = ["hip", "knee"]  # the robot's, from its signed status (samples are not signed)
        self.walked_s = 0.0
        self._last_t: float | None = None

    def on_telemetry(self, _key: str, payload: bytes) -> None:
        self.seen += 1
        if self.seen % self.every:
            return  # the page draws ~60 points a second; the other samples are not even decoded
        m = json.loads(payload)
        t = m["t_s"]
        if self._last_t is not None and m["mode"] in WALKING and 0 < t - self._last_t < 1.0:
            self.walked_s += t - self._last_t
        self._last_t = t
        self.clock = (m["stamp_ns"], t)
        tau = m["tau_ext_hat_nm"] if m.get("estimate_valid", True) else [None] * len(m["tau_ext_hat_nm"])
        p = [round(t, 4), *m["q_d_rad"], *m["q_r_rad"], *m["q_rad"], *map(_num, tau), m["mode"]]
        self.points.append(p)
        self.fresh.append(p)

    def on_truth(self, _key: str, payload: bytes) -> None:
        if self.clock is None:
            return
        m = json.loads(payload)
        stamp = m.get("stamp_ns")
        if stamp is None:
            return
        tau = m.get("tau_ext_nm")
        if not isinstance(stamp, int) or not isinstance(tau, list) or len(tau) != len(self.joints):
            return  # the emulator's truth is not signed: a sample the page cannot draw is not kept
        ref_ns, ref_t = self.clock
        self.truth.append([round(ref_t + (stamp - ref_ns) * 1e-9, 4), *map(_num, tau)])

    def on_status(self, _key: str, payload: bytes) -> None:
        st = json.loads(payload)
        if self.status and st.get("stamp_ns", 0) < self.status.get("stamp_ns", 0):
            return  # older than what is shown: a replay (or a late sample) never turns the mode back
        self.status = st
        self.status_mono = time.monotonic()
        joints = st.get("joints")  # the page's plots: a list the daemon signed, of a size a page draws
        if (
            isinstance(joints, list)
            and 0 < len(joints) <= 16
            and all(isinstance(j, str) and len(j) <= 64 for j in joints)
        ):
            self.joints = joints

    def on_event(self, _key: str, payload: bytes) -> None:
        m = json.loads(payload)
        if "message" not in m:
            return
        e = {
            "stamp_ns": m.get("timestamp", {}).get("sec", 0) * 10**9 + m.get("timestamp", {}).get("nsec", 0),
            "level": m.get("level"),
            "message": m["message"],
        }
        self.events.append(e)
        self.new_events.append(e)

    @property
    def reachable(self) -> bool:
        return self.status is not None and time.monotonic() - self.status_mono < UNREACHABLE_S


class Console:
    """The web server, its Zenoh client and the open pages."""

    def __init__(
        self,
        client: Client,
        who: str,
        push_hz: float = 30.0,
        every: int = 16,
        token: str | None = None,
        fleet: bool = False,
    ) -> None:
        """fleet: the client is at a clinic's router: the page opens on a tile per robot."""
        self.client = client
        self.who = who
        self.push_hz = push_hz
        self.token = token or secrets.token_urlsafe(24)
        self.port = 0  # the bound port, once serving: the only Host and Origin it answers
        self.every = every
        self.fleet = fleet
        self.feeds: dict[str, Feed] = {}  # per robot: the console's own, and in a fleet every one alive
        self.tiles: list[dict[str, Any]] = []  # the fleet overview: a tile per robot the router knows
        self._tiles_json = ""
        self.pages: dict[web.WebSocketResponse, str] = {}  # each open page and the robot it shows
        self.pool = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix="console-req")
        self.estop_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="console-estop")
        self.stop_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="console-stop")
        self.refused = 0  # HTTP requests and sockets turned away (Host, token, Origin)
        self.cut: dict[str, int] = {}  # connections closed by bound_connections, by why
        self.subs: dict[str, list[Any]] = {}
        self._watch_lock = threading.Lock()
        self._watch(client.robot)
        self._stop = threading.Event()
        self._poller = threading.Thread(target=self._poll_status, name="console-status", daemon=True)
        self._poller.start()
        if fleet:
            threading.Thread(target=self._poll_fleet, name="console-fleet", daemon=True).start()
        self.pushes = 0

    @property
    def feed(self) -> Feed:
        """The console's own robot's feed."""
        return self.feeds[self.client.robot]

    def key(self, robot: str, what: str) -> str:
        """A robot's query key (status, params, cmd): a certificate asks in its identity space."""
        if robot == self.client.robot:
            head, _, tail = what.partition("/")  # cmd/start: the client's cmd key, then /start
            return self.client.k[head] + (f"/{tail}" if tail else "")
        if self.client.identity is not None:
            return identity_key(robot, self.client.identity, what)
        return key(robot, what)

    def _watch(self, robot: str) -> Feed:
        """The robot's feed, subscribed on first use (its telemetry, status and events)."""
        with self._watch_lock:
            f = self.feeds.get(robot)
            if f is not None:
                return f
            f = Feed(self.every)
            c = self.client
            subs = [
                c.subscribe(key(robot, "telemetry"), f.on_telemetry, from_daemon=True),
                c.subscribe(key(robot, "status"), f.on_status, from_daemon=True),  # the mode shown is the daemon's
                c.subscribe(key(robot, "events"), f.on_event, from_daemon=True),
            ]
            if c.identity is None:  # a remote certificate may subscribe to the feeds only
                subs.append(c.subscribe(key(robot, "truth"), f.on_truth))
            self.subs[robot] = subs
            self.feeds[robot] = f
            return f

    def _poll_fleet(self) -> None:
        """The router's register, once a second: a tile per robot, and every live robot watched."""
        while not self._stop.wait(1.0):
            reg = self.client.query(FLEET_REGISTRY, timeout_s=1.0)
            if reg is None or not isinstance(reg.get("robots"), list):
                continue
            tiles = []
            for r in reg["robots"]:
                name = r.get("name")
                if not isinstance(name, str) or not ROBOT_NAME.fullmatch(name):
                    continue
                if r.get("alive"):
                    self._watch(name)
                tiles.append({"robot": name, "alive": bool(r.get("alive"))})
            self.tiles = tiles[:MAX_TILES]

    def fleet_view(self) -> list[dict[str, Any]]:
        """The tiles with each robot's mode and fault as its own signed status says."""
        out = []
        for t in self.tiles:
            f = self.feeds.get(t["robot"])
            st = f.status if f is not None and f.reachable else None
            out.append(
                t
                | {
                    "mode": st.get("mode") if st else None,
                    "fault": (st.get("fault") or {}).get("cause") if st else None,
                }
            )
        return out

    def _poll_status(self) -> None:
        """Ask for the status when none is published (a daemon just back, or one whose
        publisher we missed): the page learns at once that it is live again."""
        while not self._stop.wait(0.5):
            for robot, f in list(self.feeds.items()):
                if time.monotonic() - f.status_mono > 0.6:
                    st = self.client.query(self.key(robot, "status"), timeout_s=0.5)
                    if st and "mode" in st:
                        f.status = st
                        f.status_mono = time.monotonic()

    # -- HTTP -------------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard], client_max_size=MAX_MESSAGE_BYTES)
        app.router.add_get("/", self.index)
        app.router.add_get("/ws", self.websocket)
        app.router.add_static("/static/", STATIC)
        app.on_startup.append(self._start_pushing)
        app.on_shutdown.append(self._close_pages)
        return app

    def hosts(self) -> set[str]:
        """The Host values that name this server (anything else is another site's name for it)."""
        return {f"127.0.0.1:{self.port}", f"localhost:{self.port}", f"[::1]:{self.port}"}

    def _token_ok(self, request: web.Request) -> bool:
        return hmac.compare_digest(request.query.get("token", "").encode(), self.token.encode())

    @web.middleware
    async def _guard(
        self, request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        if request.headers.get("Host", "") not in self.hosts():
            return self._refuse(421, "this console answers only to its own address (127.0.0.1:PORT)")
        if request.method not in ("GET", "HEAD"):
            return self._refuse(405, "the console takes no requests but its page and its socket")
        if request.path == "/ws":
            origin = request.headers.get("Origin", "")
            if origin not in {f"http://{h}" for h in self.hosts()}:
                return self._refuse(403, "the console's socket opens from its own page only")
        if request.path in ("/", "/ws") and not self._token_ok(request):
            return self._refuse(403, "open the URL that `exoctl console` printed: it carries the token")
        response = await handler(request)
        if not response.prepared:  # a WebSocket's upgrade is already sent
            response.headers.update(SECURITY_HEADERS)
        return response

    def _refuse(self, status: int, why: str) -> web.Response:
        self.refused += 1
        return web.Response(status=status, text=why + "\n", headers=SECURITY_HEADERS)

    async def index(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "console.html")

    async def _start_pushing(self, app: web.Application) -> None:
        app["pusher"] = asyncio.create_task(self._push_loop())

    async def _close_pages(self, app: web.Application) -> None:
        app["pusher"].cancel()
        for ws in list(self.pages):
            await ws.close()

    def hello(self, robot: str | None = None) -> dict[str, Any]:
        robot = robot or self.client.robot
        f = self._watch(robot)
        # copies first (one C call each): Zenoh's threads append while this runs, and a
        # deque iterated in Python as another thread appends raises (a flood did)
        points, truth, events = list(f.points), list(f.truth), list(f.events)
        t_end = points[-1][0] if points else 0.0
        return {
            "type": "hello",
            "robot": robot,
            "fleet": self.fleet_view() if self.fleet else None,
            "who": self.who,
            "history_s": HISTORY_S,
            "joints": f.joints,
            "points": [p for p in points if p[0] >= t_end - HISTORY_S],
            "truth": [p for p in truth if p[0] >= t_end - HISTORY_S],
            "events": events[-50:],
            "status": f.status,
            "reachable": f.reachable,
            "walked_s": f.walked_s,
        }

    async def _push_loop(self) -> None:
        period = 1.0 / self.push_hz
        last_status: dict[str, dict[str, Any] | None] = {}
        was_reachable: dict[str, bool] = {}
        while True:
            await asyncio.sleep(period)
            tiles = json.dumps(self.fleet_view()) if self.fleet else ""
            tiles_changed = tiles != self._tiles_json
            self._tiles_json = tiles
            for robot, f in list(self.feeds.items()):
                pages = [ws for ws, r in list(self.pages.items()) if r == robot]
                msg: dict[str, Any] = {"type": "update", "reachable": f.reachable, "walked_s": round(f.walked_s, 1)}
                pts = [f.fresh.popleft() for _ in range(len(f.fresh))]
                if pts:
                    msg["points"] = pts
                tr = [f.truth[i] for i in range(max(0, len(f.truth) - 8), len(f.truth))] if f.truth else []
                if tr:
                    msg["truth"] = tr
                if f.status is not last_status.get(robot):
                    msg["status"] = last_status[robot] = f.status
                ev = [f.new_events.popleft() for _ in range(len(f.new_events))]
                if ev:
                    msg["events"] = ev
                if tiles_changed:
                    msg["fleet"] = json.loads(tiles)
                news = any(k in msg for k in ("points", "truth", "status", "events", "fleet"))
                if not pages or (not news and was_reachable.get(robot) == f.reachable):
                    continue  # nobody to tell, or nothing new to say
                was_reachable[robot] = f.reachable
                data = json.dumps(msg)
                for ws in pages:
                    if ws.closed:
                        self.pages.pop(ws, None)
                        continue
                    try:
                        await ws.send_str(data)
                    except (ConnectionError, RuntimeError):
                        self.pages.pop(ws, None)
                self.pushes += 1

    async def websocket(self, request: web.Request) -> web.StreamResponse:
        robot = request.query.get("robot") or self.client.robot
        if robot != self.client.robot and not (self.fleet and robot in {t["robot"] for t in self.tiles}):
            return self._refuse(404, "no such robot here (the console shows its own, or the fleet's)")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_FRAME_BYTES)
        await ws.prepare(request)
        await ws.send_str(json.dumps(self.hello(robot)))
        self.pages[ws] = robot
        in_flight = [0]  # this socket's requests waiting for the daemon (Stop and E-stop apart)
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    req = parse_object(msg.data, MAX_MESSAGE_BYTES)
                except BadInput as exc:
                    await self._send(ws, {"type": "reply", "ok": False, "error": str(exc)})
                    continue
                urgent = req.get("type") == "cmd" and req.get("cmd") in ("estop", "stop")
                if not urgent and in_flight[0] >= MAX_IN_FLIGHT:
                    await self._send(ws, self._out(req, {"ok": False, "error": "busy: wait for the earlier answers"}))
                    continue
                if not urgent:
                    in_flight[0] += 1
                asyncio.create_task(self._answer(ws, req, robot, in_flight if not urgent else None))
        finally:
            self.pages.pop(ws, None)
        return ws

    @staticmethod
    async def _send(ws: web.WebSocketResponse, obj: dict[str, Any]) -> None:
        if not ws.closed:
            try:
                await ws.send_str(json.dumps(obj))
            except (ConnectionError, RuntimeError):
                pass

    @staticmethod
    def _out(req: dict[str, Any], r: dict[str, Any]) -> dict[str, Any]:
        rid = req.get("id")
        rid = rid if isinstance(rid, int) and not isinstance(rid, bool) else None
        return {"type": "reply", "id": rid, **{k: r.get(k) for k in ("ok", "error", "mode", "changed")}}

    def _ask(self, robot: str, what: str, body: dict[str, Any]) -> dict[str, Any] | None:
        cmd = what.removeprefix("cmd/")
        payload = command_payload(cmd, body) if cmd != what else json.dumps(body).encode()
        return self.client.query(self.key(robot, what), payload)

    def _request(
        self, req: dict[str, Any], robot: str | None = None
    ) -> tuple[concurrent.futures.Executor, Callable[[], Any]] | str:
        """The pool and the call for a page's request (to the robot it shows; an e-stop on a
        fleet's tile, to that tile's robot), or why it is refused."""
        robot = robot or self.client.robot
        kind, cmd = req.get("type"), req.get("cmd")
        body: dict[str, Any] = {"by": self.who}
        if kind == "cmd" and cmd == "estop":
            target = req.get("robot", robot)
            if target != robot and not (self.fleet and target in {t["robot"] for t in self.tiles}):
                return "e-stop: no such robot in the fleet"
            return self.estop_pool, lambda: self._ask(str(target), "cmd/estop", body)
        if kind == "cmd" and cmd == "stop":
            return self.stop_pool, lambda: self._ask(robot, "cmd/stop", body)
        if kind == "cmd" and cmd in ("start", "reset"):
            if cmd == "start" and req.get("mode") in WALKING:
                body["mode"] = req["mode"]
            if cmd == "start" and req.get("patient") is not None:
                try:
                    body["patient"] = patient_id(req["patient"])
                except BadInput as exc:
                    return str(exc)
            return self.pool, lambda: self._ask(robot, f"cmd/{cmd}", body)
        if kind == "set" and isinstance(req.get("changes"), dict) and req["changes"]:
            changes = req["changes"]
            other = [str(k)[:40] for k in changes if k not in LIVE_KEYS]
            if other:
                return f"{other[0]}: not a parameter of the console (it sets {', '.join(LIVE_KEYS)})"
            return self.pool, lambda: self._ask(robot, "params", {"set": changes, "by": self.who})
        return "unknown request"

    async def _answer(
        self, ws: web.WebSocketResponse, req: dict[str, Any], robot: str, in_flight: list[int] | None
    ) -> None:
        try:
            what = self._request(req, robot)
            if isinstance(what, str):
                r: dict[str, Any] | None = {"ok": False, "error": what}
            else:
                pool, call = what
                r = await asyncio.get_running_loop().run_in_executor(pool, call)
            if r is None:
                r = {"ok": False, "error": "the daemon did not answer (unreachable?)"}
            await self._send(ws, self._out(req, r))
        except Exception as exc:  # a page's request never ends the server's socket handler
            log.error("console request failed: %s: %s", type(exc).__name__, exc)
            await self._send(ws, self._out(req, {"ok": False, "error": "the request could not be handled"}))
        finally:
            if in_flight is not None:
                in_flight[0] -= 1

    def close(self) -> None:
        self._stop.set()
        for sub in (x for subs in self.subs.values() for x in subs):
            try:
                sub.undeclare()
            except Exception:
                pass
        for pool in (self.pool, self.estop_pool, self.stop_pool):
            pool.shutdown(wait=False, cancel_futures=True)


MAX_CONNECTIONS = 64  # open at once (pages, their sockets, fetches); one more is closed at once
HEADER_TIMEOUT_S = 10.0  # a connection that has sent no whole request by then is closed
KEEPALIVE_S = 15.0  # an idle kept-alive connection


def bound_connections(server: web.Server) -> dict[str, int]:
    """Close what aiohttp would keep: a connection over MAX_CONNECTIONS, and one that sent no
    complete request within HEADER_TIMEOUT_S (a half-open or trickling client holds a slot
    for ever otherwise). Returns the counts (`over_cap`, `no_request`), kept up to date."""
    counts = {"over_cap": 0, "no_request": 0}
    register = server.connection_made
    loop = asyncio.get_running_loop()

    def check(handler: Any, transport: asyncio.Transport) -> None:
        # aiohttp counts each request it has parsed on the connection (a websocket's too)
        if not transport.is_closing() and getattr(handler, "_request_count", 0) == 0:
            counts["no_request"] += 1
            transport.close()

    def connection_made(handler: Any, transport: asyncio.Transport) -> None:
        register(handler, transport)
        if len(server.connections) > MAX_CONNECTIONS:
            counts["over_cap"] += 1
            transport.close()
            return
        loop.call_later(HEADER_TIMEOUT_S, check, handler, transport)

    server.connection_made = connection_made  # type: ignore[method-assign]
    return counts


def serve(
    client: Client, host: str, port: int, push_hz: float = 30.0, every: int = 16, token: str | None = None
) -> int:
    """Serve the console until SIGINT / SIGTERM."""
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise ExoError(
            f"--host {host}: the console serves loopback only; run it on the machine with the browser, "
            "with --connect tls/HOST:PORT --cert DIR/NAME",
            EXIT_USAGE,
        )
    at_router = client.identity is not None and isinstance(client.query(FLEET_REGISTRY, timeout_s=2.0), dict)
    console = Console(
        client,
        client.identity and f"{client.identity} (certificate)" or who("console"),
        push_hz,
        every,
        token,
        fleet=at_router,
    )

    async def main() -> None:
        runner = web.AppRunner(console.app(), handle_signals=True, keepalive_timeout=KEEPALIVE_S)
        await runner.setup()
        assert runner.server is not None
        console.cut = bound_connections(runner.server)
        site = web.TCPSite(runner, host, port)
        await site.start()
        console.port = bound = runner.addresses[0][1] if runner.addresses else port
        shown = "127.0.0.1" if host in ("127.0.0.1", "localhost") else "[::1]"
        print(
            f"exoctl console: http://{shown}:{bound}/?token={console.token} "
            f"(robot {client.robot}; open this URL: the token is this launch's; Ctrl-C to stop)",
            flush=True,
        )
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await stop.wait()
        await runner.cleanup()

    try:
        asyncio.run(main())
    except OSError as exc:
        raise ExoError(f"cannot serve on {host}:{port}: {exc.strerror or exc}", EXIT_USAGE) from None
    finally:
        console.close()
    return 0
