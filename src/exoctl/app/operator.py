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
from typing import Any

from exoctl.config.params import ParamError, parse_assignments
from exoctl.core.errors import EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE, EXIT_USAGE, ExoError
from exoctl.core.feeds import BY_NAME, FLEET_REGISTRY, base, feed_of_key, identity_key, key, keys
from exoctl.record.records import SequenceGaps, row_joints
from exoctl.remote.zenoh_link import Client, ZenohError


def who(tool: str = "exoctl") -> str:
    """user@host (tool): what a local client says it is (a certificate says it for a remote one)."""
    try:
        user = getpass.getuser()
    except Exception:
        user = "unknown"
    return f"{user}@{socket.gethostname()} ({tool})"


def connect(
    robot: str,
    endpoints: list[str],
    timeout_s: float,
    cert: Path | None = None,
    identity_dir: Path | None = None,
    daemon_user: str | None = None,
) -> Client:
    try:
        return Client(robot, endpoints, timeout_s, cert=cert, identity_dir=identity_dir, daemon_user=daemon_user)
    except ZenohError as exc:
        raise ExoError(str(exc), EXIT_UNREACHABLE) from None


def _refused(r: dict[str, Any], otherwise: str) -> ExoError:
    """A refusal of the daemon's as one line: a role's (`refused: viewer 'bob' may not ...`)
    or the request's own."""
    if r.get("denied"):
        return ExoError(f"refused: {r.get('error')}", EXIT_FAILED)
    return ExoError(otherwise, EXIT_FAILED)


def _unconfirmed(client: Client, what: str, r: dict[str, Any]) -> ExoError:
    """Others answered, the daemon did not: never a success."""
    return ExoError(f"{what}: {r.get('error')}; {base(client.robot)} may NOT have done it", EXIT_UNREACHABLE)


def _unreachable(client: Client) -> ExoError:
    if client.trusted is not None and not client.trusted.present:
        return ExoError(
            f"no daemon: {base(client.robot)}'s key ({client.trusted.problem or 'its key file'}) is not there, "
            "and nothing answered",
            EXIT_UNREACHABLE,
        )
    return ExoError(
        f"no daemon answers on {base(client.robot)} within {client.timeout_s:g} s "
        f"(is exoctld running, with this --robot and --connect?)",
        EXIT_UNREACHABLE,
    )


def _pair(v: Any, fmt: str = "{:+.3f}") -> str:
    if isinstance(v, (list, tuple)):
        return " ".join(fmt.format(x) if isinstance(x, (int, float)) and x is not None else str(x) for x in v)
    return str(v)


