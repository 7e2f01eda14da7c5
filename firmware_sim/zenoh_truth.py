"""Ground truth on Zenoh: exo/<robot>/sim/truth, from a thread (never the emulator's loop)."""
from __future__ import annotations

import json
import queue
import threading
from typing import Any

from exoctl.zenoh_link import keys, listen_endpoints, make_config, open_session

from .config import MotorsimConfig


def attach_zenoh_truth(emulator: Any, cfg: MotorsimConfig) -> None:
    """Connect to the daemon's endpoint and publish each truth record (1 kHz)."""
    from pathlib import Path

    zcfg = Path(cfg.truth.zenoh_config)
    if not zcfg.is_absolute():
        zcfg = Path(cfg.path).parent / zcfg
    session = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=listen_endpoints(zcfg)))
    pub = session.declare_publisher(keys(cfg.truth.robot)["truth"])
    q: queue.Queue[tuple[dict[str, Any], int] | None] = queue.Queue(maxsize=10000)

    def run() -> None:
        while True:
            item = q.get()
            if item is None:
                return
            rec, t_ns = item
            pub.put(json.dumps({**rec, "stamp_ns": t_ns}, separators=(",", ":")))

    thread = threading.Thread(target=run, name="zenoh-truth", daemon=True)
    thread.start()

    def publish(rec: dict[str, Any], t_ns: int) -> None:
        try:
            q.put_nowait((rec, t_ns))
        except queue.Full:
            pass

    def close() -> None:
        q.put(None)
        thread.join(2)
        pub.undeclare()
        session.close()

    emulator.publishers.append(publish)
    emulator.closers = [*getattr(emulator, "closers", []), close]
