"""The operator commands of `exoctl` against a running daemon (over Zenoh).

Each function returns an exit code and prints for a person, or JSON with --json.
Errors are one line on stderr. Exit codes: 0 done, 1 refused, 2 bad input,
3 no daemon answered within the timeout.
"""
from __future__ import annotations

import getpass
import json
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from .params import ParamError, parse_assignments
from .records import SequenceGaps
from .zenoh_link import Client, ZenohError, keys

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3


class OperatorError(Exception):
    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def who() -> str:
    try:
        user = getpass.getuser()
    except Exception:
        user = "unknown"
    return f"{user}@{socket.gethostname()} (exoctl)"


def connect(robot: str, endpoints: list[str], timeout_s: float) -> Client:
    try:
        return Client(robot, endpoints, timeout_s)
    except ZenohError as exc:
        raise OperatorError(str(exc), EXIT_UNREACHABLE) from None


def _unreachable(client: Client) -> OperatorError:
    return OperatorError(f"no daemon answers on exo/{client.robot} within {client.timeout_s:g} s "
                         f"(is exoctld running, with this --robot and --connect?)", EXIT_UNREACHABLE)


def _pair(v: Any, fmt: str = "{:+.3f}") -> str:
    if isinstance(v, (list, tuple)):
        return " ".join(fmt.format(x) if isinstance(x, (int, float)) and x is not None else str(x) for x in v)
    return str(v)


def format_status(st: dict[str, Any]) -> str:
    loop = st.get("loop", {})
    lat, work = loop.get("lateness_us", {}), loop.get("work_us", {})
    lines = [f"exoctld on exo/{st.get('robot')}: mode {st.get('mode')}"
             + (f", FAULT: {st['fault']['cause']}" if st.get("fault") else "")
             + f", up {st.get('uptime_s', 0):.0f} s, bus {st.get('bus', '')}",
             f"  loop: {loop.get('cycles', 0)} cycles at {1e6 / loop.get('period_us', 1000):.0f} Hz, "
             f"overruns {loop.get('overruns', 0)}, skipped {loop.get('skipped', 0)}; lateness p50/p99/max "
             f"{lat.get('p50', 0):.0f}/{lat.get('p99', 0):.0f}/{lat.get('max', 0):.0f} µs; work "
             f"{work.get('p50', 0):.0f}/{work.get('p99', 0):.0f}/{work.get('max', 0):.0f} µs"]
    for joint, m in st.get("motors", {}).items():
        age = m.get("feedback_age_ms")
        lines.append(f"  {joint:5s} motor {m.get('id')} ({m.get('model')}): q {m.get('position_rad', 0):+.3f} rad, "
                     f"q̇ {m.get('velocity_radps', 0):+.2f} rad/s, τ {m.get('torque_nm', 0):+.2f} N·m, "
                     f"{m.get('temperature_c')} °C, error {m.get('error')}, "
                     f"reply {'—' if age is None else f'{age:.1f} ms'} ago")
    for f in st.get("faults", [])[-5:]:
        lines.append(f"  fault at {f.get('t_s', 0):.2f} s: {f.get('cause')}")
    p = st.get("params", {})
    if p:
        lines.append(f"  gait speed {p.get('gait.speed')} amplitude {p.get('gait.amplitude')}, mode {p.get('mode')}, "
                     f"K_d {p.get('admittance.kd')} B_d {p.get('admittance.bd')} M_d {p.get('admittance.md')}")
    return "\n".join(lines)


def status(client: Client, as_json: bool) -> int:
    st = client.status()
    if not st:
        raise _unreachable(client)
    print(json.dumps(st, indent=2) if as_json else format_status(st))
    return EXIT_OK


def get(client: Client, key: str | None, as_json: bool) -> int:
    r = client.params(key)
    if r is None:
        raise _unreachable(client)
    if not r.get("ok"):
        raise OperatorError(r.get("error", "refused"), EXIT_FAILED)
    if as_json:
        print(json.dumps(r["params"], indent=2))
    else:
        for k, v in r["params"].items():
            print(f"{k} = {json.dumps(v)}")
    return EXIT_OK


