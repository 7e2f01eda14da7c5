#!/usr/bin/env python3
"""A bare python-can peer: answers every frame at once with the same data on ID 0.

The floor the emulator's round trip is compared with (bench_roundtrip.py).
"""

from __future__ import annotations

import json
import signal
import sys

from exoctl.wire.bus import BusSettings, open_bus


def main() -> int:
    settings = BusSettings(sys.argv[1], sys.argv[2], json.loads(sys.argv[3]))
    link = open_bus(settings, "echo")
    running = True

    def stop(*_: object) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    print("ready", flush=True)
    while running:
        msg = link.recv(0.05)
        if msg is not None and msg.arbitration_id != 0:
            link.send(0, bytes(msg.data))
    link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
