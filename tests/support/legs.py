"""A two-legged hardware-in-the-loop setup: each leg on its own bus (host-local udp_multicast
on two ports, or vcan0 and vcan1), an emulator per leg, one daemon driving both."""

from __future__ import annotations

from pathlib import Path

from conftest import CONFIG, ROOT

from support.bus import BusUnderTest, free_udp_port
from support.procs import Proc
from support.rig import SINGLE_CPU_PERIOD_US, Rig

LEGS = ("left", "right")


class BilateralRig(Rig):
    """Rig's files, Zenoh and checks, with a bus and an emulator per leg (no CAN_* variables:
    they name one bus, and the daemon refuses them for two)."""

    def __init__(self, bus: BusUnderTest, tmp: Path) -> None:
        super().__init__(BusUnderTest(bus.kind, bus.port, bus.channel, env={}), tmp)
        if bus.kind == "udp":
            buses = [f'interface = "udp_multicast"\nudp_port = {p}\n' for p in (bus.port, free_udp_port())]
        else:
            buses = [f'interface = "socketcan"\nchannel = "{c}"\n' for c in ("vcan0", "vcan1")]
        legs_text = ""
        self.leg_overlays: dict[str, Path] = {}
        for name, lag, bus_text in zip(LEGS, (0.0, 0.5), buses):
            legs_text += (
                f'[[legs]]\nname = "{name}"\nphase_offset = {lag}\n[legs.bus]\n{bus_text}'
                '[[legs.motors]]\njoint = "hip"\nid = 1\n[[legs.motors]]\njoint = "knee"\nid = 2\n'
            )
            self.leg_overlays[name] = self.overlay(f"motorsim-{name}.toml", f"[bus]\n{bus_text}")
        if self.single_cpu:
            # Measured in vcan-vm: at 200 Hz the loop of two legs and their two emulators took the
            # 95 % of the one CPU that SCHED_FIFO may (a system call costs ~55 µs there, more on a
            # loaded host), and the interface answered 5 status queries in 84 s. At 100 Hz
            # the loop's frames and system calls are half, and so is its share.
            legs_text += f"[loop]\nperiod_us = {2 * SINGLE_CPU_PERIOD_US}\n"
        self.legs_overlay = self.overlay("legs.toml", legs_text)
        self.truths = {name: tmp / f"truth-{name}.mcap" for name in LEGS}

    def config_paths(self) -> list[Path]:
        return [CONFIG, ROOT / "config" / "shared-host.toml", self.daemon_overlay, self.legs_overlay]

    def start_leg(self, leg: str, *sets: str) -> Proc:
        """The emulator of one leg (its bus, its truth file), with --set items on top."""
        return self.start_motorsim(
            "truth.zenoh=false",  # one robot's truth key: no emulator of several publishes it
            *sets,
            configs=(self.leg_overlays[leg],),
            truth_path=self.truths[leg],
            stats_path=self.tmp / f"motorsim-{leg}-stats.json",
        )

    def start_daemon(self, *args: str, **kw) -> Proc:  # type: ignore[override]
        overlays = (self.legs_overlay, *kw.pop("overlays", ()))
        return super().start_daemon(*args, overlays=overlays, **kw)

    def cli_args(self, *args: str) -> list[str]:
        cli = super().cli_args(*args)
        i = cli.index(str(self.daemon_overlay))
        return [*cli[: i + 1], "--config", str(self.legs_overlay), *cli[i + 1 :]]