def set_params(client: Client, items: list[str], as_json: bool) -> int:
    try:
        changes = parse_assignments(items)
    except ParamError as exc:
        raise OperatorError(str(exc), EXIT_USAGE) from None
    r = client.set(changes, who())
    if r is None:
        raise _unreachable(client)
    if not r.get("ok"):
        raise OperatorError(f"refused, nothing changed: {r.get('error')}", EXIT_FAILED)
    if as_json:
        print(json.dumps(r, indent=2))
    else:
        changed = r.get("changed", {})
        print("changed: " + (", ".join(f"{k} = {json.dumps(v)}" for k, v in changed.items()) or "nothing (same values)"))
    return EXIT_OK


def command(client: Client, cmd: str, as_json: bool, mode: str | None = None) -> int:
    body: dict[str, Any] = {"by": who()}
    if mode:
        body["mode"] = mode
    r = client.command(cmd, body)
    if r is None:
        raise _unreachable(client)
    if as_json:
        print(json.dumps(r, indent=2))
    if not r.get("ok"):
        raise OperatorError(f"{cmd} refused: {r.get('error')}", EXIT_FAILED)
    if not as_json:
        print(f"{cmd}: ok, mode {r.get('mode')}" + (f" ({r['note']})" if r.get("note") else ""))
    return EXIT_OK


# -- monitor --------------------------------------------------------------------------------
def monitor(client: Client, duration_s: float | None, rate_hz: float, as_json: bool) -> int:
    """A live view of joints, torques, estimate vs truth and loop timing."""
    latest: dict[str, Any] = {}
    truth: dict[str, Any] = {}
    counts = {"telemetry": 0}
    seq_gaps = SequenceGaps()
    lock = threading.Lock()

    def on_tel(_k: str, payload: bytes) -> None:
        try:
            msg = json.loads(payload)
        except json.JSONDecodeError:
            return
        with lock:
            if isinstance(msg.get("seq"), int):
                seq_gaps.add(msg["seq"])
            counts["telemetry"] += 1
            latest.clear()
            latest.update(msg)

    def on_truth(_k: str, payload: bytes) -> None:
        try:
            msg = json.loads(payload)
        except json.JSONDecodeError:
            return
        with lock:
            truth.clear()
            truth.update(msg)

    k = keys(client.robot)
    subs = [client.subscribe(k["telemetry"], on_tel), client.subscribe(k["truth"], on_truth)]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    tty = sys.stdout.isatty() and not as_json
    t0 = time.monotonic()
    shown = 0
    try:
        while not stop.is_set():
            if duration_s is not None and time.monotonic() - t0 >= duration_s:
                break
            stop.wait(1.0 / rate_hz)
            with lock:
                snap, tr, n, gaps = dict(latest), dict(truth), counts["telemetry"], seq_gaps.gaps
            if not snap:
                if time.monotonic() - t0 > client.timeout_s and shown == 0:
                    raise _unreachable(client)
                continue
            shown += 1
            if as_json:
                print(json.dumps({"telemetry": snap, "truth": tr or None, "received": n, "gaps": gaps}), flush=True)
                continue
            text = _monitor_screen(snap, tr, n, gaps)
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
            else:
                sys.stdout.write(text + "\n\n")
            sys.stdout.flush()
    finally:
        for s in subs:
            s.undeclare()
    return EXIT_OK