def format_status(st: dict[str, Any]) -> str:
    loop = st.get("loop", {})
    lat, work = loop.get("lateness_us", {}), loop.get("work_us", {})
    rt = st.get("realtime", {})
    lines = [
        f"exoctld on {base(str(st.get('robot')))}: mode {st.get('mode')}"
        + (f", FAULT: {st['fault']['cause']}" if st.get("fault") else "")
        + f", up {st.get('uptime_s', 0):.0f} s, bus {st.get('bus', '')}",
        *([f"  {st['note']}"] if st.get("note") and not st.get("fault") else []),
        f"  scheduling: {rt.get('policy', '?')}"
        + (f" priority {rt['priority']}" if rt.get("priority") else "")
        + f", memory {'locked' if rt.get('mlockall') else 'not locked'}, CPUs {rt.get('cpu_affinity', '?')}",
        f"  loop: {loop.get('cycles', 0)} cycles at {1e6 / loop.get('period_us', 1000):.0f} Hz, "
        f"overruns {loop.get('overruns', 0)}, skipped {loop.get('skipped', 0)}; lateness p50/p99/max "
        f"{lat.get('p50', 0):.0f}/{lat.get('p99', 0):.0f}/{lat.get('max', 0):.0f} µs; work "
        f"{work.get('p50', 0):.0f}/{work.get('p99', 0):.0f}/{work.get('max', 0):.0f} µs",
    ]
    legs = st.get("legs") or {}
    if legs:
        lines.append("  legs: " + ", ".join(f"{name} {leg.get('mode')}" for name, leg in legs.items()))
    width = max([5, *(len(j) for j in st.get("motors", {}))])
    for joint, m in st.get("motors", {}).items():
        age = m.get("feedback_age_ms")
        lines.append(
            f"  {joint:{width}s} motor {m.get('id')} ({m.get('model')}): q {(m.get('position_rad') or 0.0):+.3f} rad, "
            f"q̇ {(m.get('velocity_radps') or 0.0):+.2f} rad/s, τ {(m.get('torque_nm') or 0.0):+.2f} N·m, "
            f"{m.get('temperature_c')} °C, error {m.get('error')}, "
            f"reply {'—' if age is None else f'{age:.1f} ms'} ago"
            + ("" if m.get("motor_mode", True) else f"; NOT in motor mode ({m.get('out_of_motor_mode')})")
        )
    for f in st.get("faults", [])[-5:]:
        lines.append(f"  fault at {f.get('t_s', 0):.2f} s: {f.get('cause')}")
    p = st.get("params", {})
    if p:
        lines.append(
            f"  gait speed {p.get('gait.speed')} amplitude {p.get('gait.amplitude')}, mode {p.get('mode')}, "
            f"K_d {p.get('admittance.kd')} B_d {p.get('admittance.bd')} M_d {p.get('admittance.md')}"
        )
    return "\n".join(lines)


def status(client: Client, as_json: bool) -> int:
    st = client.status()
    if not st:
        raise _unreachable(client)
    if st.get("unconfirmed"):
        raise _unconfirmed(client, "status", st)
    if st.get("ok") is False:  # a refusal (a revoked or unknown certificate), never a status
        raise _refused(st, f"status: {st.get('error', 'refused')}")
    print(json.dumps(st, indent=2) if as_json else format_status(st))
    return EXIT_OK


def get(client: Client, key: str | None, as_json: bool) -> int:
    r = client.params(key)
    if r is None:
        raise _unreachable(client)
    if r.get("unconfirmed"):
        raise _unconfirmed(client, "get", r)
    if not r.get("ok"):
        raise _refused(r, r.get("error", "refused"))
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
        raise ExoError(str(exc), EXIT_USAGE) from None
    r = client.set(changes, who())
    if r is None:
        raise _unreachable(client)
    if r.get("unconfirmed"):
        raise _unconfirmed(client, "set", r)
    if not r.get("ok"):
        raise _refused(r, f"refused, nothing changed: {r.get('error')}")
    if as_json:
        print(json.dumps(r, indent=2))
    else:
        changed = r.get("changed", {})
        print(
            "changed: " + (", ".join(f"{k} = {json.dumps(v)}" for k, v in changed.items()) or "nothing (same values)")
        )
    return EXIT_OK


def command(
    client: Client, cmd: str, as_json: bool, mode: str | None = None, release: bool = False, patient: str | None = None
) -> int:
    body: dict[str, Any] = {"by": who()}
    if mode:
        body["mode"] = mode
    if patient:
        body["patient"] = patient
    if release:
        body["release"] = True
    r = client.command(cmd, body)
    if r is None:
        raise _unreachable(client)
    if as_json:
        print(json.dumps(r, indent=2))
    if r.get("unconfirmed"):
        raise _unconfirmed(client, cmd, r)
    if not r.get("ok"):
        raise _refused(r, f"{cmd} refused: {r.get('error')}")
    if r.get("busy"):
        raise ExoError(r.get("error", "busy"), EXIT_FAILED)
    if not as_json:
        print(f"{cmd}: ok, mode {r.get('mode')}" + (f" ({r['note']})" if r.get("note") else ""))
    return EXIT_OK


