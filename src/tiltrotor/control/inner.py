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

import numpy as np

from ..model.params import PlantParameters
from .config import InnerConfig
from .guards import require_finite
from .inner_model import N_OUT, Q1, compiled_inner
from .lmi import (
    LMIDesignError,
    MixedH2HinfDesign,
    design_mixed_h2_hinf,
    inner_weights,
    pid_chain_error_model,
)

__all__ = ["InnerDesign", "design_inner", "InnerController", "InnerStats"]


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
        self._step = compiled_inner(params, self.cfg.decoupling, "step")
        self._K = np.asarray(design.K, dtype=float)
        self.f_lim = (params.thrust_min, params.thrust_max)
        self.tau_max = params.tilt_torque_max
        self.stats = InnerStats()
        self.f = np.zeros(2)
        self.df = np.zeros(2)
        self.ie = np.zeros(N_OUT)
        self.u = np.zeros(4)
        self.last_e = np.zeros(5 * N_OUT)
        self.last_delta = np.eye(4)
        # Measured part of x_bar: q1, dq1 (decoupled readings) or q, dq ("full").
        if self.cfg.decoupling == "full":
            self._meas_idx = np.arange(20)
        else:
            self._meas_idx = np.array(list(Q1) + [10 + i for i in Q1])
        self._n_meas = self._meas_idx.size
        self._xbar = np.zeros(self._n_meas + 4)

    def reset(self, u_trim: np.ndarray) -> None:
        """Start from a steady input (e.g. the hover trim): thrust states f = u_trim[0:2], df = 0."""
        self.f = np.array(u_trim[0:2], dtype=float)
        self.df = np.zeros(2)
        self.ie = np.zeros(N_OUT)
        self.u = np.array(u_trim, dtype=float)
        self.stats = InnerStats()

    def step(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One inner step.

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
        xb = self._xbar
        xb[: self._n_meas] = x[self._meas_idx]
        f, df = self.f, self.df
        xb[self._n_meas :] = (f[0], df[0], f[1], df[1])
        u_bar, e_bar, delta, b, det_n = self._step(xb, x[8:10], ref.ravel(), self.ie, self._K)
        if not abs(det_n[0]) > self.cfg.singular_det:
            st.singular_delta += 1
            v = np.asarray(ref)[:, 4] + self._K @ e_bar
            lam = self.cfg.singular_damping * float(np.sum(delta * delta))
            u_bar = np.linalg.solve(delta.T @ delta + lam * np.eye(4), delta.T @ (v - b))
        if not np.isfinite(u_bar).all():
            st.nonfinite += 1
            st.compute_seconds.append(time.perf_counter() - t0)
            return self.u.copy()
        # Two thrust channels: plain floats are several times cheaper than 2-element arrays.
        T = self.Ts
        lo, hi = self.f_lim
        tmax = self.tau_max
        clamped = thrust_sat = False
        f_out, f_new, df_new = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        for i in (0, 1):
            a = float(u_bar[i])
            f_mean = f[i] + df[i] * (T / 2) + a * (T * T / 6)
            fn = f[i] + df[i] * T + a * (T * T / 2)
            dfn = df[i] + a * T
            if fn < lo or fn > hi:  # thrust state at its limit: stop its rate (anti-windup)
                thrust_sat = True
                fn = min(max(fn, lo), hi)
                dfn = 0.0
            fa = min(max(f_mean, lo), hi)
            clamped = clamped or thrust_sat or fa != f_mean
            f_out[i], f_new[i], df_new[i] = fa, fn, dfn
        if thrust_sat:
            st.thrust_saturated += 1
        tau0, tau1 = float(u_bar[2]), float(u_bar[3])
        if abs(tau0) > tmax or abs(tau1) > tmax:
            st.torque_saturated += 1
            clamped = True
            tau0 = min(max(tau0, -tmax), tmax)
            tau1 = min(max(tau1, -tmax), tmax)
        if not clamped:  # anti-windup: integrate only while no actuator is at a limit
            # Exact zero-order-hold increment of the integral state, as in the certified model
            # (38): int e grows by T e + T^2/2 de + T^3/6 d2e + T^4/24 d3e + T^5/120 e^(4).
            e4 = self._K @ e_bar
            self.ie = self.ie + (
                e_bar[1::5] * T
                + e_bar[2::5] * (T**2 / 2)
                + e_bar[3::5] * (T**3 / 6)
                + e_bar[4::5] * (T**4 / 24)
                + e4 * (T**5 / 120)
            )
        self.f = np.array(f_new)
        self.df = np.array(df_new)
        self.u = np.array([f_out[0], f_out[1], tau0, tau1])
        self.last_e = e_bar
        self.last_delta = delta
        st.compute_seconds.append(time.perf_counter() - t0)
        return self.u.copy()
