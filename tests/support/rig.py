"""One hardware-in-the-loop setup (its own bus, Zenoh port, files, overlays), and waiting on it."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from conftest import CONFIG, ROOT, exe

from exoctl.app.rig import rig_cpu
from exoctl.config.settings import load_config
from exoctl.remote.zenoh_link import free_loopback_port, write_loopback_config
from support.bus import BusUnderTest
from support.host import (
    COMPUTE_PROBE_MS,
    OVERLOAD_OVERRUN_FRACTION,
    OVERLOAD_PROBE_LATE,
    OVERLOAD_STEAL,
    OVERLOAD_WORK_OF_PERIOD,
    SLOW_HOST_PROBE_RATIO,
    SLOW_HOST_WORK_OF_PERIOD,
    compute_probe_ms,
    cpu_times,
    loop_figures,
    probe_host,
)
from support.notify import NotifyListener
from support.procs import Proc

# One CPU for daemon, emulator and test, in a guest whose syscalls are slow (vcan-vm:
# a CAN frame costs ~100 µs there): measured, the 1 kHz loop overruns a third of its
# cycles and the light exo-only leg (knee M_eff ≈ 0.1 kg·m²) goes unstable on the
# resulting delays even at 500 Hz. What that host can run is the leg with the patient
# in it (Winter's set, the realistic case) at 200 Hz, telemetry at 40 Hz and truth at 50 Hz.
SINGLE_CPU_PERIOD_US = 5000  # what leaves one CPU room and keeps a pushed stop stable (docs/testing.md)
SINGLE_CPU_OVERLAY = f'[model]\nparams = "winter"\n[loop]\nperiod_us = {SINGLE_CPU_PERIOD_US}\nspin_us = 50\n'
SINGLE_CPU_TELEMETRY = "decimation = 5\n"
# On one CPU the two SCHED_FIFO processes must leave the interface and the clients some: a
# 1 kHz plant (accurate enough for Winter's leg at 200 Hz) and fewer idle wake-ups (docs/testing.md).
SINGLE_CPU_SIM_OVERLAY = '[plant]\nparams = "winter"\nplant_dt_s = 0.001\n[realtime]\nidle_wake_ms = 4.0\n'
SINGLE_CPU_TRUTH_HZ = 50.0
# The blends into the gait and back to standing: 1 s each, not the shipped 3 s. Every walk starts
# and ends with one (a SIGTERM while walking took 5 s with 3 s blends); what a test judges of a
# start or a stop it takes from the rig's config (Rig.config_paths), never the shipped numbers.
TEST_BLENDS = "[gait]\nstart_s = 1.0\nstop_s = 1.0\n"
# a shutdown's hold (SIGTERM, --duration) against a patient who still pushes: its bound, not its
# length, is what the tests judge, and 5 s of it ended most walks
TEST_STOP = "[stop]\nshutdown_hold_s = 1.0\n"
# On two CPUs the ground truth at 250 Hz, not 1 kHz: at 1 kHz the rig no longer fits a slowed host.
HOST_TRUTH_HZ = 250.0


class Rig:
    """One hardware-in-the-loop setup: its own bus, Zenoh port, files, overlays.

    The shared-host overlays are used (these machines pause processes for up to
    ~100 ms, see config/shared-host.toml), unless a test asks for the defaults.
    """

    def __init__(self, bus: BusUnderTest, tmp: Path) -> None:
        self.bus = bus
        self.tmp = tmp
        self.zport = free_loopback_port()
        self.zenoh = write_loopback_config(tmp / "zenoh.json5", self.zport)
        self.daemon_overlay = tmp / "daemon-test.toml"
        self.identity_dir = tmp / "run"  # the daemon's key for its clients (remote/identity.py)
        text = f'[telemetry]\nzenoh_config = "{self.zenoh}"\nlog_dir = "{tmp / "logs"}"\n'
        interface = f'[interface]\nidentity_dir = "{self.identity_dir}"\n'
        sim_text = f'[truth]\nzenoh_config = "{self.zenoh}"\n'
        self.single_cpu = os.cpu_count() == 1
        if self.single_cpu:
            text += SINGLE_CPU_TELEMETRY + SINGLE_CPU_OVERLAY
            sim_text += SINGLE_CPU_SIM_OVERLAY
        self.truth_rate_hz = SINGLE_CPU_TRUTH_HZ if self.single_cpu else HOST_TRUTH_HZ
        cpu = rig_cpu()
        if cpu is not None:  # as the demo places them: the loop alone, the emulated drivers elsewhere
            # the interface may use what the loop leaves of its CPU (src/exoctl/app/demo.py: measured)
            text += f"[loop]\ncpu_affinity = [{cpu}]\n"
            interface += "share_loop_cpu = true\n"
            sim_text += f"[realtime]\ncpu_affinity = [{(os.cpu_count() or 2) - 2}]\n"
        # each table whole: [gait] and [stop] after the rest
        self.daemon_overlay.write_text(text + TEST_BLENDS + TEST_STOP + interface)
        self.sim_overlay = tmp / "motorsim-test.toml"
        self.sim_overlay.write_text(sim_text)
        self.truth = tmp / "truth.mcap"
        self.mcap = tmp / "exoctld.mcap"
        self.stats = tmp / "motorsim-stats.json"
        self.daemon_stats = tmp / "daemon-stats.json"
        self.procs: list[Proc] = []
        self.clients: list = []
        self.extra_procs: list[subprocess.Popen] = []  # clients a test starts: killed at the end
        self.notify: NotifyListener | None = None
        self.cpu_at_start = cpu_times()

    @property
    def cycle_hz(self) -> float:
        """The daemon's rate on this rig, as its layered config files set it."""
        return 1e6 / load_config(self.config_paths()).loop.period_us

    @property
    def truth_hz(self) -> float:
        """The emulator's ground-truth rate on this rig."""
        return self.truth_rate_hz

    def require_steady_loop(self) -> None:
        """Skip a test of control quality where the loop cannot hold its rate."""
        if self.single_cpu:
            import pytest

            # Measured in vcan-vm (one CPU, slow syscalls): even at 250 Hz with the heavy
            # leg, pauses of 50-120 ms and ~10 % overruns fault a walk within seconds.
            pytest.skip(
                "one CPU: exoctld cannot walk steadily beside the emulator here "
                "(control quality is tested on this host's udp_multicast bus)"
            )

    def config_paths(self) -> list[Path]:
        """The daemon's config files as the rig layers them (for offline references)."""
        return [CONFIG, ROOT / "config" / "shared-host.toml", self.daemon_overlay]

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zport}"

    def overlay(self, name: str, text: str) -> Path:
        path = self.tmp / name
        path.write_text(text)
        return path

    def start_motorsim(
        self,
        *sets: str,
        shared_host: bool = True,
        truth: bool = True,
        configs: tuple[Path, ...] = (),
        truth_path: Path | None = None,
        stats_path: Path | None = None,
    ) -> Proc:
        """An emulator on this rig's bus (`configs` on top of its overlays; a leg's own truth and
        stats files where given), with --set items on top."""
        args = [exe("exo-motorsim"), "--config", str(ROOT / "config" / "motorsim.toml")]
        if shared_host:
            args += ["--config", str(ROOT / "config" / "shared-host-motorsim.toml")]
        args += ["--config", str(self.sim_overlay), *sum((["--config", str(c)] for c in configs), [])]
        args += ["--stats", str(stats_path or self.stats)]
        if truth:
            args += ["--truth", str(truth_path or self.truth)]
        args += ["--set", f"truth.rate_hz={self.truth_rate_hz}"]
        for s in sets:
            args += ["--set", s]
        proc = Proc(args, self.bus.child_env())
        self.procs.append(proc)
        proc.wait_for("ready on")
        return proc

    def start_daemon(
        self,
        *args: str,
        overlays: tuple[Path, ...] = (),
        shared_host: bool = True,
        notify: bool = True,
        watchdog_usec: int | None = None,
        wait_ready: bool = True,
    ) -> Proc:
        cmd = [exe("exoctld"), "--config", str(CONFIG)]
        if shared_host:
            cmd += ["--config", str(ROOT / "config" / "shared-host.toml")]
        cmd += ["--config", str(self.daemon_overlay)]
        for o in overlays:
            cmd += ["--config", str(o)]
        cmd += ["--mcap", str(self.mcap), "--stats", str(self.daemon_stats), *args]
        extra: dict[str, str] = {}
        if notify:
            self.notify = NotifyListener(self.tmp / "notify.sock")
            extra["NOTIFY_SOCKET"] = str(self.tmp / "notify.sock")
        if watchdog_usec:
            extra["WATCHDOG_USEC"] = str(watchdog_usec)
        proc = Proc(cmd, self.bus.child_env(**extra))
        self.procs.append(proc)
        if wait_ready and notify:
            self.notify.wait_for("READY=1", 60.0)  # the interface starts first: slow on one loaded CPU
        return proc

    def client(self):
        from exoctl.remote.zenoh_link import Client

        # one CPU (vcan-vm): the interface, starved by the two SCHED_FIFO processes, answered
        # status in over 3 s (zenoh "Timeout" replies: KeyErrors in 3 tests of one run)
        c = Client("leg1", [self.endpoint], timeout_s=10.0 if self.single_cpu else 3.0, identity_dir=self.identity_dir)
        self.clients.append(c)  # closed at the end even when a test fails before it does
        return c

    def patience_s(self, host_s: float) -> float:
        """How long to wait for what needs an ordinary process's CPU (a start, a reload): on one
        CPU beside a walking rig (vcan-vm) a Python start took 4.5x its idle time, measured."""
        return host_s * 5 if self.single_cpu else host_s

    def cli_args(self, *args: str) -> list[str]:
        """exoctl COMMAND --connect <this rig's daemon> ARGS... (on one CPU it waits as long as
        the rig's own client: an `exoctl set` found no answer in its default 2 s there)"""
        wait = ["--timeout", "10"] if self.single_cpu else []
        cfgs = ["--config", str(CONFIG), "--config", str(self.daemon_overlay)]  # the overlay names the key's folder
        return [exe("exoctl"), *cfgs, *args[:1], "--connect", self.endpoint, *wait, *args[1:]]

    def cli(self, *args: str, timeout_s: float | None = None) -> subprocess.CompletedProcess:
        if timeout_s is None:  # one CPU: a CLI's start alone takes 2.65 s of CPU (vcan-vm, idle)
            timeout_s = 120.0 if self.single_cpu else 30.0
        return subprocess.run(
            self.cli_args(*args), capture_output=True, text=True, timeout=timeout_s, env=self.bus.child_env()
        )

    def host_check(self) -> tuple[bool, str]:
        """Whether this test could not judge the loop, and the figures that say so: the rig's
        processes stopped, either the hypervisor took OVERLOAD_STEAL of the CPUs' time over
        the test, or a daemon of it worked SLOW_HOST_WORK_OF_PERIOD of a period
        or more at the median (a host at about half speed), or it overran
        OVERLOAD_OVERRUN_FRACTION of its cycles though its median work fit
        OVERLOAD_WORK_OF_PERIOD of a period (the overruns were pauses, not the cycle's cost),
        and the bare host, nothing of ours running, then still wakes a sleeper at the loop's
        rate over half a period late OVERLOAD_PROBE_LATE of the time."""
        period_us = round(1e6 / self.cycle_hz)
        seen: list[str] = []
        starved = slow = False
        for p in self.procs:
            if Path(p.args[0]).name != "exoctld":
                continue
            p.stop(15)
            figures = loop_figures(p.stderr) or self._recorded_loop_figures()
            if figures is None:
                seen.append("exoctld left no loop figures (nor its record a status)")
                continue
            cycles, overruns, work_us = figures
            share = overruns / cycles if cycles else 0.0
            starved |= share >= OVERLOAD_OVERRUN_FRACTION and work_us < OVERLOAD_WORK_OF_PERIOD * period_us
            slow |= work_us >= SLOW_HOST_WORK_OF_PERIOD * period_us
            seen.append(
                f"exoctld overran {overruns} of {cycles} cycles ({100 * share:.0f} %) "
                f"with a median work of {work_us:.0f} of {period_us} µs"
            )
        total, steal = (b - a for a, b in zip(self.cpu_at_start, cpu_times()))
        stolen = steal / total if total > 0 else 0.0
        if total > 0:
            seen.append(f"the hypervisor took {100 * stolen:.0f} % of the CPUs' time meanwhile (steal)")
        self.close()
        if slow:
            probe_ms = compute_probe_ms()
            slow = probe_ms >= SLOW_HOST_PROBE_RATIO * COMPUTE_PROBE_MS
            seen.append(
                f"a median work over {SLOW_HOST_WORK_OF_PERIOD:.0%} of a period, and a fixed workload took "
                f"{probe_ms:.1f} ms ({COMPUTE_PROBE_MS:.0f} on a good day): "
                + ("the host computed at about half speed" if slow else "the host computes at speed, the cycle is slow")
            )
        late, worst_ms = probe_host(period_us)
        seen.append(
            f"then a bare sleeper at the loop's rate woke over half a period late {100 * late:.1f} % "
            f"of the time (worst {worst_ms:.1f} ms)"
        )
        return stolen >= OVERLOAD_STEAL or slow or (starved and late >= OVERLOAD_PROBE_LATE), "; ".join(seen)

    def recorded_events(self, last: int = 15) -> str:
        """The record's last events (mode changes, faults, refusals), one a line, in seconds
        of the record: what a failed run's daemon did, where its files are not at hand (CI)."""
        from exoctl.record.mcaplog import read_messages, record_files

        lines: list[tuple[int, str]] = []
        try:
            for path in record_files(Path(self.mcap)):
                for _, _, m in read_messages(path, {"/exo/events"}):
                    ts = m.get("timestamp", {})
                    lines.append((ts.get("sec", 0) * 10**9 + ts.get("nsec", 0), str(m.get("message", ""))))
        except (OSError, ValueError) as exc:
            return f"the record could not be read: {exc}"
        if not lines:
            return "the record holds no events"
        t0 = lines[0][0]
        return "\n".join(f"{(t - t0) * 1e-9:8.3f} s  {msg}" for t, msg in lines[-last:])

    def last_words(self, lines: int = 12) -> str:
        """Each process's exit code and last stderr lines: what a failed run's processes said."""
        out = []
        for p in self.procs:
            code = p.p.poll()
            tail = p.stderr.strip().splitlines()[-lines:]
            out.append(f"{Path(p.args[0]).name} (exit {code}):" + "".join(f"\n  {t}" for t in tail))
        return "\n".join(out) or "no processes"

    def _recorded_loop_figures(self) -> tuple[int, int, float] | None:
        """The loop's figures in the record's last status (a SIGKILLed daemon prints none)."""
        from exoctl.record.mcaplog import read_messages

        last = None
        try:
            for _, _, msg in read_messages(self.mcap, {"/exo/status"}):
                last = msg.get("loop") or last
        except (OSError, ValueError):
            return None
        if not last:
            return None
        return int(last["cycles"]), int(last["overruns"]), float(last["work_us"]["p50"])

    def close(self) -> None:
        for c in self.clients:  # an open Zenoh session's thread keeps pytest from exiting
            try:
                c.close()
            except Exception:
                pass
        for p in self.extra_procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        for p in self.procs:
            try:
                p.stop(10)
            except Exception:
                p.kill()
        if self.notify is not None:
            self.notify.close()


def wait_mode(c, mode: str, timeout_s: float = 30.0) -> dict:
    """The daemon's status once it is in `mode` (asked through client `c`), or an error naming
    the mode, fault and note it was in instead."""
    deadline = time.monotonic() + timeout_s
    st: dict = {}
    while time.monotonic() < deadline:
        st = c.status() or {}
        # a status from before the interface heard the loop's hello knows no motors (and says idle)
        if st.get("mode") == mode and st.get("motors"):
            return st
        time.sleep(0.1)
    if not st:
        raise AssertionError(f"not {mode} within {timeout_s} s: no status answered")
    if "mode" not in st:
        raise AssertionError(f"not {mode} within {timeout_s} s: {st.get('error', st)}")
    raise AssertionError(f"not {mode} within {timeout_s} s: {st.get('mode')} ({st.get('fault')}; {st.get('note')})")
