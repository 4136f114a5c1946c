"""Named controllers: the paper's cascade and the baselines it is compared with.

Every entry of ``params/controllers.toml`` (and of a campaign's ``[controllers.NAME]`` tables) is
a factory ``"module:callable"``, called as ``factory(params, design, config)`` and returning a
:class:`~tiltrotor.interfaces.Controller`, plus ``config`` overrides of the controller TOML. The
built-ins below are found the same way a user's factory is.

``tube``
    The cascade of the paper (:class:`~tiltrotor.control.cascade.CascadeController`).
``lqr``
    Baseline (a): the outer gain K(zeta) of (26) alone. Delta Upsilon = K(zeta) e, clipped to V:
    eq. (33) with the nominal plan g = 0 and no QP.
``nominal``
    Baseline (b): the same condensed QP without tightening (W = 0) and without the terminal set
    (31): a nominal MPC with the terminal controller K(zeta) beyond Nc.
``paper-r``
    Baseline (c): the cascade with the paper's R and V.

The error construction (delay prediction, load reference, integral states), the attitude inversion,
the shaper and the inner loop are the cascade's in every baseline: only the planner differs.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from .._config import ConfigError, from_table, read_toml, set_path, spec, to_table
from ..model.params import PlantParameters
from .cascade import CascadeController, TubeMPCOuterLoop
from .config import ControllerConfig
from .design import ControllerDesign
from .mpc import MPCProblem, MPCSolution, TubeMPC
from .outer import OuterController, OuterDesign

__all__ = [
    "ControllerSpec",
    "builtin_controllers",
    "resolve_factory",
    "configure",
    "cascade",
    "gain_only",
    "nominal_mpc",
    "is_built_in",
]


@dataclass(frozen=True)
class ControllerSpec:
    """A named controller: its factory and its overrides of the controller configuration."""

    factory: str = spec(doc="module:callable, called as factory(params, design, config)")
    config: dict[str, Any] = field(default_factory=dict)
    doc: str = spec("")

    def validate(self, prefix: str) -> None:
        module, _, attr = self.factory.partition(":")
        if not module or not attr:
            raise ConfigError(f"{prefix}.factory: expected 'module:callable', got {self.factory!r}")


def builtin_controllers() -> dict[str, ControllerSpec]:
    """The named controllers of ``params/controllers.toml``."""
    path = resources.files("tiltrotor") / "params" / "controllers.toml"
    table = read_toml(str(path))
    return {name: from_table(ControllerSpec, t, f"controllers.{name}") for name, t in table.items()}


def resolve_factory(path: str):
    """Import the factory ``"module:callable"``.

    Raises
    ------
    ConfigError
        If the module or the attribute does not exist, or it is not callable.
    """
    module, _, attr = path.partition(":")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"factory {path!r}: cannot import ({exc})") from None
    if not callable(obj):
        raise ConfigError(f"factory {path!r}: not callable")
    return obj


def configure(base: ControllerConfig, overrides: dict[str, Any], prefix: str) -> ControllerConfig:
    """``base`` with the dotted-path ``overrides`` applied, validated again."""
    if not overrides:
        return base
    table = to_table(base)
    for key, value in overrides.items():
        set_path(table, key, value, prefix)
    return from_table(ControllerConfig, table)


def cascade(params: PlantParameters, design: ControllerDesign, config: ControllerConfig):
    """The paper's cascade with the tube MPC."""
    return CascadeController(params, design, config)


class GainPlanner:
    """K(zeta) of (26) at the vertex weights, without a QP: the plan is g = 0 from x_nom = 0, so
    the applied Delta Upsilon is K(zeta) e (the logged status is 1: there is nothing to fail).
    K(zeta) itself comes from ``tr_outer_pre``, which has no QP outputs for this planner."""

    rate_dropped = False

    def __init__(self, design: OuterDesign):
        cfg = design.config
        self.n, self.m = design.P.shape[0], design.lpv.B.shape[2]  # the planning state
        self.Np, self.Nc = cfg.Np, cfg.Nc

    def reset(self) -> None:
        pass

    def solve_pre(self, o: dict, x0, rate=None) -> MPCSolution:
        """The fixed plan, with the (untightened) half-widths of ``o``."""
        Np, n = self.Np, self.n
        return MPCSolution(
            g=np.zeros((self.Nc, self.m)),
            x_nom=np.zeros((Np + 1, n)),
            status=1,
            fallback="",
            problem=MPCProblem(
                H=np.zeros((0, 0)),
                f=np.zeros(0),
                C=np.zeros((0, 0)),
                lower=np.zeros(0),
                upper=np.zeros(0),
                Gam=np.zeros((Np + 1, n, 0)),
                tightened_E=o["tE"].reshape(Np + 1, -1),
                tightened_V=o["tV"].reshape(Np, self.m),
                terminal_rhs=np.zeros(0),
            ),
            x_nom_now=np.zeros(n),
        )


class GainOnlyOuterController(OuterController):
    """The outer loop with K(zeta) e alone (baseline (a))."""

    def _make_mpc(self, design: OuterDesign):
        return GainPlanner(design)


class NominalOuterController(OuterController):
    """The outer loop with the untightened QP and no terminal set (baseline (b))."""

    def _make_mpc(self, design: OuterDesign) -> TubeMPC:
        n = design.P.shape[0]
        return self._mpc(design, np.zeros(n), np.zeros((0, n)), np.zeros(0))


def gain_only(params: PlantParameters, design: ControllerDesign, config: ControllerConfig):
    """Baseline (a): the cascade whose outer loop is K(zeta) e alone."""
    return CascadeController(params, design, config, planner=GainOnlyOuterController)


def nominal_mpc(params: PlantParameters, design: ControllerDesign, config: ControllerConfig):
    """Baseline (b): the cascade with a nominal MPC (no tightening, no terminal set)."""
    return CascadeController(params, design, config, planner=NominalOuterController)


def is_built_in(controller) -> bool:
    """Whether ``controller`` is one of the built-in cascades, part for part of exactly our
    types (:func:`cascade`, :func:`gain_only`, :func:`nominal_mpc`, on either inner loop and
    either shaper). The runs and the campaigns check a user's controller against the
    interface (:func:`~tiltrotor.interfaces.check_controller`: 24 Python steps, which build
    the Python steps' C a compiled flight never calls); the built-ins are checked by the test
    suite instead. A subclass of any part is a user's."""
    from .inner import InnerController
    from .servo_inner import ServoInnerController
    from .shaping import ReferenceFilter, SmoothStepShaper

    if type(controller) is not CascadeController:
        return False
    outer = controller.outer
    return (
        type(controller.inner) in (InnerController, ServoInnerController)
        and type(outer) is TubeMPCOuterLoop
        and type(outer.controller)
        in (OuterController, GainOnlyOuterController, NominalOuterController)
        and type(controller.shaper) in (SmoothStepShaper, ReferenceFilter)
    )
