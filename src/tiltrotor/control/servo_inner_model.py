"""Inner model for position-controlled tilt servos and rotor lag (issue 31).

Derived from the plant's symbolic model (:func:`tiltrotor.model.dynamics.symbolic_model`), never
retyped, as :mod:`tiltrotor.control.inner_model` is. The controller's model:

- the tilt joints are driven by the servo law alpha'' = kv (kp (alpha_c - alpha) - alpha') (the
  servo realises that acceleration; its torque's reaction acts on the body), so the body rows
  follow from the Euler-Lagrange equations with the tilt accelerations prescribed,
  acc_b = M_bb^-1 (rhs0_b - M_b,alpha alpha'');
- the outer coordinates q2 = [x, y, gamma_1, gamma_2] are measured, frozen parameters (d q2 = 0:
  the "coupled" reading's effective inertia) and the body rows' velocity products take
  d alpha = 0 (A3);
- the rotor thrust lags its command, f' = (f_c - f) / rotor_tau, and the command carries one
  integrator of dynamic extension, f_c' = u_f; f (not measured) is the controller's own estimate,
  its exact discrete lag driven by the command it applies. A vehicle with instantaneous
  thrust keeps the paper's extension instead, f'' = u_f, and x_bar[14:16] are the thrust rates.

The outputs are the locked attitudes h = [z, phi, theta, psi] + C (alpha - alpha_trim), with
C = (M_bb^-1 M_b,alpha)[z, phi, theta, psi] frozen in the derivatives: the servo's reaction then
cancels from h'' exactly, and every output has relative degree 4 in u_bar = [u_f_R, u_f_L,
alpha_c_R, alpha_c_L]: h'''' = b + Delta u_bar. Extended state x_bar = [q1, dq1, f_R, f_L,
f_c_R, f_c_L] (16).

The law u_bar = Delta^-1 (r'''' + K e_bar - b) is the paper's; K comes from
:func:`tiltrotor.control.lmi.actuated.design_actuated_inner` on the error model that keeps the
actuators' own dynamics (:meth:`ServoInnerModel.natural_dynamics`), because the loop holds
alpha_c, not v, over the sampling period.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.dynamics import pack_parameters, symbolic_model
from ..model.layout import LOAD, NQ, NS, NX, S_INPUT, S_INTEGRAL, S_THRUST, S_THRUST_RATE
from ..model.params import PlantParameters, PositionServo
from ..model.plant import Plant
from .inner_model import N_DERIV, N_OUT, Q1

__all__ = ["ServoActuatorModel", "ServoInnerModel", "natural_dynamics", "rest_state"]

BODY = (0, 1, 2, 3, 4, 5, 8, 9)  # every coordinate but the tilts
TILT = (6, 7)


@dataclass(frozen=True)
class ServoActuatorModel:
    """The actuators the controller believes in.

    Attributes
    ----------
    kp : float
        Servo position gain [1/s] (first-order servo: 1 / tau).
    kv : float
        Servo velocity-loop gain [1/s] (1 / velocity_tau).
    rotor_tau : float or None
        Rotor lag time constant [s] (> 0); None: instantaneous thrust (the paper's rotors, with
        the paper's dynamic extension d2f = u_f).
    """

    kp: float
    kv: float
    rotor_tau: float | None

    def __post_init__(self):
        if not (self.kp > 0 and self.kv > 0 and (self.rotor_tau is None or self.rotor_tau > 0)):
            raise ValueError("kp, kv and rotor_tau must be > 0")

    @classmethod
    def of(cls, params: PlantParameters) -> ServoActuatorModel:
        """The actuators of a vehicle with position servos: the servo law's gains, and one
        rotor time constant, the mean of the rising and falling ones (a linear model has no
        direction; the vehicle's 30 / 50 ms give 40 ms), or None for instantaneous thrust."""
        if not isinstance(params.tilt, PositionServo):
            raise ValueError("the vehicle's tilt servos are not position servos")
        kp, kv = params.tilt.response.gains()
        r = params.rotor
        return cls(kp, kv, 0.5 * (r.tau_up + r.tau_down) if r.lagged else None)


def natural_dynamics(a: ServoActuatorModel) -> np.ndarray:
    """Lambda (4, 5): what the actuators contribute by themselves to each output's e'''' in
    [int e, e, de, d2e, d3e], for the error model of
    :func:`~tiltrotor.control.lmi.actuated.actuated_chain_error_model`: the thrust-driven z and
    phi get the rotor lag's -d3e / rotor_tau (nothing without a lag), the tilt-driven theta and
    psi the servo's -kv kp d2e - kv d3e (exact at hover, where Delta pairs them so)."""
    lam = np.zeros((N_OUT, N_DERIV))
    if a.rotor_tau is not None:
        lam[0, 4] = lam[1, 4] = -1.0 / a.rotor_tau
    lam[2, 3] = lam[3, 3] = -a.kv * a.kp
    lam[2, 4] = lam[3, 4] = -a.kv
    return lam


def rest_state(a: ServoActuatorModel, thrust: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The loop's state (12,) at rest on the thrusts ``thrust`` (2,) [N] with the tilts at
    ``angles`` (2,) [rad]: estimate and command equal to it (without a lag: thrust rates zero),
    integrals zero, the input held [thrust, angles]."""
    t = np.asarray(thrust, dtype=float)
    second = np.zeros(2) if a.rotor_tau is None else t
    return np.concatenate([t, second, np.zeros(N_OUT), t, np.asarray(angles, dtype=float)])


class ServoInnerModel:
    """Symbolic inner model for position servos with numeric (nominal) parameters.

    Parameters
    ----------
    params : PlantParameters
        The controller's (nominal) parameters.
    actuators : ServoActuatorModel

    Attributes
    ----------
    xbar, w : casadi.SX
        Extended state (16,) and the measured load angles (2,).
    f_bar, g_bar : casadi.SX
        Drift (16,) and input fields (16, 4) of the extended model.
    lie : list of casadi.SX
        [h, L_f h, L_f^2 h, L_f^3 h, L_f^4 h], each (4,).
    Delta : casadi.SX, shape (4, 4)
    """

    def __init__(self, params: PlantParameters, actuators: ServoActuatorModel):
        self.params, self.actuators = params, actuators
        m = symbolic_model()
        pn = ca.DM(pack_parameters(params))
        xb = ca.SX.sym("xbar", 16)
        w = ca.SX.sym("gamma", 2)
        zero = ca.SX(0)
        q1, dq1, f, f_c = xb[0:6], xb[6:12], xb[12:14], xb[14:16]
        q = ca.vertcat(zero, zero, q1, w[0], w[1])
        dq_full = ca.vertcat(zero, zero, dq1, zero, zero)
        dq_h = ca.vertcat(zero, zero, dq1[0:4], zero, zero, zero, zero)  # A3

        def at(expr, dq):
            e = ca.substitute(expr, m.p, pn)
            return ca.substitute(
                e,
                ca.vertcat(m.q, m.dq, m.u, m.d),
                ca.vertcat(q, dq, f, zero, zero, ca.SX.zeros(m.d.numel())),
            )

        M = at(m.M, dq_full)
        rhs = at(m.B @ m.u - m.bias - m.G, dq_h)  # zero servo torque: its effect is prescribed
        b, a = list(BODY), list(TILT)
        coupling = ca.solve(M[b, b], M[b, a])  # (8, 2): M_bb^-1 M_b,alpha
        kp, kv = actuators.kp, actuators.kv
        a_drift = kv * (-kp * q1[4:6] - dq1[4:6])  # alpha'' with alpha_c = 0
        acc_att = ca.solve(M[b, b], rhs[b])[2:6] - coupling[2:6, :] @ a_drift
        if actuators.rotor_tau is None:  # xbar[14:16] are the thrust rates df
            f_dot = f_c
        else:
            f_dot = (f_c - f) / actuators.rotor_tau
        self.f_bar = ca.vertcat(dq1, acc_att, a_drift, f_dot, 0, 0)
        g = ca.SX.zeros(16, 4)
        g[6:10, 2:4] = -coupling[2:6, :] * (kv * kp)
        g[10, 2] = g[11, 3] = kv * kp
        g[14, 0] = g[15, 1] = 1
        self.g_bar = g
        c_sym = ca.SX.sym("C", 4, 2)
        alpha0 = Plant(params).trim().q[6:8]  # the references stay the body's at the trim
        lie = [q1[0:4] + c_sym @ (q1[4:6] - ca.DM(alpha0))]
        for _ in range(4):
            lie.append(ca.jtimes(lie[-1], xb, self.f_bar))
        Delta = ca.jtimes(lie[3], xb, g)
        self.lie = [ca.substitute(e, c_sym, coupling[2:6, :]) for e in lie]
        self.Delta = ca.substitute(Delta, c_sym, coupling[2:6, :])
        self.xbar, self.w = xb, w

    def natural_dynamics(self) -> np.ndarray:
        """Lambda (4, 5) of the controller's actuators (:func:`natural_dynamics`)."""
        return natural_dynamics(self.actuators)

    def lie_function(self) -> ca.Function:
        """(xbar, gamma) -> (L_g L_f^k h for k = 0..3 stacked (4, 16), Delta, b, y)."""
        lg = ca.horzcat(*[ca.jtimes(self.lie[k], self.xbar, self.g_bar) for k in range(4)])
        return ca.Function(
            "servo_inner_lie",
            [self.xbar, self.w],
            [lg, self.Delta, self.lie[4], ca.vertcat(*self.lie[:4])],
            ["xbar", "gamma"],
            ["LgLf", "Delta", "b", "y"],
        )

    def controller_function(self) -> ca.Function:
        """The whole inner step of :class:`~tiltrotor.control.servo_inner.ServoInnerController`
        as one function, with the guards of the paper's
        (:meth:`~tiltrotor.control.inner_model.InnerModel.controller_function`).

        Inputs: x (20, the measured plant state [q, dq]), ref (20: per output [r, dr, d2r, d3r,
        d4r]), s (12: :data:`~tiltrotor.model.layout.NS`, [f_R, f_L (the thrust estimate, or
        the thrust states without a lag), f_c_R, f_c_L (the commands, or the thrust rates
        without a lag), the 4 integrals of e, the input held]), K (4x20), c (7: T_si [s],
        thrust_min, thrust_max [N], angle_min, angle_max [rad], singular_det,
        singular_damping).
        Outputs: u (4: the thrust commands [N] and the servo angle commands [rad] to hold for
        T_si), s_next (12), flags (4: singular Delta, non-finite law, thrust saturated, angle
        command at a stop; 1 or 0).

        With a rotor lag the thrust command applied is the mean of the f_c ramp over the step,
        clamped to the rotor limits (a clamped command stops its ramp), and the estimate follows
        the lag's exact step with that command held; without one the thrust states integrate
        d2f = u_f as the paper's extension. Any actuator at a limit freezes the integrals
        (anti-windup); a non-finite law keeps the previous input and state.
        """
        x = ca.SX.sym("x", NX)
        ref = ca.SX.sym("ref", N_OUT * N_DERIV)
        s = ca.SX.sym("s", NS)
        K = ca.SX.sym("K", N_OUT, N_OUT * N_DERIV)
        c = ca.SX.sym("c", 7)
        T, lo, hi, amin, amax, sdet, damp = (c[k] for k in range(7))
        f, g2, ie, u_prev = s[S_THRUST], s[S_THRUST_RATE], s[S_INTEGRAL], s[S_INPUT]
        meas = list(Q1) + [NQ + i for i in Q1]
        names = ca.vertcat(self.xbar, self.w)
        values = ca.vertcat(x[meas], f, g2, x[LOAD])
        lie = [ca.substitute(e, names, values) for e in self.lie]
        D = ca.substitute(self.Delta, names, values)
        R = ca.reshape(ref, N_DERIV, N_OUT)
        cols = []
        for j in range(N_OUT):
            cols.append(ie[j])
            cols.extend(lie[k][j] - R[k, j] for k in range(4))
        e_bar = ca.vertcat(*cols)
        v = R[4, :].T + K @ e_bar
        u_bar = ca.solve(D, v - lie[4])
        # near-singular Delta (columns, then rows, normalised): a damped least-squares solve
        Dc = D / ca.repmat(ca.sqrt(ca.sum1(D * D)), N_OUT, 1)
        Dn = Dc / ca.repmat(ca.sqrt(ca.sum2(Dc * Dc)), 1, N_OUT)
        singular = ca.logic_not(ca.fabs(ca.det(Dn)) > sdet)  # NaN counts as singular too
        damped = ca.solve(D.T @ D + damp * ca.sumsqr(D) * ca.SX.eye(4), D.T @ (v - lie[4]))
        u_bar = ca.if_else(singular, damped, u_bar)
        finite = ca.SX(1)
        for k in range(4):
            finite = ca.logic_and(finite, u_bar[k] - u_bar[k] == 0)  # false for NaN and inf
        f_applied, f_next, g2_next, thrust_sat = self._thrust_step(f, g2, u_bar[0:2], T, lo, hi)
        alpha_c = ca.fmin(ca.fmax(u_bar[2:4], amin), amax)
        angle_sat = ca.logic_or(alpha_c[0] != u_bar[2], alpha_c[1] != u_bar[3])
        clamped = ca.logic_or(thrust_sat, angle_sat)
        ie_step = (
            e_bar[1::N_DERIV] * T
            + e_bar[2::N_DERIV] * (T**2 / 2)
            + e_bar[3::N_DERIV] * (T**3 / 6)
            + e_bar[4::N_DERIV] * (T**4 / 24)
            + (K @ e_bar) * (T**5 / 120)
        )
        u_new = ca.vertcat(f_applied, alpha_c)
        s_new = ca.vertcat(f_next, g2_next, ca.if_else(clamped, ie, ie + ie_step), u_new)
        flags = ca.vertcat(
            singular,
            ca.logic_not(finite),
            ca.if_else(finite, thrust_sat, 0),
            ca.if_else(finite, angle_sat, 0),
        )
        return ca.Function(
            "servo_inner_controller",
            [x, ref, s, K, c],
            [ca.if_else(finite, u_new, u_prev), ca.if_else(finite, s_new, s), flags],
            ["x", "ref", "s", "K", "c"],
            ["u", "s_next", "flags"],
            # the substituted Lie derivatives repeat the coupling's solve: common subexpressions
            # shrink the function 150k -> 53k instructions (its C compiles in a third the time)
            {"cse": True},
        )

    def _thrust_step(self, f, g2, u_f, T, lo, hi):
        """(thrust applied (2,), f next, g2 next, saturated) of one step of the thrust model."""
        tau = self.actuators.rotor_tau
        if tau is None:  # the paper's extension: f' = df, df' = u_f, held over T
            mean = f + g2 * (T / 2) + u_f * (T * T / 6)
            fn = f + g2 * T + u_f * (T * T / 2)
            dfn = g2 + u_f * T
            at = ca.logic_or(fn < lo, fn > hi)  # elementwise
            fn = ca.if_else(at, ca.fmin(ca.fmax(fn, lo), hi), fn)
            dfn = ca.if_else(at, 0, dfn)
            applied = ca.fmin(ca.fmax(mean, lo), hi)
            sat = ca.logic_or(
                ca.logic_or(at[0], at[1]), ca.logic_or(*(applied[i] != mean[i] for i in (0, 1)))
            )
            return applied, fn, dfn, sat
        cmd = g2 + u_f * (T / 2)
        applied = ca.fmin(ca.fmax(cmd, lo), hi)
        sat = ca.logic_or(applied[0] != cmd[0], applied[1] != cmd[1])
        g2_next = ca.if_else(sat, applied, g2 + u_f * T)
        decay = ca.exp(-T / tau)  # the lag's exact step with the command held
        return applied, decay * f + (1 - decay) * applied, g2_next, sat

    def steady_state(self, thrust: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """:func:`rest_state` of the controller's actuators."""
        return rest_state(self.actuators, thrust, angles)
