"""The inner loop for position-controlled tilt servos (issue 31): design and controller.

A vehicle whose tilt servos take commanded angles (``actuators.tilt.type = "position"``) flies
the IOFL of :mod:`tiltrotor.control.servo_inner_model`: relative degree 4 in [u_f, alpha_c],
the servo law in the tilt rows, the locked attitude outputs and the rotor lag in the model. Its
gain solves the paper's mixed H2/Hinf LMIs (39)-(42), with their certificates, on the error
model that keeps the actuators' own dynamics
(:func:`~tiltrotor.control.lmi.actuated.design_actuated_inner`): the loop holds alpha_c over
T_si, not the chain's input, and the servo's velocity loop moves within a step. The controller
has the interface of :class:`~tiltrotor.control.inner.InnerController` (``reset``, ``step``,
``u``, ``state``, ``step_map``, ``stats``), so the cascade flies either.
"""

from __future__ import annotations

import math
from functools import cache, cached_property

import numpy as np

from ..model.layout import S_INPUT, THRUST, TILT
from ..model.params import PlantParameters, PositionServo
from ..model.plant import Plant
from .config import InnerConfig
from .inner import InnerController, InnerDesign, InnerStats
from .inner_model import compile_controller
from .lmi import LMIDesignError
from .lmi.actuated import design_actuated_inner
from .servo_inner_model import ServoActuatorModel, ServoInnerModel, natural_dynamics, rest_state

__all__ = ["design_servo_inner", "ServoInnerController", "uses_servo_inner"]


def uses_servo_inner(params: PlantParameters) -> bool:
    """Whether the vehicle ``params`` flies the servo inner loop (its tilts take angles)."""
    return isinstance(params.tilt, PositionServo)


def design_servo_inner(params: PlantParameters, config: InnerConfig) -> InnerDesign:
    """Solve (39)-(42) on the actuated error model of the vehicle's servos and rotors at T_si.

    The gain is K = K_c + Lambda (:class:`~tiltrotor.control.lmi.actuated.ActuatedInnerDesign`);
    the pole region (41) must leave room below the servo's own fast pole, which the design keeps
    (``inner.epsilon`` < exp(-T_si kv) roughly: 0.12 for a 5 ms velocity loop at 12 ms).
    Raises :class:`~tiltrotor.control.lmi.LMIDesignError` if not certified.
    """
    model = ServoActuatorModel.of(params)
    lam = natural_dynamics(model)
    try:
        d = design_actuated_inner(
            lam,
            config.Ts,
            config.bandwidths,
            config.state_weights,
            config.rho,
            config.epsilon,
            config.varpi,
        )
    except LMIDesignError as exc:
        if exc.check != "solver_status":
            raise
        raise LMIDesignError(
            f"inner.rho = {config.rho:g}: the mixed H2/Hinf LMIs on the servo's actuated error "
            f"model are infeasible or numerically unsolvable (Clarabel: {exc.value}) with "
            f"inner.bandwidths = {list(config.bandwidths)}, inner.epsilon = {config.epsilon:g}; "
            "raise inner.rho, lower the bandwidths or inner.epsilon",
            check=exc.check,
            value=exc.value,
            bound=exc.bound,
        ) from None
    return InnerDesign(K=d.K, lmi=d.lmi, config=config)


@cache
def _compiled(params: PlantParameters):
    return compile_controller(
        ServoInnerModel(params, ServoActuatorModel.of(params)).controller_function()
    )


class ServoInnerController(InnerController):
    """The inner controller of a vehicle with position servos, every T_si, on the full state:
    :class:`~tiltrotor.control.inner.InnerController`'s loop (one compiled call per step, the
    same guards and counters) on :meth:`ServoInnerModel.controller_function`.

    Parameters
    ----------
    params : PlantParameters
        The controller's (nominal) vehicle; its tilts are position servos.
    design : InnerDesign
        From :func:`design_servo_inner`.

    The input it holds is u = [f_R, f_L [N], alpha_c_R, alpha_c_L [rad]] (angle commands, inside
    the servo's stops). Its state's thrust entries are the thrust estimate and the thrust
    commands (:attr:`f`, :attr:`df`; without a rotor lag the paper's thrust states and rates).
    ``stats.torque_saturated`` counts the steps an angle command was at a stop.
    """

    def __init__(self, params: PlantParameters, design: InnerDesign):
        if not uses_servo_inner(params):
            raise ValueError("ServoInnerController needs a vehicle with position servos")
        self.params = params
        self.design = design
        self.cfg = design.config
        self.Ts = self.cfg.Ts
        self.actuators = ServoActuatorModel.of(params)
        self.gain = np.asarray(design.K, dtype=float)
        t = params.tilt
        self.constants = np.array(
            [
                self.Ts,
                params.thrust_min,
                params.thrust_max,
                math.radians(t.angle_min_deg),
                math.radians(t.angle_max_deg),
                self.cfg.singular_det,
                self.cfg.singular_damping,
            ]
        )
        self._trim_angles = Plant(params).trim().q[TILT]
        self.stats = InnerStats()
        self._s = np.zeros(S_INPUT.stop)

    @cached_property
    def step_function(self):
        """The compiled inner step (built at its first use, once per process and vehicle)."""
        return _compiled(self.params)

    def controller_function(self):
        """The CasADi function :attr:`step_function` compiles (what the C library generates)."""
        return ServoInnerModel(self.params, self.actuators).controller_function()

    def initial_state(self, u_trim: np.ndarray) -> np.ndarray:
        """The loop's state (12,) at rest on the hover thrusts ``u_trim[THRUST]`` (its tilt
        entries, torques or angles, are not read) with the tilts at the model's trim."""
        return rest_state(
            self.actuators, np.asarray(u_trim, dtype=float)[THRUST], self._trim_angles
        )
