"""Inner loop (Sec. 5): IOFL with dynamic extension plus a certified discrete mixed H2/Hinf gain.

The controller runs every T_si with zero-order hold. Per step it

1. forms the extended state x_bar = [q1, dq1, f_R, df_R, f_L, df_L] from the measured plant state
   and its own thrust states (f, df), the dynamic extension it integrates itself;
2. evaluates, in one compiled call, h and its Lie derivatives, Delta = L_g L_f^3 h, b = L_f^4 h,
   the error vector e_bar (per output [int e, e, de, d2e, d3e]), v = r^(4) + K e_bar and
   u_bar = Delta^-1 (v - b);
3. guards: a near-singular Delta (|det| of the row-normalised matrix below ``singular_det``) uses a
   damped least-squares solve instead (counted); a non-finite u_bar keeps the previous input
   (counted); nothing non-finite ever leaves the controller;
4. integrates the thrust states over the interval with d2f = u_bar[0:2] held, saturates them to
   the actuator limits (anti-windup: a thrust state at its limit has its rate zeroed, and the
   integral of the error is frozen while any actuator saturates);
5. applies u = [f_R, f_L, tau_alpha_R, tau_alpha_L] with f the mean of the thrust trajectory over
   the interval (the impulse the continuous extension would deliver) and tau = u_bar[2:4].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..model.layout import NS, S_INPUT, S_INTEGRAL, S_THRUST, S_THRUST_RATE, THRUST
from ..model.params import PlantParameters
from .config import InnerConfig
from .guards import require_finite
from .inner_model import N_OUT, InnerModel, compiled_inner
from .lmi import (
    LMIDesignError,
    MixedH2HinfDesign,
    design_mixed_h2_hinf,
    inner_weights,
    pid_chain_error_model,
)

__all__ = ["InnerDesign", "design_inner", "InnerController", "InnerStats", "inner_controller"]


@dataclass(frozen=True)
class InnerDesign:
    """The certified inner gain.

    Attributes
    ----------
    K : ndarray, shape (4, 20)
        Feedback v = r^(4) + K e_bar, e_bar ordered per output [int e, e, de, d2e, d3e].
    lmi : MixedH2HinfDesign
        The LMI solution and its certificate.
    config : InnerConfig
    """

    K: np.ndarray
    lmi: MixedH2HinfDesign
    config: InnerConfig

    def summary(self) -> dict:
        d = self.lmi
        return {
            "h2_bound": float(d.h2_bound),
            "h2": float(d.h2),
            "hinf_bound": float(d.hinf_bound),
            "hinf": float(d.hinf),
            "pole_radius": float(d.spectral_radius),
            "min_pole_real": float(d.min_real_part),
            "epsilon": float(d.epsilon),
            "varpi": float(d.varpi),
            "lmi_seconds": float(d.solve_time),
            "certificate_ok": bool(d.certificate_ok),
            "certificate": {
                k: [float(v), float(b), bool(ok)] for k, (v, b, ok) in d.certificate.items()
            },
        }


def design_inner(config: InnerConfig) -> InnerDesign:
    """Solve (39)-(42) for the 20-state error model discretized at T_si; raises if not certified."""
    A, Bu, Bpi = pid_chain_error_model(N_OUT, 4, config.Ts)
    H, Du, Dpi = inner_weights(config.bandwidths, config.state_weights)
    try:
        lmi = design_mixed_h2_hinf(A, Bu, Bpi, H, Du, Dpi, config.rho, config.epsilon, config.varpi)
    except LMIDesignError as exc:
        if exc.check != "solver_status":
            raise
        raise LMIDesignError(
            f"inner.rho = {config.rho:g}: the mixed H2/Hinf LMIs (39)-(42) are infeasible or "
            f"numerically unsolvable (Clarabel: {exc.value}) with inner.bandwidths = "
            f"{list(config.bandwidths)}, inner.epsilon = {config.epsilon:g}, inner.varpi = "
            f"{config.varpi:g}; raise inner.rho or lower the bandwidths",
            check=exc.check,
            value=exc.value,
            bound=exc.bound,
        ) from None
    K = np.array(lmi.K)
    K.setflags(write=False)
    return InnerDesign(K=K, lmi=lmi, config=config)


@dataclass
class InnerStats:
    """Event counters of the inner controller."""

    steps: int = 0
    singular_delta: int = 0
    nonfinite: int = 0
    thrust_saturated: int = 0
    torque_saturated: int = 0
    compute_seconds: list[float] = field(default_factory=list)


class InnerController:
    """The 12 ms inner controller on the full plant state.

    Parameters
    ----------
    params : PlantParameters
        Nominal parameters (the controller's model; the plant may differ).
    design : InnerDesign
        Certified gain and configuration.
    """

    def __init__(self, params: PlantParameters, design: InnerDesign):
        self.params = params
        self.design = design
        self.cfg = design.config
        self.Ts = self.cfg.Ts
        self.gain = np.asarray(design.K, dtype=float)
        self.constants = np.array(
            [
                self.Ts,
                params.thrust_min,
                params.thrust_max,
                params.tilt_torque_max,
                self.cfg.singular_det,
                self.cfg.singular_damping,
            ]
        )
        self.stats = InnerStats()
        # [f_R, f_L, df_R, df_L, integrals of e (4), the input held (4)]
        self._s = np.zeros(NS)

    @cached_property
    def step_function(self):
        """The compiled inner step (built at its first use, once per process and vehicle: a
        flight of the compiled loop lowers this controller to C and never calls it)."""
        return compiled_inner(self.params, self.cfg.decoupling, "controller")

    @property
    def f(self) -> np.ndarray:
        """Thrust states [f_R, f_L] of the dynamic extension [N]."""
        return self._s[S_THRUST].copy()

    @property
    def df(self) -> np.ndarray:
        """Their rates [N/s]."""
        return self._s[S_THRUST_RATE].copy()

    @property
    def ie(self) -> np.ndarray:
        """Integrals of the output errors (z, phi, theta, psi)."""
        return self._s[S_INTEGRAL].copy()

    @property
    def u(self) -> np.ndarray:
        """The input held since the last step [N, N, N m, N m]."""
        return self._s[S_INPUT].copy()

    @property
    def state(self) -> np.ndarray:
        """The state kept between steps (12,): f_R, f_L, df_R, df_L, the 4 integrals, the input
        held (a copy)."""
        return self._s.copy()

    def step_map(
        self, x: np.ndarray, ref: np.ndarray, s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The inner step as a map, without changing the loop: from the state x (20,), the
        reference (4, 5) (or its 20 entries) and the loop's state s (12,) (:attr:`state`), the
        input u (4,) and the next loop state (12,) (the compiled step :meth:`step` calls)."""
        u, s_next, _ = self.step_function(
            np.asarray(x, dtype=float), np.ravel(ref), np.asarray(s, dtype=float), self.gain,
            self.constants,
        )  # fmt: skip
        return np.asarray(u, dtype=float).ravel(), np.asarray(s_next, dtype=float).ravel()

    def controller_function(self):
        """The CasADi function :attr:`step_function` compiles (what the C library generates)."""
        return InnerModel(self.params, self.cfg.decoupling).controller_function()

    def initial_state(self, u_trim: np.ndarray) -> np.ndarray:
        """The loop's state (12,) at rest on the steady input ``u_trim`` (4,): thrust states
        f = u_trim[THRUST], df = 0, integrals zero, the input held u_trim."""
        u = np.asarray(u_trim, dtype=float)
        return np.concatenate([u[THRUST], np.zeros(2), np.zeros(N_OUT), u])

    def reset(self, u_trim: np.ndarray) -> None:
        """Start from a steady input (e.g. the hover trim): :meth:`initial_state`."""
        self._s = self.initial_state(u_trim)
        self.stats = InnerStats()

    def step(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One inner step: one compiled call
        (:meth:`tiltrotor.control.inner_model.InnerModel.controller_function`).

        Parameters
        ----------
        x : ndarray, shape (20,)
            Measured plant state [q, dq].
        ref : ndarray, shape (4, 5)
            Per output (z, phi, theta, psi) the reference and its first four derivatives.

        Returns
        -------
        ndarray, shape (4,)
            Input [f_R, f_L, tau_alpha_R, tau_alpha_L] to hold over the next T_si (always finite).
        """
        t0 = time.perf_counter()
        st = self.stats
        st.steps += 1
        require_finite("inner loop", x=x, reference=ref)
        u, self._s, flags = self.step_function(x, np.ravel(ref), self._s, self.gain, self.constants)
        if flags.any():
            st.singular_delta += int(flags[0])
            st.nonfinite += int(flags[1])
            st.thrust_saturated += int(flags[2])
            st.torque_saturated += int(flags[3])
        st.compute_seconds.append(time.perf_counter() - t0)
        return u


def inner_controller(params: PlantParameters, design: InnerDesign) -> InnerController:
    """The inner loop of ``design`` on the nominal parameters (what an inner-loop test rig
    flies without naming the class)."""
    return InnerController(params, design)
