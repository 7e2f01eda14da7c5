"""The per-cycle control pipeline: gait → observer → admittance → controller.

Pure computation (no I/O): the cycle feeds it the measurements that came since the
last cycle (every one: each says when it was taken and the torque the drivers applied
until then) and gets the torque to command. Sessions:
- no session (idle, faults): no torque; the reference holds the measured pose; the
  observer keeps running;
- passive: track q_d (admittance relaxes to zero);
- active: admittance reshapes q_d from the torque estimate.

Two clocks: the gait runs on control time (it waits while feedback is stale, so the
reference never runs ahead of a leg the loop could not see); the observer integrates
over the real time between two measurements.

One control path: the daemon's cycle (engine/cycle.py, built by engine/pipeline.py from
the config) and the offline simulator (sim/offline.py, from its scenario's parts) step
this same class, so the paper's figures and the daemon cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from exoctl.core.admittance import Admittance
from exoctl.core.control import Asmc, ComputedTorquePd, Smc
from exoctl.core.friction import Friction
from exoctl.core.gait import GaitGenerator, JointTrajectory
from exoctl.core.model import LegModel
from exoctl.core.modes import WALK_MODE_NAMES
from exoctl.core.observer import Eso, Sheso
from exoctl.core.vocabulary import Pair

Flags = tuple[bool, bool]
Measured = tuple[float, Pair, Pair, Pair]  # (real time taken s, q rad, q̇ rad/s, torque applied until then N·m)


@dataclass
class StepResult:
    """What one pipeline step gives the cycle: the torque, the references and the estimate."""

    tau_nm: Pair
    q_d: JointTrajectory
    q_r: JointTrajectory
    tau_ext_nm: Pair
    k_hat_nm: Pair
    s2: Pair
    gait_cycles: float = math.nan  # GaitGenerator.cycles(): NaN unless walking on the gait


class ControlPipeline:
    """Gait → observer → admittance → controller for one leg, one cycle at a time.

    `watchers` are further observers fed the very same measurements, for comparison
    only (the offline ESO-vs-SHESO experiment); `observer` is the one the admittance
    and the controller use.
    """

    # Missed measurements beyond which the observer is re-seated rather than
    # integrated across the gap (the drivers' torque may have changed in it, unseen:
    # their watchdog).
    RESEAT_AFTER_MISSED = 3

    def __init__(
        self,
        model: LegModel,
        gait: GaitGenerator,
        observer: Sheso | Eso,
        admittance: Admittance,
        controller: Asmc | Smc | ComputedTorquePd,
        period_s: float,
        friction: Friction | None = None,
        watchers: Sequence[Sheso | Eso] = (),
    ) -> None:
        self.period_s = period_s
        self.model = model
        self.gait = gait
        self.observer = observer
        self.watchers = tuple(watchers)
        self._observers = (observer, *self.watchers)  # fed alike; built once, not per measurement
        self.admittance = admittance
        self.controller = controller
        self._uses_gains = isinstance(controller, (Asmc, Smc))  # the offline PD baseline takes no flags
        # friction feed-forward; None when off, so the cycle pays nothing for it
        self.friction = friction if friction is not None and friction.active else None
        self.walk_mode = "active"
        self.walking = False  # a gait session (start .. released after stop)
        self._observer_ready = False
        self._reseat_pending = False
        self._last_t_s: float | None = None
        self._obs_t_s: float | None = None
        self.observer_since_s = 0.0  # measurement time the observer was last reset or re-seated

    # -- operator actions (applied between cycles) ----------------------------------------
    def start(self, t_s: float, q: Pair, mode: str) -> None:
        """Begin walking from the measured pose; mode 'active' or 'passive'. The
        adaptive gains start from their configured k̂0, whatever came before."""
        if mode not in WALK_MODE_NAMES:
            raise ValueError(f"walk mode must be one of {WALK_MODE_NAMES}, got {mode!r}")
        self.walk_mode = mode
        self.gait.start(t_s, q)
        self.admittance.reset()
        if isinstance(self.controller, Asmc):
            self.controller.reset()
        self.walking = True

    def walk_now(self, t_s: float, mode: str) -> None:
        """Be on the gait at t_s with no blend (the paper's simulations start so)."""
        self.start(t_s, (0.0, 0.0), mode)
        self.gait.walk_now(t_s)

    def stop(self, t_s: float) -> None:
        """Blend to the standing pose (the session ends when it is released)."""
        if self.walking and self.gait.walking:
            self.gait.stop(t_s)

    def set_walk_mode(self, mode: str) -> None:
        if mode not in WALK_MODE_NAMES:
            raise ValueError(f"walk mode must be one of {WALK_MODE_NAMES}, got {mode!r}")
        self.walk_mode = mode

    def hold(self, q: Pair) -> None:
        """No session: the reference sits on the measured pose (after idle, a fault, a reset)."""
        self.gait.hold(q)
        self.walking = False
        self.admittance.reset()

    def stop_settled(self, t_s: float) -> bool:
        """True once a stop's blend has reached the standing pose."""
        return self.walking and not self.gait.walking and self.gait.settled(t_s)

    # -- the cycle ------------------------------------------------------------------------
    def step(
        self,
        t_s: float,
        q: Pair,
        dq: Pair,
        measurements: Sequence[Measured] = (),
        use_estimate: bool = True,
        acting: Flags = (True, True),
        gain_scale: float = 1.0,
    ) -> StepResult:
        """One cycle at control time t_s with the latest (q, q̇); after missed cycles the
        models catch up.

        measurements: the new measurements since the last cycle, oldest first, each
        (real time it was taken, q, q̇, the torque applied until then); the observer
        integrates every one (none: a reply missing, it waits and integrates over the
        longer interval when one comes). use_estimate: the estimate may reshape the
        gait (else the admittance holds its state). acting[j]: joint j's torque acts as
        commanded; if not, its adaptive gain and admittance state hold.
        """
        obs = self.observer
        dt = self.period_s if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        missed = max(0, int(round(dt / self.period_s)) - 1)
        if not self._observer_ready:
            t_meas, q0, dq0 = measurements[-1][:3] if measurements else (t_s, q, dq)
            for o in self._observers:
                o.reset(q0, dq0)
            self._observer_ready = True
            self._obs_t_s = t_meas
            self.observer_since_s = t_meas
        else:
            for m in measurements:
                self._observe(m, dt)
        est = obs.tau_ext_nm
        if not self.walking:
            self.gait.hold(q)
        q_d = self.gait.evaluate(t_s)
        active = self.walking and self.walk_mode == "active"
        if active and use_estimate:
            adm_in = est
            frozen = (not acting[0], not acting[1])
        elif active:
            adm_in = (0.0, 0.0)
            frozen = (True, True)
        else:
            adm_in = (0.0, 0.0)
            frozen = (False, False)
        for _ in range(min(missed, 1000)):
            self.admittance.advance(adm_in, frozen)
        q_r = self.admittance.step(q_d, adm_in, frozen)
        ctl = self.controller
        if not self.walking:
            tau: Pair = (0.0, 0.0)
        elif self._uses_gains:
            tau = ctl.torque(q_r, q, dq, est, dt, acting, gain_scale)  # type: ignore[call-arg]
        else:  # the offline baseline: it uses no estimate
            tau = ctl.torque(q_r, q, dq, est, dt)
        if self.walking and self.friction is not None:
            tau = self.friction.fed_forward(tau, dq)
        if isinstance(ctl, Asmc):
            k_hat, s2 = (ctl.k_hat_nm[0], ctl.k_hat_nm[1]), ctl.s2
        elif isinstance(ctl, Smc):
            k_hat, s2 = ctl.params.k_nm, ctl.s2
        else:
            k_hat, s2 = (0.0, 0.0), (0.0, 0.0)
        return StepResult(tau, q_d, q_r, est, k_hat, s2, self.gait.cycles())

    def _observe(self, m: Measured, dt_s: float) -> None:
        t_meas, q, dq, tau_applied_nm = m
        obs = self.observer
        obs_dt = t_meas - (self._obs_t_s if self._obs_t_s is not None else t_meas - dt_s)
        if obs_dt <= 0.0:
            return  # not newer than what the observer has
        obs_missed = int(round(obs_dt / self.period_s)) - 1
        if self._reseat_pending or obs_missed >= self.RESEAT_AFTER_MISSED:
            self._reseat_pending = False
            for o in self._observers:
                o.reseat(q, dq)
            self.observer_since_s = t_meas
        else:
            if self.friction is not None:
                tau_applied_nm = self.friction.taken_out(tau_applied_nm, dq)
            if self.watchers:
                for o in self._observers:
                    o.update(q, dq, tau_applied_nm, obs_dt, self.period_s)
            else:
                obs.update(q, dq, tau_applied_nm, obs_dt, self.period_s)
        self._obs_t_s = t_meas

    def coast(self) -> None:
        """Stale feedback: the models wait (the cycle holds the last command), and the
        observer is re-seated when measurements come back."""
        self._reseat_pending = True
        self._last_t_s = None
        self._obs_t_s = None

    def reset_observer(self) -> None:
        """Start the observer afresh at the next measurement (after feedback was lost)."""
        self._observer_ready = False