# -- fleet ----------------------------------------------------------------------------------
def fleet(client: Client, as_json: bool) -> int:
    """Every robot the clinic's router has seen: alive or gone since when, and each live one's
    mode, fault, time walked, temperature and last status, as it answers this certificate."""
    if client.identity is None:
        raise ExoError("exoctl fleet asks the clinic's router: --connect tls/HOST:PORT --cert DIR/NAME", EXIT_USAGE)
    reg = client.query(FLEET_REGISTRY)
    if reg is None or not isinstance(reg.get("robots"), list):
        raise _unreachable(client)
    now = time.time()
    rows = []
    for r in reg["robots"]:
        name = str(r.get("name", ""))
        row: dict[str, Any] = {"robot": name, "alive": bool(r.get("alive"))}
        if not row["alive"]:
            row["gone_s"] = round(now - float(r.get("gone_since", now)), 1)
        else:
            st = client.query(identity_key(name, client.identity, "status"))
            if st is not None and "mode" in st:
                session = st.get("session") or {}
                temps = [m.get("temperature_c") for m in (st.get("motors") or {}).values()]
                row |= {
                    "mode": st.get("mode"),
                    "fault": (st.get("fault") or {}).get("cause"),
                    "walked_s": session.get("walk_time_s"),
                    "temperature_c": max((t for t in temps if isinstance(t, (int, float))), default=None),
                    "seen_s_ago": round(max(0.0, now - st.get("stamp_ns", 0) / 1e9), 1),
                }
            else:
                row["error"] = (st or {}).get("error", "no answer to this certificate")
        rows.append(row)
    if as_json:
        print(json.dumps({"robots": rows}, indent=2))
        return EXIT_OK
    if not rows:
        print("no robot has joined the router")
    for row in rows:
        if not row["alive"]:
            print(f"{row['robot']:12s} GONE {row['gone_s']:.0f} s ago (its liveliness token was dropped)")
        elif "error" in row:
            print(f"{row['robot']:12s} alive  {row['error']}")
        else:
            walked = "—" if row["walked_s"] is None else f"{row['walked_s']:.0f} s walked"
            temp = "—" if row["temperature_c"] is None else f"{row['temperature_c']} °C"
            fault = f"  fault: {row['fault']}" if row["fault"] else ""
            seen = f"seen {row['seen_s_ago']} s ago"
            print(f"{row['robot']:12s} alive  {row['mode']:9s} {walked:>12s}  {temp:>6s}  {seen}{fault}")
    return EXIT_OK


# -- monitor --------------------------------------------------------------------------------
def not_the_daemons(client: Client) -> dict[str, int]:
    """What a subscription took for the daemon's feeds and refused, by why."""
    return {
        "other_source": client.foreign_samples,
        "duplicate_seq": client.duplicate_samples,
        "unsigned_or_stale": client.bad_samples,
    }