def _monitor_screen(m: dict[str, Any], truth: dict[str, Any], received: int, gaps: int) -> str:
    t = m.get("timing", {})
    rows = [f"exo monitor — mode {m.get('mode')}  t {m.get('t_s', 0):8.2f} s  cycle {m.get('seq')}  "
            f"lateness {t.get('lateness_us', 0):6.0f} µs  work {t.get('work_us', 0):5.0f} µs  "
            f"(received {received}, gaps {gaps})",
            f"{'joint':6s}{'q_d':>9s}{'q_r':>9s}{'q':>9s}{'q̇':>8s}{'τ sent':>9s}{'τ̂ ext':>9s}{'τ ext true':>11s}{'k̂':>7s}"]
    for j, name in enumerate(("hip", "knee")):
        true_tau = truth.get("tau_ext_nm", [None, None])[j] if truth else None
        rows.append(f"{name:6s}{m['q_d_rad'][j]:+9.3f}{m['q_r_rad'][j]:+9.3f}{m['q_rad'][j]:+9.3f}"
                    f"{m['dq_radps'][j]:+8.2f}{m['tau_sent_nm'][j]:+9.2f}{m['tau_ext_hat_nm'][j]:+9.2f}"
                    + (f"{true_tau:+11.2f}" if true_tau is not None else f"{'—':>11s}")
                    + f"{m.get('k_hat_nm', [0, 0])[j]:7.2f}")
    rows.append("angles rad, velocities rad/s, torques N·m; Ctrl-C to leave")
    return "\n".join(rows)


# -- record ---------------------------------------------------------------------------------
def record(client: Client, out: Path, key_expr: str, duration_s: float | None, as_json: bool) -> int:
    """Everything published under key_expr (default exo/**) into an MCAP, one channel per key."""
    from .mcaplog import ChannelSpec, McapFile
    from .records import CYCLE_SCHEMA, LOG_SCHEMA, STATUS_SCHEMA

    from firmware_sim.truth import TRUTH_SCHEMA

    def schema_for(key: str) -> tuple[str, dict[str, Any]]:
        if key.endswith("/telemetry"):
            return "exoctl.Cycle", CYCLE_SCHEMA
        if key.endswith("/status"):
            return "exoctl.Status", STATUS_SCHEMA
        if key.endswith("/events"):
            return "foxglove.Log", LOG_SCHEMA
        if key.endswith("/sim/truth"):
            return "exoctl.SimTruth", TRUTH_SCHEMA
        return "json", {"type": "object"}

    import queue as _q

    items: _q.Queue[tuple[str, int, bytes]] = _q.Queue(maxsize=200_000)
    dropped = [0]

    def on_sample(key: str, payload: bytes) -> None:
        try:
            items.put_nowait((key, time.time_ns(), payload))
        except _q.Full:
            dropped[0] += 1

    out.parent.mkdir(parents=True, exist_ok=True)
    # Channels are declared as keys appear: a new MCAP per new key set would be worse,
    # so one file is written with every channel registered on first sight.
    writer = _LazyMcap(out, schema_for)
    sub = client.subscribe(key_expr, on_sample)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    t0 = time.monotonic()
    n = 0
    last_flush = t0
    try:
        while not stop.is_set():
            if duration_s is not None and time.monotonic() - t0 >= duration_s:
                break
            try:
                key, t_ns, payload = items.get(timeout=0.1)
            except _q.Empty:
                continue
            writer.write(key, t_ns, payload)
            n += 1
            if time.monotonic() - last_flush > 0.5:
                writer.flush()
                last_flush = time.monotonic()
    finally:
        sub.undeclare()
        while True:
            try:
                key, t_ns, payload = items.get_nowait()
            except _q.Empty:
                break
            writer.write(key, t_ns, payload)
            n += 1
        writer.close()
    summary = {"file": str(out), "messages": n, "dropped": dropped[0], "channels": sorted(writer.channels)}
    print(json.dumps(summary, indent=2) if as_json else
          f"recorded {n} messages on {len(writer.channels)} channels into {out}" + (f" ({dropped[0]} dropped)" if dropped[0] else ""))
    if n == 0:
        raise OperatorError(f"nothing was published under {key_expr} (is a daemon running?)", EXIT_UNREACHABLE)
    return EXIT_OK


