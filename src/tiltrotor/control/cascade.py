"""The paper's cascade as one :class:`~tiltrotor.interfaces.Controller`.

Every outer period T_so the outer loop (the tube MPC by default, any
:class:`~tiltrotor.interfaces.OuterLoop` otherwise) turns the planar reference into an attitude
command [phi_d, theta_d]; the attitude-reference shaper turns the held commands into references
with the four derivatives the inner loop feeds forward; every inner period T_si the IOFL inner
loop computes the input. Everything worth logging comes out through ``info``.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from .._config import ConfigError
from ..interfaces import outer_output
from ..model.layout import (
    N_ERROR,
    OUT_PSI,
    OUT_ROLL_PITCH,
    OUT_Z,
    PLANAR_ORDERS,
    REF_ORDERS,
    REF_PLANAR,
    REF_PSI,
    REF_ROWS,
    REF_Z,
    ROLL_PITCH,
)
from ..model.params import PlantParameters
from .config import ControllerConfig
from .design import ControllerDesign
from .inner import InnerController
from .outer import OuterController
from .predictor import predict
from .servo_inner import ServoInnerController, uses_servo_inner

__all__ = [
    "CascadeController",
    "TubeMPCOuterLoop",
    "make_shaper",
    "inner_reference",
    "FALLBACK_CODES",
]

#: Codes of the MPC's fallbacks in the logs.
FALLBACK_CODES = {"": 0, "shifted": 1, "feedback": 2}


def make_shaper(config: ControllerConfig):
    """The attitude-reference shaper of ``config.inner`` (smooth-step FIR or 5th-order filter)."""
    from .shaping import ReferenceFilter, SmoothStepShaper

    c = config.inner
    if c.reference_shaper == "smoothstep":
        return SmoothStepShaper(c.shaper_duration, c.Ts, 2, c.shaper_box)
    return ReferenceFilter(c.reference_filter, c.Ts, 2)


def inner_reference(reference: np.ndarray, attitude: np.ndarray) -> np.ndarray:
    """The inner loop's reference (4, 5), rows z, phi, theta, psi: z and psi from the flight's
    ``reference`` (4, 5), phi and theta the shaped attitude references ``attitude`` (2, 5)."""
    ref = np.empty((REF_ROWS, REF_ORDERS))
    ref[OUT_Z], ref[OUT_ROLL_PITCH], ref[OUT_PSI] = reference[REF_Z], attitude, reference[REF_PSI]
    return ref


class TubeMPCOuterLoop:
    """The tube MPC of :class:`~tiltrotor.control.outer.OuterController` (or of a subclass with
    another planner, :mod:`tiltrotor.control.baselines`) behind the
    :class:`~tiltrotor.interfaces.OuterLoop` interface."""

    def __init__(
        self,
        params: PlantParameters,
        design: ControllerDesign,
        controller_class: type[OuterController] = OuterController,
    ):
        self.controller = controller_class(params, design.outer)
        self.Np = design.config.outer.Np

    def reset(self) -> None:
        self.controller.reset()

    def step(self, x, planar_reference, u) -> tuple[np.ndarray, dict]:
        out = self.controller.step(x, planar_reference, u)
        sol = out.solution
        # the entries of :data:`~tiltrotor.control.outer_log.OUTER_LOG` (less the cascade's
        # cmd and seconds), where their values come from
        # the log holds the error states of the planning state (the response model's past
        # commands are the log's upsilon of the steps before)
        info = {
            "error": out.error[:N_ERROR],
            "x_nom": sol.x_nom[:, :N_ERROR],
            "tight_E": sol.problem.tightened_E,
            "tight_V": sol.problem.tightened_V,
            "upsilon": out.upsilon,
            "delta_upsilon": out.delta_upsilon,
            "status": sol.status,
            "fallback": FALLBACK_CODES[sol.fallback],
            "active": sol.n_active,
            "error_measured": out.error_measured,
            "prediction": out.prediction,
            "demand": out.demand,
            "disturbance": out.disturbance,
            "slack": sol.slack,
            "recovery": int(out.recovery),
        }
        return np.array([out.phi_d, out.theta_d]), info

    def counters(self) -> dict:
        st = self.controller.stats
        return {
            "outer_zeta_clipped": st.zeta_clipped,
            "outer_attitude_saturated": st.attitude_saturated,
            "outer_fallbacks": st.fallbacks,
            "outer_rate_dropped": st.rate_dropped,
            "outer_soft_steps": st.soft_steps,
            "outer_feasibility_lost": st.feasibility_lost,
        }


@functools.cache
def _predictor_step():
    """The compiled model step of the delay predictor, once per process: the compiled loop's
    plant file (``tr_gen_plant``), so one object serves both."""
    from ..build.compiler import compile_functions
    from ..model.simulate import plant_step_functions

    return compile_functions("tr_gen_plant", plant_step_functions())[0]


class CascadeController:
    """Outer loop every T_so, attitude shaping, IOFL inner loop every T_si.

    Parameters
    ----------
    params : PlantParameters
        The controller's (nominal) model.
    design : ControllerDesign
        The certified offline design (:func:`tiltrotor.control.design.get_design`).
    outer : OuterLoop, optional
        Replaces the tube MPC (e.g. a user's PD on the planar error); it must return attitude
        commands that the inner loop can fly (checked: :func:`~tiltrotor.interfaces.check_outer_loop`).
    planner : type, optional
        The planner of the built-in outer loop, :class:`~tiltrotor.control.outer.OuterController`
        (the tube MPC) or a subclass (the baselines of :mod:`tiltrotor.control.baselines`);
        ignored with ``outer``.

    ``step`` returns ``(u, info)``: ``info["saturated"]`` (an actuator limit hit in this step),
    ``info["attitude_reference"]`` (phi, theta references [rad]), ``info["inner_seconds"]`` and,
    on outer steps, ``info["outer"]`` (the outer loop's info plus ``cmd`` and ``seconds``).
    """

    def __init__(
        self,
        params: PlantParameters,
        design: ControllerDesign,
        config: ControllerConfig | None = None,
        outer=None,
        planner: type[OuterController] = OuterController,
    ):
        config = config or design.config
        self.config = config
        self.params, self.design = params, design  # what the compiled loop needs to rebuild it
        # a vehicle with position servos flies the inner loop designed for them (issue 31)
        servo = uses_servo_inner(params)
        if servo and (config.inner.predict_steps or config.inner.predict_measured_delay):
            raise ConfigError(
                "inner.predict_steps: the delay predictor steps the paper's torque-input model; "
                "a vehicle with position servos flies without it (0, predict_measured_delay off)"
            )
        inner_class = ServoInnerController if servo else InnerController
        self.inner = inner_class(params, design.inner)
        if outer is not None:
            from ..interfaces import check_outer_loop

            check_outer_loop(outer, design.trim)
        self.outer = outer if outer is not None else TubeMPCOuterLoop(params, design, planner)
        self.shaper = make_shaper(config)
        self.ratio = config.inner_steps_per_outer
        self.Ts = config.inner.Ts
        self._k = 0
        self._cmd = np.zeros(2)
        # a known measurement delay, compensated by prediction (control/predictor.py)
        self.predict_steps = config.inner.predict_steps
        self._u_hist = np.zeros((4, self.predict_steps))
        if self.predict_steps:
            from ..model.dynamics import pack_parameters

            self._predict_step = _predictor_step()
            self._predict_p = pack_parameters(params)
            self._predict_substeps = config.inner.predict_substeps

    def reset(self, trim) -> None:
        self.inner.reset(trim.u)
        self.outer.reset()
        self.shaper.reset(trim.q[ROLL_PITCH])
        self._cmd = np.array(trim.q[ROLL_PITCH], dtype=float)
        self._k = 0
        self._u_hist[:] = np.asarray(trim.u, dtype=float)[:, None]  # at rest on the trim

    def shaped_attitude(self) -> np.ndarray:
        """The attitude references the shaper holds now (2, 5): phi_d and theta_d with their four
        derivatives [rad, rad/s^k] (a copy; the inner step's phi and theta rows)."""
        return np.array(self.shaper.state, dtype=float)

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, dict]:
        info: dict = {}
        if self.predict_steps:  # the measurement is predict_steps old: carry it to now
            x = predict(
                self._predict_step,
                x,
                self._u_hist,
                self._predict_p,
                self.Ts,
                self._predict_substeps,
            )
        if self._k % self.ratio == 0:
            t0 = time.perf_counter()
            out = self.outer.step(x, reference[REF_PLANAR, :PLANAR_ORDERS], self.inner.u)
            self._cmd, outer_info = outer_output(out, t)  # a user's outer loop, checked
            info["outer"] = {**outer_info, "cmd": self._cmd, "seconds": time.perf_counter() - t0}
        self._k += 1
        fr = self.shaper.state.copy()  # references at t_k; the shaper then advances to t_k+1
        self.shaper.step(self._cmd)
        ref = inner_reference(reference, fr)
        st = self.inner.stats
        before = st.thrust_saturated + st.torque_saturated
        t0 = time.perf_counter()
        u = self.inner.step(x, ref)
        if self.predict_steps:
            self._u_hist = np.column_stack([self._u_hist[:, 1:], u])
        info["inner_seconds"] = time.perf_counter() - t0
        info["saturated"] = st.thrust_saturated + st.torque_saturated > before
        info["attitude_reference"] = (fr[0, 0], fr[1, 0])
        return u, info

    def counters(self) -> dict:
        st = self.inner.stats
        out = {
            "inner_singular_delta": st.singular_delta,
            "inner_nonfinite": st.nonfinite,
            "inner_thrust_saturated_steps": st.thrust_saturated,
            "inner_torque_saturated_steps": st.torque_saturated,
        }
        if hasattr(self.outer, "counters"):
            out.update(self.outer.counters())
        return out