def _counts(c: dict[str, int]) -> str:
    return ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c.items() if v)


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
    subs = [
        client.subscribe(k["telemetry"], on_tel, from_daemon=True),
        client.subscribe(k["status"], lambda _k, _p: None, from_daemon=True),  # it vouches for the telemetry
        client.subscribe(k["truth"], on_truth),
    ]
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
            refused = not_the_daemons(client)
            if as_json:
                msg = {"telemetry": snap, "truth": tr or None, "received": n, "gaps": gaps, "not_the_daemons": refused}
                print(json.dumps(msg), flush=True)
                continue
            text = _monitor_screen(snap, tr, n, gaps)
            if sum(refused.values()):
                text += f"\nnot the daemon's, not shown: {_counts(refused)}"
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
    joints = row_joints(m)
    w = max(6, max(len(j) for j in joints) + 1)
    rows = [
        f"exo monitor — mode {m.get('mode')}  t {m.get('t_s', 0):8.2f} s  cycle {m.get('seq')}  "
        f"lateness {t.get('lateness_us', 0):6.0f} µs  work {t.get('work_us', 0):5.0f} µs  "
        f"(received {received}, gaps {gaps})",
        f"{'joint':{w}s}{'q_d':>9s}{'q_r':>9s}{'q':>9s}{'q̇':>8s}{'τ sent':>9s}{'τ̂ ext':>9s}{'τ ext true':>11s}"
        f"{'k̂':>7s}",
    ]
    true_all = (truth or {}).get("tau_ext_nm") or []
    for j, name in enumerate(joints):
        true_tau = true_all[j] if j < len(true_all) and len(true_all) == len(joints) else None
        rows.append(
            f"{name:{w}s}{m['q_d_rad'][j]:+9.3f}{m['q_r_rad'][j]:+9.3f}{m['q_rad'][j]:+9.3f}"
            f"{m['dq_radps'][j]:+8.2f}{m['tau_sent_nm'][j]:+9.2f}{m['tau_ext_hat_nm'][j]:+9.2f}"
            + (f"{true_tau:+11.2f}" if true_tau is not None else f"{'—':>11s}")
            + f"{(m.get('k_hat_nm') or [0.0] * len(joints))[j]:7.2f}"
        )
    rows.append("angles rad, velocities rad/s, torques N·m; Ctrl-C to leave")
    return "\n".join(rows)


# -- record ---------------------------------------------------------------------------------
def record(client: Client, out: Path, key_exprs: list[str], duration_s: float | None, as_json: bool) -> int:
    """Everything published under the key expressions (default: client.feeds()) into an
    MCAP, one channel per key."""
    from exoctl.record.mcaplog import ChannelSpec, McapFile
    from exoctl.record.schemas import for_sample
    from exoctl.record.strict_json import dumps, loads
    from exoctl.record.urdf import frame_transforms, legs_from_urdf

    def channel_for(key: str, payload: bytes) -> ChannelSpec:
        try:
            body = loads(payload)
        except ValueError:
            body = None
        name, schema = for_sample(key, body)
        return ChannelSpec(key, name, schema)

    import queue as _q

    items: _q.Queue[tuple[str, int, bytes]] = _q.Queue(maxsize=200_000)
    dropped = [0]

    def on_sample(key: str, payload: bytes) -> None:
        try:
            items.put_nowait((key, time.time_ns(), payload))
        except _q.Full:
            dropped[0] += 1

    out.parent.mkdir(parents=True, exist_ok=True)
    # The robot's description, for Foxglove's 3D panel: the URDF as a message and an
    # attachment, and the links' frames (/tf) from every joint-states sample.
    description = client.robot_description()
    legs = legs_from_urdf(description) if description else []
    tf_key = key(client.robot, "tf")
    # Channels are declared as keys appear: a new MCAP per new key set would be worse,
    # so one file is written with every channel registered on first sight.
    writer = McapFile(
        out,
        {},
        chunk_kib=256,
        library="exoctl record",
        attachments={"robot.urdf": ("application/xml", description.encode())} if description else None,
    )

    def write(sample_key: str, t_ns: int, payload: bytes) -> None:
        if sample_key not in writer.topics:
            writer.add_channel(channel_for(sample_key, payload))
        writer.write(sample_key, t_ns, payload)
        if legs and feed_of_key(sample_key) is BY_NAME["joint_states"]:
            try:
                js = loads(payload)
                q = [float(j["position"]) for j in js["joints"]]
                stamp = int(js["timestamp"]["sec"]) * 1_000_000_000 + int(js["timestamp"]["nsec"])
            except (ValueError, KeyError, TypeError):
                return
            if len(q) == 2 * len(legs):
                write(tf_key, t_ns, dumps(frame_transforms(legs, q, stamp)))

    if description:
        write(key(client.robot, "robot_description"), time.time_ns(), dumps({"data": description}))

    subs = [client.subscribe(k, on_sample, from_daemon=True) for k in key_exprs]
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
                sample_key, t_ns, payload = items.get(timeout=0.1)
            except _q.Empty:
                continue
            write(sample_key, t_ns, payload)
            n += 1
            if time.monotonic() - last_flush > 0.5:
                writer.flush()
                last_flush = time.monotonic()
    finally:
        for sub in subs:
            sub.undeclare()
        while True:
            try:
                sample_key, t_ns, payload = items.get_nowait()
            except _q.Empty:
                break
            write(sample_key, t_ns, payload)
            n += 1
        writer.close()
    not_theirs = not_the_daemons(client)
    summary = {
        "file": str(out),
        "messages": n,
        "dropped": dropped[0],
        "not_the_daemons": not_theirs,
        "channels": sorted(writer.topics),
    }
    refused = sum(not_theirs.values())
    print(
        json.dumps(summary, indent=2)
        if as_json
        else f"recorded {n} messages on {len(writer.topics)} channels into {out}"
        + (f" ({dropped[0]} dropped)" if dropped[0] else "")
        + (f"; not taken, not the daemon's: {refused} ({_counts(not_theirs)})" if refused else "")
    )
    if n == 0:
        raise ExoError(f"nothing was published under {', '.join(key_exprs)} (is a daemon running?)", EXIT_UNREACHABLE)
    return EXIT_OK


