"""The per-cycle control pipeline: gait → observer → admittance → controller.

Pure computation (no I/O): the daemon feeds it the measurement and the torque the
drivers applied last cycle, and gets the torque to command. Modes:
- idle: no torque; the reference holds the measured pose; the observer keeps running;
- passive: track q_d (admittance relaxes to zero);
- active: admittance reshapes q_d from the torque estimate.
Faults and e-stops are the daemon's (it overrides the torque); the pipeline holds.
"""
from __future__ import annotations

from dataclasses import dataclass

from .admittance import Admittance
from .config import ExoConfig
from .control import Asmc, Smc
from .gait import GaitGenerator, JointTrajectory
from .observer import Eso, Sheso

Pair = tuple[float, float]
WALK_MODES = ("passive", "active")


@dataclass
class StepResult:
    tau_nm: Pair
    q_d: JointTrajectory
    q_r: JointTrajectory
    tau_ext_nm: Pair
    k_hat_nm: Pair
    s2: Pair


class ControlPipeline:
    # Missed cycles beyond which the observer is re-seated rather than integrated
    # across the gap (the drivers' torque changed in it, unseen: their watchdog).
    RESEAT_AFTER_MISSED = 3

    def __init__(self, cfg: ExoConfig, period_s: float) -> None:
        self.reseats = 0
        self.period_s = period_s
        self.model = cfg.model.leg()
        g = cfg.gait
        self.gait = GaitGenerator(speed=g.speed, amplitude=g.amplitude, transition_s=g.transition_s,
                                  start_s=g.start_s, stop_s=g.stop_s, stand_rad=g.stand_rad)
        self.observer: Sheso | Eso = (Sheso(self.model, cfg.sheso) if cfg.observer.kind == "sheso"
                                      else Eso(self.model, cfg.eso))
        self.admittance = Admittance(cfg.admittance, period_s)
        self.controller: Asmc | Smc = (Asmc(self.model, cfg.asmc) if cfg.controller.kind == "asmc"
                                       else Smc(self.model, cfg.smc))
        self.walk_mode = "active"
        self.walking = False  # a gait session (start .. settled after stop)
        self._observer_ready = False
        self._reseat_pending = False
        self._last_t_s: float | None = None
        self._obs_t_s: float | None = None

    # -- operator actions (applied between cycles) ----------------------------------------
    def start(self, t_s: float, q: Pair, mode: str) -> None:
        """Begin walking from the measured pose; mode 'active' or 'passive'."""
        if mode not in WALK_MODES:
            raise ValueError(f"walk mode must be one of {WALK_MODES}, got {mode!r}")
        self.walk_mode = mode
        self.gait.start(t_s, q)
        self.admittance.reset()
        if isinstance(self.controller, Asmc):
            self.controller.reset()
        self.walking = True

    def stop(self, t_s: float) -> None:
        """Blend to the standing pose (the daemon goes idle once it is there)."""
        if self.walking and self.gait.walking:
            self.gait.stop(t_s)

    def set_walk_mode(self, mode: str) -> None:
        if mode not in WALK_MODES:
            raise ValueError(f"walk mode must be one of {WALK_MODES}, got {mode!r}")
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
    def step(self, t_s: float, q: Pair, dq: Pair, tau_applied_nm: Pair, measured: bool = True) -> StepResult:
        """One cycle at control time t_s; after missed cycles the models catch up.

        measured: (q, q̇) is a new measurement; if not (a reply missing this cycle) the
        observer waits and integrates over the longer interval when one comes.
        """
        obs = self.observer
        dt = self.period_s if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        missed = max(0, int(round(dt / self.period_s)) - 1)
        if not self._observer_ready:
            obs.reset(q, dq)
            self._observer_ready = True
            self._obs_t_s = t_s
        elif measured:
            obs_dt = t_s - (self._obs_t_s if self._obs_t_s is not None else t_s - dt)
            obs_missed = int(round(obs_dt / self.period_s)) - 1
            if self._reseat_pending or obs_missed >= self.RESEAT_AFTER_MISSED:
                self._reseat_pending = False
                obs.reseat(q, dq)
                self.reseats += 1
            elif obs_dt > 0.0:
                obs.update(q, dq, tau_applied_nm, obs_dt, self.period_s)
            self._obs_t_s = t_s
        est = obs.tau_ext_nm
        if not self.walking:
            self.gait.hold(q)
        q_d = self.gait.evaluate(t_s)
        adm_in = est if (self.walking and self.walk_mode == "active") else (0.0, 0.0)
        for _ in range(min(missed, 1000)):
            self.admittance.advance(adm_in)
        q_r = self.admittance.step(q_d, adm_in)
        if self.walking:
            tau = self.controller.torque(q_r, q, dq, est, dt)
        else:
            tau = (0.0, 0.0)
        ctl = self.controller
        k_hat = (ctl.k_hat_nm[0], ctl.k_hat_nm[1]) if isinstance(ctl, Asmc) else ctl.params.k_nm
        return StepResult(tau, q_d, q_r, est, k_hat, (ctl.s2[0], ctl.s2[1]))

    def coast(self) -> None:
        """Stale feedback: the models wait (the daemon holds the last command), and the
        observer is re-seated when measurements come back."""
        self._reseat_pending = True
        self._last_t_s = None
        self._obs_t_s = None

    def reset_observer(self) -> None:
        """Start the observer afresh at the next measurement (after feedback was lost)."""
        self._observer_ready = False
