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
from .inner_model import N_OUT, compiled_inner, extended_state
from .lmi import MixedH2HinfDesign, design_mixed_h2_hinf, inner_weights, pid_chain_error_model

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
    lmi = design_mixed_h2_hinf(A, Bu, Bpi, H, Du, Dpi, config.rho, config.epsilon, config.varpi)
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
        if not np.isfinite(x).all():
            raise ValueError(f"inner loop: non-finite measurement x={x}")
        xb = extended_state(x, self.f, self.df, self.cfg.decoupling)
        gamma = x[8:10]
        u_bar, e_bar, delta, b, det_n = self._step(xb, gamma, ref.ravel(), self.ie, self._K)
        if not abs(det_n) > self.cfg.singular_det:
            st.singular_delta += 1
            v = np.asarray(ref)[:, 4] + self._K @ e_bar
            lam = self.cfg.singular_damping * float(np.sum(delta * delta))
            u_bar = np.linalg.solve(delta.T @ delta + lam * np.eye(4), delta.T @ (v - b))
        if not np.isfinite(u_bar).all():
            st.nonfinite += 1
            st.compute_seconds.append(time.perf_counter() - t0)
            return self.u.copy()
        T = self.Ts
        acc = u_bar[0:2]
        f_mean = self.f + self.df * (T / 2) + acc * (T * T / 6)
        f_next = self.f + self.df * T + acc * (T * T / 2)
        df_next = self.df + acc * T
        lo, hi = self.f_lim
        sat = (f_next < lo) | (f_next > hi)
        if sat.any():
            st.thrust_saturated += 1
            f_next = np.clip(f_next, lo, hi)
            df_next = np.where(sat, 0.0, df_next)
        f_applied = np.clip(f_mean, lo, hi)
        tau = u_bar[2:4]
        tsat = np.abs(tau) > self.tau_max
        if tsat.any():
            st.torque_saturated += 1
            tau = np.clip(tau, -self.tau_max, self.tau_max)
        if not (sat.any() or tsat.any() or (f_applied != f_mean).any()):
            self.ie = self.ie + e_bar[1::5] * T
        self.f, self.df = f_next, df_next
        self.u = np.array([f_applied[0], f_applied[1], tau[0], tau[1]])
        self.last_e = e_bar
        self.last_delta = delta
        st.compute_seconds.append(time.perf_counter() - t0)
        return self.u.copy()