# -- report ---------------------------------------------------------------------------------
def report(path: Path, truth_paths: list[Path], out: Path, as_json: bool) -> int:
    """Figures and metrics.json of a recorded session (daemon MCAP or `exoctl record`); the
    ground truth from each leg's emulator file (or the record's own sim/truth channel)."""
    from exoctl.app.report import session_report, try_truth
    from exoctl.record.score import joined_truth

    for p in [path, *truth_paths]:
        if not p.exists():
            raise ExoError(f"{p}: no such file", EXIT_USAGE)
    truths = [try_truth(p) for p in truth_paths or [path]]
    if truth_paths and None in truths:
        bad = truth_paths[truths.index(None)]
        raise ExoError(f"{bad}: no ground truth in it (an exo-motorsim --truth file?)", EXIT_USAGE)
    truth = joined_truth([t for t in truths if t is not None]) if None not in truths else None
    try:
        _, m = session_report(
            [path],
            truth,
            out,
            extra={
                "source": str(path),
                "truth": [str(p) for p in truth_paths or [path]] if truth is not None else None,
            },
        )
    except ValueError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None
    if as_json:
        print(json.dumps(m, indent=2))
    else:
        tr = m["tracking_rmse_rad"]
        est = m.get("estimation_rmse_nm") or [None, None]
        fmt = lambda v: " / ".join("—" if x is None else f"{x:.4f}" for x in v)  # noqa: E731
        print(
            f"{path}: {m['cycles']} cycles ({m['walking_cycles']} walking), {m['duration_s']:.1f} s, "
            f"modes {', '.join(m['modes'])}"
        )
        print(
            f"  tracking RMSE ({' / '.join(m.get('joints') or ['hip', 'knee'])}) {fmt(tr)} rad; "
            f"estimation RMSE {fmt(est)} N·m" + ("" if truth is not None else " (no ground truth in the file)")
        )
        print(
            f"  work p50/p99 {m['work_us']['p50']:.0f}/{m['work_us']['p99']:.0f} µs; faults: "
            + ("; ".join(m["fault_events"]) or "none")
        )
        if m["duplicate_rows"] or m["rejected_rows"]:
            print(
                f"  not taken: {m['duplicate_rows']} rows whose seq was already in the record, "
                f"{m['rejected_rows']} messages that are not cycle records (a peer's, beside the daemon's?)"
            )
        if m["summary_pages_left_out"]:
            print(f"  {m['summary_pages_left_out']} more walks in metrics.json only (no page drawn)")
        print(f"  metrics.json and {len(m['figures'])} figures in {out}/")
    return EXIT_OK
