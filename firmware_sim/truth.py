"""Ground truth of the emulated leg: what the daemon's estimate is scored against.

The emulator's drivers run in a process with one Python thread, like exoctld's loop:
each truth record is packed into a shared-memory ring (exoctl.runtime.ipc, never blocking, a
full ring drops and counts) and a child process (`python -m firmware_sim.truth`)
writes the MCAP and publishes exo/<robot>/sim/truth on Zenoh. Measured before: with a
writer thread and a Zenoh thread in the drivers' process, holding the interpreter
for up to 67 ms at a time, 3 of 5 demos faulted.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from exoctl.core.feeds import BY_NAME, key, topic
from exoctl.record.mcaplog import ChannelSpec, McapLogger
from exoctl.record.records import foxglove_time, truth_record
from exoctl.record.schemas import TRUTH_SCHEMA
from exoctl.record.strict_json import dumps
from exoctl.runtime.ipc import H, Layout, Region, pack, unpack

TRUTH_TOPIC = topic("truth")

# one record: stamp_ns, t_s, q (2), dq (2), tau_ext (2), tau_motor (2), stuck (2)
_ROW = struct.Struct("<qd2d2d2d2d2?")


def _row_to_record(raw: bytes) -> tuple[int, dict[str, Any]]:
    v = _ROW.unpack(raw)
    rec = truth_record(v[1], (v[2], v[3], v[4], v[5]), (v[6], v[7]), (v[8], v[9]), [v[10], v[11]])
    rec["stamp_ns"] = v[0]
    rec["stamp"] = foxglove_time(v[0])
    return v[0], rec


class TruthOutput:
    """The drivers' side: a ring of truth rows and the child process that records them."""

    def __init__(self, mcap_path: str | None, zenoh_config: str | None, robot: str, metadata: dict[str, str]) -> None:
        self.region = Region.create(
            Layout(
                counters_n=1,
                hist_n=0,
                hist_buckets=1,
                row_bytes=_ROW.size,
                row_slots=65536,
                out_bytes=4096,
                in_bytes=4096,
            ),
            name="exo-motorsim-truth",
        )
        self.rows = self.region.rows()
        self.control = self.region.out_ring()
        cmd = [
            sys.executable,
            "-m",
            "firmware_sim.truth",
            "--fd",
            str(self.region.fd),
            "--parent",
            str(os.getpid()),
            "--robot",
            robot,
            "--metadata",
            json.dumps(metadata),
        ]
        if mcap_path:
            cmd += ["--mcap", mcap_path]
        if zenoh_config:
            cmd += ["--zenoh-config", zenoh_config]
        os.set_inheritable(self.region.fd, True)
        self.proc = subprocess.Popen(cmd, pass_fds=(self.region.fd,), stdin=subprocess.DEVNULL, close_fds=True)

    def put(
        self,
        stamp_ns: int,
        t_s: float,
        x: tuple[float, ...],
        tau_ext: tuple[float, float],
        tau_motor: tuple[float, float],
        stuck: list[bool],
    ) -> None:
        off = self.rows.reserve()
        if off < 0:
            return  # counted by the ring
        _ROW.pack_into(
            self.rows.buf,
            off,
            stamp_ns,
            t_s,
            x[0],
            x[1],
            x[2],
            x[3],
            tau_ext[0],
            tau_ext[1],
            tau_motor[0],
            tau_motor[1],
            stuck[0],
            stuck[1],
        )
        self.rows.commit(off)

    def stats(self) -> dict[str, Any]:
        return {"written": self.rows.put_count, "dropped": self.rows.dropped}

    def close(self, timeout_s: float = 15.0) -> None:
        """Everything recorded, the MCAP complete, the child gone."""
        self.control.put(pack(("bye",)))
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()


# -- the child process ------------------------------------------------------------------------
def _run(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the emulator decides when it ends
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    region = Region.attach(args.fd)
    rows, control = region.rows(), region.out_ring()
    mcap = None
    if args.mcap:
        mcap = McapLogger(
            str(Path(args.mcap).parent),
            "truth",
            {TRUTH_TOPIC: ChannelSpec(TRUTH_TOPIC, BY_NAME["truth"].schema, TRUTH_SCHEMA)},
            chunk_kib=128,
            flush_s=0.5,
            queue_len=200_000,
            metadata=json.loads(args.metadata),
            path=args.mcap,
        )
    session = pub = None
    if args.zenoh_config:
        from exoctl.remote.zenoh_link import listen_endpoints, make_config, open_session

        session = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=listen_endpoints(args.zenoh_config)))
        pub = session.declare_publisher(key(args.robot, "truth"))
    done = False
    while True:
        batch = rows.read(4096)
        records = []
        for raw in batch:
            stamp, rec = _row_to_record(raw)
            records.append((TRUTH_TOPIC, stamp, rec))
            if pub is not None:
                pub.put(dumps(rec))
        if mcap is not None:
            mcap.log_many(records)  # one hand-over per pass: a wake-up per record is dear
        msg = control.get()
        if msg is not None and unpack(msg)[0] == "bye":
            done = True
        if done and not batch and rows.backlog <= 0:
            break
        if os.getppid() != args.parent and not batch:
            break  # the emulator is gone: what it wrote is recorded
        if not batch:
            time.sleep(0.01)  # 65 536 slots: a minute of truth at 1 kHz waits in the ring
    if pub is not None:
        pub.undeclare()
    if session is not None:
        session.close()
    if mcap is not None:
        mcap.close()
    region.header[H["interface_pid"]] = os.getpid()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="exo-motorsim-truth", description="exo-motorsim's truth recorder (started by it)")
    ap.add_argument("--fd", type=int, required=True)
    ap.add_argument("--parent", type=int, required=True)
    ap.add_argument("--robot", default="leg1")
    ap.add_argument("--mcap")
    ap.add_argument("--zenoh-config")
    ap.add_argument("--metadata", default="{}")
    return _run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