class _LazyMcap:
    """An MCAP writer whose channels are registered as their keys first appear."""

    def __init__(self, path: Path, schema_for: Callable[[str], tuple[str, dict[str, Any]]]) -> None:
        from mcap.writer import CompressionType, Writer

        self._stream = open(path, "wb")
        self._w = Writer(self._stream, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._w.start(profile="exoctl", library="exoctl record")
        self._schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self._schema_for = schema_for
        self._seq: dict[str, int] = {}

    def write(self, key: str, t_ns: int, payload: bytes) -> None:
        ch = self.channels.get(key)
        if ch is None:
            name, schema = self._schema_for(key)
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            ch = self.channels[key] = self._w.register_channel(key, "json", sid)
            self._seq[key] = 0
        self._seq[key] += 1
        self._w.add_message(ch, log_time=t_ns, data=payload, publish_time=t_ns, sequence=self._seq[key])

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._w.finish()
        self._stream.close()


# -- report ---------------------------------------------------------------------------------
def report(path: Path, truth_path: Path | None, out: Path, as_json: bool) -> int:
    """Figures and metrics.json of a recorded session (daemon MCAP or `exoctl record`)."""
    from .plots import estimate_figures, timing_figure, tracking_figures
    from .score import load_session, load_truth, score, truth_at

    if not path.exists():
        raise OperatorError(f"{path}: no such file", EXIT_USAGE)
    try:
        session = load_session([path])
    except ValueError as exc:
        raise OperatorError(str(exc), EXIT_USAGE) from None
    truth = None
    source = truth_path or path
    try:
        truth = load_truth(source)
    except (ValueError, KeyError):
        truth = None
    m = score(session, truth)
    m.update({"source": str(path), "truth": str(source) if truth is not None else None,
              "duration_s": float(session.t_s[-1] - session.t_s[0]) if len(session.t_s) > 1 else 0.0,
              "modes": sorted(set(session.mode)),
              "faults": [e["message"] for e in session.events if "→ fault" in e["message"] or "→ estop" in e["message"]],
              "sequence_gaps": _sequence_gaps(session.seq)})
    out.mkdir(parents=True, exist_ok=True)
    figs = tracking_figures({"exoctld": {"t_s": session.t_s, "q_d": session.q_d, "q_r": session.q_r,
                                         "q": session.q}}, out)
    if truth is not None:
        inside = (session.stamp_ns >= truth.stamp_ns[0]) & (session.stamp_ns <= truth.stamp_ns[-1])
        if inside.any():
            figs += estimate_figures(session.t_s[inside], truth_at(truth, session.stamp_ns[inside]),
                                     session.tau_hat[inside], out)
    period = float(session.t_s[1] - session.t_s[0]) * 1e6 if len(session.t_s) > 1 else 1000.0
    figs.append(timing_figure(session.work_us, session.lateness_us, out, round(period)))
    m["figures"] = [p.name for p in figs]
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    if as_json:
        print(json.dumps(m, indent=2))
    else:
        tr = m["tracking_rmse_rad"]
        est = m.get("estimation_rmse_nm") or [None, None]
        fmt = lambda v: " / ".join("—" if x is None else f"{x:.4f}" for x in v)  # noqa: E731
        print(f"{path}: {m['cycles']} cycles ({m['walking_cycles']} walking), {m['duration_s']:.1f} s, "
              f"modes {', '.join(m['modes'])}")
        print(f"  tracking RMSE (hip / knee) {fmt(tr)} rad; estimation RMSE {fmt(est)} N·m"
              + ("" if truth is not None else " (no ground truth in the file)"))
        print(f"  work p50/p99 {m['work_us']['p50']:.0f}/{m['work_us']['p99']:.0f} µs; faults: "
              + ("; ".join(m["faults"]) or "none"))
        print(f"  metrics.json and {len(figs)} figures in {out}/")
    return EXIT_OK


def _sequence_gaps(seq: Any) -> int:
    counter = SequenceGaps()
    for n in seq:
        counter.add(int(n))
    return counter.gaps
