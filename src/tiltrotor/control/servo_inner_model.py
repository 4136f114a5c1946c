"""Inner model for position-controlled tilt servos and rotor lag (issue 31, item 2; prototype).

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
  its exact discrete lag driven by the command it applies.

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

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.dynamics import pack_parameters, symbolic_model
from ..model.params import PlantParameters
from ..model.plant import Plant
from .inner_model import N_DERIV, N_OUT, Q1

__all__ = ["ServoActuatorModel", "ServoInnerModel", "N_SERVO_STATE"]

BODY = (0, 1, 2, 3, 4, 5, 8, 9)  # every coordinate but the tilts
TILT = (6, 7)
#: The loop's own state: [f_R, f_L (the thrust estimate), f_c_R, f_c_L, 4 integrals of e].
N_SERVO_STATE = 8


@dataclass(frozen=True)
class ServoActuatorModel:
    """The actuators the controller believes in.

    Attributes
    ----------
    kp : float
        Servo position gain [1/s] (first-order servo: 1 / tau).
    kv : float
        Servo velocity-loop gain [1/s] (1 / velocity_tau).
    rotor_tau : float
        Rotor lag time constant [s] (> 0).
    """

    kp: float
    kv: float
    rotor_tau: float

    def __post_init__(self):
        if not (self.kp > 0 and self.kv > 0 and self.rotor_tau > 0):
            raise ValueError("kp, kv and rotor_tau must be > 0")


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
        """Lambda (4, 5): what the actuators contribute by themselves to each output's
        e'''' in [int e, e, de, d2e, d3e], for the error model of
        :func:`~tiltrotor.control.lmi.actuated.actuated_chain_error_model`: the thrust-driven
        z and phi get the rotor lag's -d3e / rotor_tau, the tilt-driven theta and psi the
        servo's -kv kp d2e - kv d3e (exact at hover, where Delta pairs them so)."""
        a = self.actuators
        lam = np.zeros((N_OUT, N_DERIV))
        lam[0, 4] = lam[1, 4] = -1.0 / a.rotor_tau
        lam[2, 3] = lam[3, 3] = -a.kv * a.kp
        lam[2, 4] = lam[3, 4] = -a.kv
        return lam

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

    def controller_function(self, Ts: float) -> ca.Function:
        """One inner step as a map.

        Inputs: x (20, the measured plant state [q, dq]), ref (20: per output [r, dr, d2r, d3r,
        d4r]), s (8: :data:`N_SERVO_STATE`), K (4x20).
        Outputs: u (4: the thrust commands [N] and the servo angle commands [rad] to hold for
        Ts), s_next (8), e_bar (20).

        The thrust command applied is the mean of the f_c ramp over the step, clamped to the
        rotor limits; a clamped command stops its ramp and freezes the integrals (anti-windup).
        """
        p = self.params
        x = ca.SX.sym("x", 20)
        ref = ca.SX.sym("ref", N_OUT * N_DERIV)
        s = ca.SX.sym("s", N_SERVO_STATE)
        K = ca.SX.sym("K", N_OUT, N_OUT * N_DERIV)
        f, f_c, ie = s[0:2], s[2:4], s[4:8]
        meas = list(Q1) + [10 + i for i in Q1]
        names = ca.vertcat(self.xbar, self.w)
        values = ca.vertcat(x[meas], f, f_c, x[8:10])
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
        f_cmd = f_c + u_bar[0:2] * (Ts / 2)
        f_applied = ca.fmin(ca.fmax(f_cmd, p.thrust_min), p.thrust_max)
        clamped = ca.logic_or(f_applied[0] != f_cmd[0], f_applied[1] != f_cmd[1])
        f_c_next = ca.if_else(clamped, f_applied, f_c + u_bar[0:2] * Ts)
        decay = math.exp(-Ts / self.actuators.rotor_tau)  # the lag's exact step, command held
        f_next = decay * f + (1 - decay) * f_applied
        ie_step = (
            e_bar[1::5] * Ts
            + e_bar[2::5] * (Ts**2 / 2)
            + e_bar[3::5] * (Ts**3 / 6)
            + e_bar[4::5] * (Ts**4 / 24)
            + (K @ e_bar) * (Ts**5 / 120)
        )
        ie_next = ca.if_else(clamped, ie, ie + ie_step)
        return ca.Function(
            "servo_inner_controller",
            [x, ref, s, K],
            [ca.vertcat(f_applied, u_bar[2:4]), ca.vertcat(f_next, f_c_next, ie_next), e_bar],
            ["x", "ref", "s", "K"],
            ["u", "s_next", "e_bar"],
        )

    @staticmethod
    def steady_state(thrust: np.ndarray) -> np.ndarray:
        """The loop's state (8,) at rest on the thrusts ``thrust`` (2,) [N]: estimate and command
        equal to it, integrals zero."""
        t = np.asarray(thrust, dtype=float)
        return np.concatenate([t, t, np.zeros(N_OUT)])
