"""Outer loop (Sec. 4): the robust tube-based MPC in the heading frame.

Offline (:func:`design_outer`): the polytopic LPV model at the hover trim, the Lyapunov matrix P of
(24)-(25) with its certificate, the vertex gains K_i of (26), and the terminal set Omega of (30)
(maximal robust positively invariant set of the vertex closed loops within E and K_i x in V).

Online (:class:`OuterController`, every T_so): rotate the planar errors into the heading frame of
the measured yaw, form the error state (with the integrals it keeps), interpolate A(zeta), B(zeta)
at the reference acceleration, compute K(zeta) by (26), solve the MPC (tightened by the reachable
sets), apply Upsilon = Upsilon_tr + K(zeta) e_hat + g_0, rotate it back and invert (12) by (13).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..model.dynamics import pack_parameters, symbolic_model
from ..model.params import PlantParameters
from ..native.build import compile_native
from .config import OuterConfig
from .guards import ControllerInputError, require_finite
from .invariant import RPIResult, max_rpi
from .lmi import design_outer_lyapunov, mismatch_gain
from .mpc import MPCSolution, TubeMPC
from .outer_model import (
    OuterLPV,
    build_outer_lpv,
    equivalent_load_angles,
    upsilon_to_attitude,
)
from .polytope import Box, Polytope, SetComputationError

__all__ = [
    "OuterDesign",
    "design_outer",
    "OuterController",
    "OuterStats",
    "constraint_set",
    "ControllerInputError",
    "AttitudeInversion",
]


@dataclass(frozen=True)
class OuterDesign:
    """Offline part of the tube MPC.

    Attributes
    ----------
    config : OuterConfig
    lpv : OuterLPV
    P : ndarray (10, 10)
        Lyapunov matrix / terminal weight.
    K_vertices : ndarray (4, 2, 10)
        Mismatch gains (26) at the vertices.
    lyapunov : object
        The LMI design result (with its certificate).
    omega : RPIResult
        Terminal set (30) with its LP certificate.
    """

    config: OuterConfig
    lpv: OuterLPV
    P: np.ndarray
    K_vertices: np.ndarray
    lyapunov: object
    omega: RPIResult
    q_trim: np.ndarray

    def summary(self) -> dict:
        ly = self.lyapunov
        cl = [self.lpv.A[i] + self.lpv.B[i] @ self.K_vertices[i] for i in range(4)]
        return {
            "trace_P": float(np.trace(self.P)),
            "lmi_certificate_margin": float(ly.lmi_certificate_margin),
            "lmi_certificate_ok": bool(ly.certificate_ok),
            "spectral_radius_max": float(max(np.abs(np.linalg.eigvals(a)).max() for a in cl)),
            "terminal_halfspaces": int(self.omega.polytope.A.shape[0]),
            "terminal_seconds": float(self.omega.time_s),
            "terminal_certified": bool(self.omega.certified),
            "terminal_worst_slack": float(np.max(self.omega.slack)),
            "lmi_seconds": float(getattr(ly, "solve_time", float("nan"))),
            "gamma_eq": self.lpv.gamma_eq.tolist(),
            "vertex_spread_A": float(np.abs(self.lpv.A - self.lpv.A.mean(0)).max()),
        }


def constraint_set(config: OuterConfig, K_list) -> Polytope:
    """X = E intersected with {K_i x in V for every vertex i} (10-D, unbounded directions allowed)."""
    n = 10
    rows, rhs = [], []
    for j, e in enumerate(config.E):
        r = np.zeros(n)
        r[j] = 1.0
        rows += [r, -r]
        rhs += [e, e]
    for K in K_list:
        for j, v in enumerate(config.V):
            rows += [K[j], -K[j]]
            rhs += [v, v]
    return Polytope(np.array(rows), np.array(rhs))


def design_outer(params: PlantParameters, q_trim: np.ndarray, config: OuterConfig) -> OuterDesign:
    """Offline design.

    Raises
    ------
    LMIDesignError
        If the Lyapunov design (24)-(25) fails or its certificate does.
    SetComputationError
        If the terminal set (30) is empty, unbounded or fails its LP certificate.
    """
    lpv = build_outer_lpv(params, q_trim, config.Ts, config.accel_max)
    Q = np.diag(config.Q)
    R = np.diag(config.R)
    ly = design_outer_lyapunov(list(lpv.A), list(lpv.B), Q, R)
    P = np.asarray(ly.P)
    K_v = np.array([mismatch_gain(lpv.A[i], lpv.B[i], P, R) for i in range(4)])
    closed = [lpv.A[i] + lpv.B[i] @ K_v[i] for i in range(4)]
    X = constraint_set(config, K_v)
    omega = max_rpi(closed, Box.symmetric(np.array(config.W)), X, max_iter=config.rpi_max_iter)
    if not omega.certified:
        raise SetComputationError(
            "terminal set (30) not certified: "
            f"invariance slack {omega.worst_slack:.3g}, containment slack "
            f"{omega.containment_slack:.3g}, interior margin {omega.interior_margin:.3g}, "
            f"Chebyshev radius {omega.chebyshev_radius:.3g} (check 'terminal_set')"
        )
    return OuterDesign(
        config=config,
        lpv=lpv,
        P=P,
        K_vertices=K_v,
        lyapunov=ly,
        omega=omega,
        q_trim=np.array(q_trim, dtype=float),
    )


def _n_xy_function(params: PlantParameters) -> ca.Function:
    """(q, dq, u) -> (n_x, n_y, f_z^B): known terms of (11)-(13) from the outer model (8).

    n_xy = [C_q2 dq2 + mu_q2 dq2 + G_q2]_{x,y} - F_xy, with only the outer rates (decoupled model),
    F_xy the inertial x, y components of R_B^I [f_x^B, f_y^B, 0].
    """
    m = symbolic_model()
    pn = ca.DM(pack_parameters(params))
    dq2 = ca.vertcat(m.dq[0], m.dq[1], ca.SX.zeros(6), m.dq[8], m.dq[9])
    r_r, r_l = m.thrust_directions()
    fb = r_r * m.u[0] + r_l * m.u[1]
    Fxy = m.R[0:2, 0:2] @ fb[0:2]
    bias = ca.substitute(m.bias + m.G, m.dq, dq2)[0:2]
    out = ca.substitute(ca.vertcat(bias - Fxy, fb[2]), m.p, pn)
    return ca.Function("outer_known", [m.q, m.dq, m.u], [out])


class AttitudeInversion:
    """Eq. (13): the roll and pitch that realise a desired planar force Upsilon (inertial, [N]).

    ``inversion(ups, x, u)`` -> (phi_d, theta_d, saturated) with the known terms n_x, n_y and
    f_z^B of (11)-(12) evaluated (compiled) at the state x (20,) and the applied input u (4,).
    Any outer loop can use it; the tube MPC does.
    """

    def __init__(self, params: PlantParameters):
        self._known = compile_native(_n_xy_function(params))

    def __call__(self, ups, x, u) -> tuple[float, float, bool]:
        known = self._known(x[:10], x[10:], u)
        return upsilon_to_attitude(ups, known[0:2], known[2], x[5])


@dataclass
class OuterStats:
    steps: int = 0
    qp_status: list[int] = field(default_factory=list)
    fallbacks: int = 0
    zeta_clipped: int = 0
    attitude_saturated: int = 0
    rate_dropped: int = 0
    compute_seconds: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class OuterOutput:
    phi_d: float
    theta_d: float
    upsilon: np.ndarray  # inertial [Upsilon_1, Upsilon_2] [N]
    delta_upsilon: np.ndarray  # heading-frame K e_hat + g_0 (the input constrained to V) [N]
    error: np.ndarray  # (10,) heading-frame error state
    solution: MPCSolution
    K: np.ndarray


class OuterController:
    """The tube MPC outer loop running every T_so.

    Parameters
    ----------
    params : PlantParameters
        Nominal parameters.
    design : OuterDesign
    """

    def __init__(self, params: PlantParameters, design: OuterDesign):
        self.design = design
        cfg = design.config
        self.cfg = cfg
        self.lpv = design.lpv
        self.R = np.diag(cfg.R)
        self.mpc = self._make_mpc(design)
        self.inversion = AttitudeInversion(params)
        self.q_trim = design.q_trim
        self.rope_length = params.rope_length
        self.integral = np.zeros(2)
        self.stats = OuterStats()
        # Steady state under a constant reference acceleration zeta (outer model at hover): the
        # load trails at gamma_eq + S_gamma zeta (about -zeta/g). With load_reference = "hover"
        # the loop counts that natural swing as an error and its gamma gains fight the
        # feed-forward (half of the x tracking error of the paper scenario, issue 9).
        Ac, Bc = self.lpv.Ac.mean(0), self.lpv.Bc.mean(0)
        ss = np.linalg.solve(
            np.hstack([Ac[4:8, 2:4], Bc[4:8]]), np.vstack([np.eye(2), np.zeros((2, 2))])
        )
        self.S_gamma = ss[0:2] if cfg.load_reference == "accelerated" else np.zeros((2, 2))
        self._ups_prev: np.ndarray | None = None  # inertial Upsilon in flight (delay_steps = 1)
        # Previous applied Delta Upsilon (heading frame); at the start the trim is applied (0).
        self._dups_prev = np.zeros(2)

    def _make_mpc(self, design: OuterDesign) -> TubeMPC:
        """The online MPC: the tube MPC of (32)-(34), tightened by W, with the terminal set."""
        om = design.omega.polytope
        return self._mpc(design, design.config.W, om.A, om.b)

    def _mpc(self, design: OuterDesign, W, Omega_A, Omega_b) -> TubeMPC:
        """The design's QP with the disturbance box W and the terminal set {Omega_A x <= b}."""
        cfg = design.config
        return TubeMPC(
            self.lpv.A,
            self.lpv.B,
            np.diag(cfg.Q),
            self.R,
            design.P,
            cfg.E,
            cfg.V,
            W,
            Omega_A,
            Omega_b,
            cfg.Np,
            cfg.Nc,
            cfg.beyond_Nc,
        )

    def _plan(self, iota, x0, rate) -> tuple[MPCSolution, np.ndarray]:
        """The nominal plan and the gain K(zeta) at vertex weights iota."""
        sol, K, _, _ = self.mpc.solve_at(iota, x0, rate)
        return sol, K

    def reset(self) -> None:
        self.integral = np.zeros(2)
        self._ups_prev = None
        self._dups_prev = np.zeros(2)
        self.mpc.reset()
        self.stats = OuterStats()

    def step(self, x: np.ndarray, ref: np.ndarray, u: np.ndarray) -> OuterOutput:
        """One outer step.

        Parameters
        ----------
        x : ndarray (20,)
            Measured plant state.
        ref : ndarray (2, 3)
            [x_tr, dx_tr, d2x_tr] and [y_tr, dy_tr, d2y_tr] (inertial).
        u : ndarray (4,)
            The input currently applied (for f^B in (13)).
        """
        t0 = time.perf_counter()
        require_finite("outer loop", x=x, reference=ref, u=u)
        st = self.stats
        st.steps += 1
        psi = x[5]
        c, s = np.cos(psi), np.sin(psi)
        Rt = np.array([[c, s], [-s, c]])  # inertial -> heading frame
        e_pos = Rt @ (x[0:2] - ref[:, 0])
        e_vel = Rt @ (x[10:12] - ref[:, 1])
        zeta = Rt @ ref[:, 2]
        g_eq = self.lpv.gamma_eq
        gam, dgam = equivalent_load_angles(x[:10], x[10:], self.q_trim, self.rope_length)
        # The integrals are kept in the inertial frame (they reject inertial disturbances) and
        # rotated into the heading frame with the errors; integrating heading-frame errors would
        # turn the accumulated integral with the vehicle at every corner.
        g_ref = g_eq + self.S_gamma @ zeta
        err = np.concatenate([e_pos, gam - g_ref, e_vel, dgam, Rt @ self.integral])
        iota, clipped = self.lpv.weights(zeta)
        st.zeta_clipped += int(clipped)
        if self.cfg.delay_steps:
            # The command issued now is realised one outer step later (smooth-step shaper):
            # predict the error at that time with the outer model and the command in flight.
            A_, B_, _ = self.lpv.at(zeta)
            ups_tr = self.lpv.upsilon_gain @ zeta
            u_fl = ups_tr if self._ups_prev is None else Rt @ self._ups_prev
            err = A_ @ err + B_ @ (u_fl - ups_tr)
        x0 = err if self.cfg.initial_condition == "measured" else np.zeros(10)
        # Rate constraint on the command: the shaper turns each change of Delta Upsilon into an
        # attitude transition of fixed duration whose servo torque grows with its size, so the
        # QP bounds the change per outer step (a fallback is clipped to V only).
        rate = None
        if self.cfg.rate_limit > 0:
            rate = (self._dups_prev, np.full(2, self.cfg.rate_limit))
        sol, K = self._plan(iota, x0, rate)
        st.qp_status.append(sol.status)
        st.fallbacks += int(bool(sol.fallback))
        st.rate_dropped += int(self.mpc.rate_dropped)
        e_hat = err - sol.x_nom_now
        d_ups = K @ e_hat + sol.g[0]
        # The MPC keeps g in V minus K R; a fallback (K e alone) must respect V as well.
        V = np.asarray(self.cfg.V)
        d_ups = np.clip(d_ups, -V, V)
        if self.cfg.rate_limit > 0 and (sol.fallback or self.mpc.rate_dropped):
            # a fallback, or a plan found only without the rate rows, respects the rate limit
            # too: no command jump the inner loop cannot fly
            lim = self.cfg.rate_limit
            d_ups = np.clip(d_ups, self._dups_prev - lim, self._dups_prev + lim)
        self._dups_prev = d_ups
        ups_h = self.lpv.upsilon_gain @ zeta + d_ups
        ups = Rt.T @ ups_h
        self._ups_prev = ups
        phi_d, theta_d, sat = self.inversion(ups, x, u)
        lim = self.cfg.tilt_max  # the inner loop is only asked for attitudes it can fly
        if abs(phi_d) > lim or abs(theta_d) > lim:
            phi_d, theta_d, sat = min(max(phi_d, -lim), lim), min(max(theta_d, -lim), lim), True
        require_finite("outer loop output", phi_d=phi_d, theta_d=theta_d, upsilon=ups)
        st.attitude_saturated += int(sat)
        self.integral = self.integral + self.lpv.Ts * (x[0:2] - ref[:, 0])
        st.compute_seconds.append(time.perf_counter() - t0)
        return OuterOutput(phi_d, theta_d, ups, d_ups, err, sol, K)
