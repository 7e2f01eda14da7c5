"""The daemon's control pipeline, built from its config (the class is core/pipeline.py,
which the offline simulator steps too)."""

from __future__ import annotations

from exoctl.config.settings import ExoConfig
from exoctl.core.admittance import Admittance
from exoctl.core.control import Asmc, Smc, make_controller
from exoctl.core.observer import make_observer
from exoctl.core.pipeline import ControlPipeline, Flags, Measured, StepResult


def make_pipeline(cfg: ExoConfig, period_s: float) -> ControlPipeline:
    """The pipeline of cfg's model, gait, observer, admittance, controller and friction."""
    model = cfg.model.leg()
    gait = cfg.gait.generator()
    controller = make_controller(cfg.controller.kind, model, cfg.asmc, cfg.smc)
    assert isinstance(controller, (Asmc, Smc))  # the config's choices: asmc or smc
    return ControlPipeline(
        model,
        gait,
        make_observer(cfg.observer.kind, model, cfg.sheso, cfg.eso),
        Admittance(cfg.admittance, period_s),
        controller,
        period_s,
        friction=cfg.friction,
    )


__all__ = ["ControlPipeline", "Flags", "Measured", "StepResult", "make_pipeline"]
