"""Decoupled inner model (7)/(10) and its input-output linearization with dynamic extension (36).

The inner model is derived from the plant's symbolic model by the selection matrix I_q1 and the
decoupling assumptions A1-A4 of Sec. 3, never retyped. Two readings are offered
(``decoupling`` in the controller config):

``"coupled"`` (default)
    The q1 rows of the full forward dynamics M'^-1 (B u - C dq - G) with the outer coordinates
    q2 = [x, y, gamma_1, gamma_2] as measured, frozen parameters (d q2 = 0) and A3 applied
    (m23 = m24 = 0). The attitude then "sees" the effective inertia with the outer coordinates free.
    This matters: the literal selection keeps the load rigidly attached in J (m4 S(d4)'S(d4) with a
    1 m rope), which overestimates the pitch inertia about 23x and the roll inertia about 4x
    compared with the Schur complement M11 - M12 M22^-1 M21 (see the closing note of issue 3).
``"literal"``
    M_q1 = I_q1 M I_q1' with A1 (z-eta block zero) and A3 (eta-alpha blocks zero), G_q1 = I_q1 G,
    B_q1 = I_q1 B, velocity products with d q2 = 0: eq. (7) as printed.
``"reaction"``
    "coupled" without A3 in the mass matrix: a servo torque also accelerates the body
    (theta'' = -609 tau at hover on the paper's vehicle, which A3 drops). tau then reaches the
    attitude's second derivative, so the outputs are the locked attitudes
    h = [z, phi, theta, psi] + C (alpha - alpha_trim), C = -Minv[h, alpha] Minv[alpha, alpha]^-1
    (the combination the torque does not accelerate; C_theta = 0.106 per rotor), which have
    relative degree 4 again. At the trim the references are the body's; elsewhere the body's
    attitude differs from its reference by -C (alpha - alpha_trim).

In both readings the z and attitude rows use velocity products with d alpha = 0 (A3: the tilt
rates do not act on the attitude), which makes every output's relative degree exactly 4 with the
extended state x_bar = [q1, dq1, f_R, df_R, f_L, df_L] and input u_bar = [d2f_R, d2f_L,
tau_alpha_R, tau_alpha_L].

The compiled function evaluates, in one call, the output derivatives h, L_f h, L_f^2 h, L_f^3 h,
the decoupling matrix Delta = L_g L_f^3 h, b = L_f^4 h, the error vector, the linear law v and the
linearizing input u_bar = Delta^-1 (v - b).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from ..build.compiler import compile_functions, compile_native, dense_function
from ..model.dynamics import cholesky_solve, pack_parameters, symbolic_model
from ..model.layout import (
    ALPHA_L,
    ALPHA_R,
    ATTITUDE,
    INNER_OUTPUTS,
    INNER_Q,
    LOAD,
    N_Q1,
    N_XBAR,
    NQ,
    NS,
    NU,
    NX,
    OUT_ATTITUDE,
    OUT_Z,
    POSE,
    Q1,
    Q_NAMES,
    REF_ORDERS,
    S_INPUT,
    S_INTEGRAL,
    S_THRUST,
    S_THRUST_RATE,
    TILT,
    TILT_TORQUE,
    Z,
    rate,
)
from ..model.params import PlantParameters
from ..model.plant import Plant

__all__ = [
    "N_OUT",
    "OUTPUT_NAMES",
    "DECOUPLINGS",
    "InnerModel",
    "extended_state",
]

OUTPUT_NAMES = Q_NAMES[INNER_OUTPUTS]  # z, phi, theta, psi
N_OUT = len(OUTPUT_NAMES)
N_DERIV = REF_ORDERS  # per output: integral of e, e, de, d2e, d3e (and r, ..., d4r)
DECOUPLINGS = ("coupled", "literal", "full", "reaction")
_N_THRUST = N_XBAR - 2 * N_Q1  # the dynamic extension [f_R, df_R, f_L, df_L]
# within q1 (and dq1): the outputs h = [z, phi, theta, psi], then the tilts
_Q1_H = slice(INNER_OUTPUTS.start - Z, INNER_OUTPUTS.stop - Z)
_Q1_TILT = slice(TILT.start - Z, TILT.stop - Z)


def n_xbar(decoupling: str) -> int:
    """Size of the extended state: 16 for the decoupled readings, 24 for "full"."""
    return NX + _N_THRUST if decoupling == "full" else N_XBAR


def _measured(decoupling: str) -> list[int]:
    """The entries of the plant state x in x_bar: [q1, dq1], or all of x for "full"."""
    return list(range(NX)) if decoupling == "full" else list(Q1) + list(rate(Q1))


def extended_state(
    x: np.ndarray, f: np.ndarray, df: np.ndarray, decoupling: str = "coupled"
) -> np.ndarray:
    """x_bar = [q1, dq1, f_R, df_R, f_L, df_L] (or [q, dq, ...] for "full") from the plant state."""
    thrust = [f[0], df[0], f[1], df[1]]
    return np.concatenate([x[_measured(decoupling)], thrust])


class InnerModel:
    """Symbolic decoupled inner model with numeric (nominal) parameters.

    Parameters
    ----------
    params : PlantParameters
        Parameters the controller believes in (the nominal ones).
    decoupling : {"coupled", "literal", "full", "reaction"}
        Reading of the decoupled model (module docstring).

    Attributes
    ----------
    xbar, w : casadi.SX
        Extended state (16,) and exogenous measured load angles [gamma_1, gamma_2] (2,).
    f_bar : casadi.SX, shape (16,)
        Drift of (36).
    g_bar : casadi.SX, shape (16, 4)
        Input vector fields of (36).
    lie : list of casadi.SX
        [h, L_f h, L_f^2 h, L_f^3 h, L_f^4 h], each (4,).
    Delta : casadi.SX, shape (4, 4)
        Decoupling matrix L_g L_f^3 h.
    """

    def __init__(self, params: PlantParameters, decoupling: str = "coupled"):
        if decoupling not in DECOUPLINGS:
            raise ValueError(f"decoupling: expected one of {DECOUPLINGS}, got {decoupling!r}")
        self.params = params
        self.decoupling = decoupling
        m = symbolic_model()
        pn = ca.DM(pack_parameters(params))
        full = decoupling == "full"
        nq = NQ if full else N_Q1
        first = 0 if full else Z  # the coordinate of q that x_bar starts with
        xb = ca.SX.sym("xbar", 2 * nq + _N_THRUST)
        w = ca.SX.sym("gamma", 2)
        zero = ca.SX(0)
        if full:
            # IOFL on the whole model: the outer coordinates evolve with their own dynamics.
            q, dq_full = xb[0:nq], xb[nq : 2 * nq]
            q1, dq1 = q[INNER_Q], dq_full[INNER_Q]
            dq_h = ca.vertcat(dq_full[POSE], zero, zero, dq_full[LOAD])  # d alpha = 0 (A3)
        else:
            q1, dq1 = xb[0:nq], xb[nq : 2 * nq]
            q = ca.vertcat(zero, zero, q1, w[0], w[1])  # [x, y, q1, gamma_1, gamma_2]
            dq_full = ca.vertcat(zero, zero, dq1, zero, zero)  # decoupling: d q2 = 0
            # and d alpha = 0 (A3)
            dq_h = ca.vertcat(zero, zero, dq1[_Q1_H], zero, zero, zero, zero)
        k0 = 2 * nq
        f_r, df_r, f_l, df_l = xb[k0], xb[k0 + 1], xb[k0 + 2], xb[k0 + 3]

        def at(expr, dq, u):
            e = ca.substitute(expr, m.p, pn)
            return ca.substitute(
                e, ca.vertcat(m.q, m.dq, m.u, m.d), ca.vertcat(q, dq, u, ca.SX.zeros(m.d.numel()))
            )

        u_f = ca.vertcat(f_r, f_l, 0, 0)
        M = at(m.M, dq_full, u_f)
        rhs_h = at(m.B @ m.u - m.bias - m.G, dq_h, u_f)
        locked = None
        if decoupling == "reaction":
            # The tilt reaction kept (no A3 in the mass matrix): a servo torque accelerates the
            # body too. Rows of z, phi, theta, psi, alpha from the full forward dynamics, with the
            # tilt rows' own velocity products; the output is the locked attitude
            # h = q1[0:4] + C (alpha - alpha_trim) with C = -Minv[h, alpha] Minv[alpha, alpha]^-1
            # frozen in the derivatives and evaluated at the measured configuration, so that tau
            # does not reach d2h (relative degree 4 again).
            rhs = ca.vertcat(
                rhs_h[POSE], at(m.B @ m.u - m.bias - m.G, dq_full, u_f)[TILT], rhs_h[LOAD]
            )
            acc = cholesky_solve(M, rhs)
            a_h = acc[INNER_OUTPUTS]
            a_alpha_full = acc[TILT]
            e_alpha = ca.SX.zeros(NQ, 2)
            e_alpha[ALPHA_R, 0] = 1
            e_alpha[ALPHA_L, 1] = 1
            g_tau = ca.horzcat(*[cholesky_solve(M, e_alpha[:, k]) for k in (0, 1)])
            c_expr = -g_tau[INNER_OUTPUTS, :] @ ca.inv(g_tau[TILT, :])
            c_sym = ca.SX.sym("C", N_OUT, 2)
            locked = (c_sym, c_expr)
        elif decoupling in ("coupled", "full"):
            M[ATTITUDE, TILT] = 0  # A3
            M[TILT, ATTITUDE] = 0
            acc = cholesky_solve(M, rhs_h)
            a_h = acc[INNER_OUTPUTS]
        else:
            Mh = M[INNER_OUTPUTS, INNER_OUTPUTS]
            Mh[OUT_Z, OUT_ATTITUDE] = 0  # A1
            Mh[OUT_ATTITUDE, OUT_Z] = 0
            a_h = cholesky_solve(Mh, rhs_h[INNER_OUTPUTS])
        # Tilt rows: own inertia j' I_i j, full velocity products (with d q2 = 0), torque input.
        m_alpha = ca.diag(M[TILT, TILT])
        a_alpha = at(-(m.bias + m.G)[TILT], dq_full, u_f) / m_alpha
        self.xbar, self.w = xb, w
        if locked is not None:
            a_alpha = a_alpha_full
        if full:
            ddq = ca.vertcat(acc[POSE], a_alpha, acc[LOAD])
            self.f_bar = ca.vertcat(dq_full, ddq, df_r, 0, df_l, 0)
        else:
            self.f_bar = ca.vertcat(dq1, a_h, a_alpha, df_r, 0, df_l, 0)
        # the rows of x_bar the servo torques enter: d alpha, and d h with the tilt reaction
        i_alpha = (nq + ALPHA_R - first, nq + ALPHA_L - first)
        d_h = slice(nq + _Q1_H.start, nq + _Q1_H.stop)
        g = ca.SX.zeros(xb.shape[0], NU)
        g[k0 + 1, 0] = 1
        g[k0 + 3, 1] = 1
        if locked is not None:
            g[d_h, TILT_TORQUE] = g_tau[INNER_OUTPUTS, :]
            g[i_alpha[0] : i_alpha[1] + 1, TILT_TORQUE] = g_tau[TILT, :]
        else:
            g[i_alpha[0], TILT_TORQUE.start] = 1 / m_alpha[0]
            g[i_alpha[1], TILT_TORQUE.start + 1] = 1 / m_alpha[1]
        self.g_bar = g
        if locked is not None:
            # zero at the hover trim, whose tilt is not zero (alpha = 0.041 rad on the paper's
            # vehicle): the attitude references stay those of the body there
            alpha0 = Plant(params).trim().q[TILT]
            lie = [q1[_Q1_H] + locked[0] @ (q1[_Q1_TILT] - ca.DM(alpha0))]
        else:
            lie = [q1[_Q1_H]]
        for _ in range(4):
            lie.append(ca.jtimes(lie[-1], xb, self.f_bar))
        Delta = ca.jtimes(lie[3], xb, g)
        if locked is not None:
            # C frozen in the derivatives, then evaluated where the model is
            c_sym, c_expr = locked
            lie = [ca.substitute(e, c_sym, c_expr) for e in lie]
            Delta = ca.substitute(Delta, c_sym, c_expr)
        self.lie = lie
        self.Delta = Delta

    def lie_function(self) -> ca.Function:
        """CasADi function (xbar, gamma) -> (L_g L_f^k h for k = 0..3 stacked (4, 16), Delta, b)."""
        lg = ca.horzcat(*[ca.jtimes(self.lie[k], self.xbar, self.g_bar) for k in range(4)])
        return ca.Function(
            "inner_lie",
            [self.xbar, self.w],
            [lg, self.Delta, self.lie[4], ca.vertcat(*self.lie[:4])],
            ["xbar", "gamma"],
            ["LgLf", "Delta", "b", "y"],
        )

    def xbar_dot(self) -> ca.Function:
        """(xbar, gamma, u_bar) -> f_bar + g_bar u_bar, the extended decoupled model."""
        ub = ca.SX.sym("ubar", 4)
        return ca.Function(
            "inner_xbar_dot", [self.xbar, self.w, ub], [self.f_bar + self.g_bar @ ub]
        )

    def step_function(self) -> ca.Function:
        """The fused per-step function of the inner controller.

        Inputs: xbar (16), gamma (2), ref (20: per output [r, dr, d2r, d3r, d4r]), ie (4: integrals
        of e), K (4x20 feedback gain on e_bar ordered per output [ie, e, de, d2e, d3e]).
        Outputs: u_bar (4) = Delta^-1 (d4r + K e_bar - b), e_bar (20), Delta (4x4), b (4),
        det_n (1): determinant of Delta with columns, then rows, normalised to unit 2-norm
        (|det_n| <= 1; small means near singular whatever the units).
        """
        ref = ca.SX.sym("ref", N_OUT * N_DERIV)
        ie = ca.SX.sym("ie", N_OUT)
        K = ca.SX.sym("K", N_OUT, N_OUT * N_DERIV)
        R = ca.reshape(ref, N_DERIV, N_OUT)  # column j: output j's [r, dr, d2r, d3r, d4r]
        e_cols = []
        for j in range(N_OUT):
            e_cols.append(ie[j])
            for k in range(4):
                e_cols.append(self.lie[k][j] - R[k, j])
        e_bar = ca.vertcat(*e_cols)
        v = R[4, :].T + K @ e_bar
        D = self.Delta
        u_bar = ca.solve(D, v - self.lie[4])
        # Equilibrate columns (inputs of very different units), then rows, before the determinant.
        Dc = D / ca.repmat(ca.sqrt(ca.sum1(D * D)), N_OUT, 1)
        Dn = Dc / ca.repmat(ca.sqrt(ca.sum2(Dc * Dc)), 1, N_OUT)
        det_n = ca.det(Dn)
        return ca.Function(
            "inner_step",
            [self.xbar, self.w, ref, ie, K],
            [u_bar, e_bar, D, self.lie[4], det_n],
            ["xbar", "gamma", "ref", "ie", "K"],
            ["u_bar", "e_bar", "Delta", "b", "det_n"],
        )

    def controller_function(self) -> ca.Function:
        """The whole inner-controller step of :class:`tiltrotor.control.inner.InnerController`
        as one function: IOFL law, singular-Delta fallback, thrust-state integration with
        saturation and anti-windup, torque limits and the integral update.

        Inputs: x (20, the measured plant state), ref (20), s (12: f_R, f_L, df_R, df_L, the 4
        integrals, the previous input u), K (4x20), c (6: T_si [s], thrust_min, thrust_max [N],
        tilt_torque_max [N m], singular_det, singular_damping).
        Outputs: u (4, the input to hold), s (12, the next state), flags (4: singular Delta,
        non-finite law, thrust state saturated, torque saturated; 1 or 0).
        A non-finite law keeps the previous input and state.
        """
        x = ca.SX.sym("x", NX)
        s = ca.SX.sym("s", NS)
        c = ca.SX.sym("c", 6)
        T, lo, hi, tmax, sdet, damp = (c[k] for k in range(6))
        step = self.step_function()
        ref = ca.SX.sym("ref", N_OUT * N_DERIV)
        K = ca.SX.sym("K", N_OUT, N_OUT * N_DERIV)
        meas = _measured(self.decoupling)
        f, df, ie, u_prev = s[S_THRUST], s[S_THRUST_RATE], s[S_INTEGRAL], s[S_INPUT]
        xb = ca.vertcat(x[meas], f[0], df[0], f[1], df[1])
        u_bar, e_bar, D, b, det_n = step(xb, x[LOAD], ref, ie, K)
        singular = ca.logic_not(ca.fabs(det_n) > sdet)  # NaN counts as singular too
        v = ca.reshape(ref, N_DERIV, N_OUT)[4, :].T + K @ e_bar
        lam = damp * ca.sumsqr(D)
        damped = ca.solve(D.T @ D + lam * ca.SX.eye(4), D.T @ (v - b))
        u_bar = ca.if_else(singular, damped, u_bar)
        finite = ca.SX(1)
        for k in range(4):
            finite = ca.logic_and(finite, u_bar[k] - u_bar[k] == 0)  # false for NaN and inf
        f_out, f_new, df_new, clamped, thrust_sat = [], [], [], ca.SX(0), ca.SX(0)
        for i in (0, 1):
            a = u_bar[i]
            f_mean = f[i] + df[i] * (T / 2) + a * (T * T / 6)
            fn = f[i] + df[i] * T + a * (T * T / 2)
            dfn = df[i] + a * T
            sat = ca.logic_or(fn < lo, fn > hi)  # at its limit: its rate stops (anti-windup)
            fn = ca.if_else(sat, ca.fmin(ca.fmax(fn, lo), hi), fn)
            dfn = ca.if_else(sat, 0, dfn)
            fa = ca.fmin(ca.fmax(f_mean, lo), hi)
            clamped = ca.logic_or(ca.logic_or(clamped, sat), fa != f_mean)
            thrust_sat = ca.logic_or(thrust_sat, sat)
            f_out.append(fa)
            f_new.append(fn)
            df_new.append(dfn)
        torque_sat = ca.logic_or(ca.fabs(u_bar[2]) > tmax, ca.fabs(u_bar[3]) > tmax)
        tau = [ca.fmin(ca.fmax(u_bar[k], -tmax), tmax) for k in (2, 3)]
        clamped = ca.logic_or(clamped, torque_sat)
        e4 = K @ e_bar
        ie_step = (
            e_bar[1::N_DERIV] * T
            + e_bar[2::N_DERIV] * (T**2 / 2)
            + e_bar[3::N_DERIV] * (T**3 / 6)
            + e_bar[4::N_DERIV] * (T**4 / 24)
            + e4 * (T**5 / 120)
        )
        ie_new = ca.if_else(clamped, ie, ie + ie_step)  # integrate only with no actuator at a limit
        u_new = ca.vertcat(f_out[0], f_out[1], tau[0], tau[1])
        s_new = ca.vertcat(f_new[0], f_new[1], df_new[0], df_new[1], ie_new, u_new)
        u_out = ca.if_else(finite, u_new, u_prev)
        s_out = ca.if_else(finite, s_new, s)
        flags = ca.vertcat(
            singular,
            ca.logic_not(finite),
            ca.if_else(finite, thrust_sat, 0),
            ca.if_else(finite, torque_sat, 0),
        )
        return ca.Function(
            "inner_controller",
            [x, ref, s, K, c],
            [u_out, s_out, flags],
            ["x", "ref", "s", "K", "c"],
            ["u", "s_next", "flags"],
        )


#: The generated file of the inner step and the step's name in it: the C library's
#: (:func:`~tiltrotor.native.sources.cascade_sources`) and the Python controller's, one object.
INNER_STEM, INNER_FUNCTION = "tr_gen_inner", "tr_inner"


def compile_controller(fun: ca.Function):
    """The inner step ``fun`` compiled as the C library compiles it (:data:`INNER_STEM`: the
    same generated text, so the Python controller and the library share one object file, a
    large one for the full model; CasADi's virtual machine without a C compiler)."""
    return compile_functions(INNER_STEM, [dense_function(fun, INNER_FUNCTION)])[0]


@cache
def _compiled(params: PlantParameters, decoupling: str, which: str):
    model = InnerModel(params, decoupling)
    fun = {
        "step": model.step_function,
        "lie": model.lie_function,
        "xdot": model.xbar_dot,
        "controller": model.controller_function,
    }[which]
    # the Lie derivatives and the model's drift serve analysis and tests, not flight: compiled
    # without optimisation (the full model's are large: seconds instead of half a minute)
    if which == "controller":
        return compile_controller(fun())
    return compile_native(fun(), optimize="-O0" if which in ("lie", "xdot") else None)


def compiled_inner(params: PlantParameters, decoupling: str, which: str = "step"):
    """Compiled (cached on disk and in memory) inner-model function: 'step', 'lie' or 'xdot'."""
    return _compiled(params, decoupling, which)
