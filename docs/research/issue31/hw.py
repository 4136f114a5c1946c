"""Research model of the hardware vehicle (actuators-spec.md), linear in the small signal:
position servos (first order tau, velocity_tau -> kp, kv) with the reaction on the body, and
first-order rotor lag.  No clamp, slew, deadband or encoder quantisation (small signal).

Plant state X = [q (10), dq (10), f_act (2)] (22); input u = [f_c_R, f_c_L, alpha_c_R, alpha_c_L].
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from tiltrotor.model.dynamics import pack_parameters, symbolic_model

ALPHA = (6, 7)
BODY = (0, 1, 2, 3, 4, 5, 8, 9)


@dataclass(frozen=True)
class Actuators:
    servo_tau: float = 0.05  # [s] first-order servo time constant (kp = 1/tau)
    servo_vtau: float = 0.005  # [s] velocity loop time constant (kv = 1/vtau)
    rotor_tau: float = 0.04  # [s] rotor lag (small signal; 0.03 up, 0.05 down in the spec)

    @property
    def kp(self):
        return 1.0 / self.servo_tau

    @property
    def kv(self):
        return 1.0 / self.servo_vtau


@functools.cache
def plant_function():
    """(X22, u4, d6, p, act3=[kp, kv, tau_r]) -> Xdot (22)."""
    m = symbolic_model()
    f_act = ca.SX.sym("f_act", 2)
    uc = ca.SX.sym("uc", 4)
    act = ca.SX.sym("act", 3)
    kp, kv, tau_r = act[0], act[1], act[2]
    u0 = ca.vertcat(f_act, 0, 0)
    rhs0 = ca.substitute(m.rhs, m.u, u0)
    M = m.M
    Minv_rhs = ca.solve(M, rhs0)
    E = ca.SX.zeros(10, 2)
    E[6, 0] = 1
    E[7, 1] = 1
    MinvE = ca.solve(M, E)
    S = MinvE[6:8, :]
    a_d = kv * (kp * (uc[2:4] - m.q[6:8]) - m.dq[6:8])
    tau = ca.solve(S, a_d - Minv_rhs[6:8])
    ddq = Minv_rhs + MinvE @ tau
    fdot = (uc[0:2] - f_act) / tau_r
    X = ca.vertcat(m.q, m.dq, f_act)
    Xdot = ca.vertcat(m.dq, ddq, fdot)
    F = ca.Function("hw_xdot", [X, uc, m.d, m.p, act], [Xdot])
    J = ca.Function(
        "hw_jac", [X, uc, m.d, m.p, act], [ca.jacobian(Xdot, X), ca.jacobian(Xdot, uc)]
    )
    return F, J


def act_vec(a: Actuators):
    return np.array([a.kp, a.kv, a.rotor_tau])


def linearize_plant(params, x20, u_trim, d6, a: Actuators):
    """Continuous (A 22x22, B 22x4) at the steady state x20 with thrust u_trim[0:2] and the
    servo commands at the tilt angles."""
    X = np.concatenate([x20, u_trim[0:2]])
    uc = np.concatenate([u_trim[0:2], x20[6:8]])
    _, J = plant_function()
    A, B = J(X, uc, d6, pack_parameters(params), act_vec(a))
    return np.array(A), np.array(B)


def zoh(Ac, Bc, T):
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac * T, Bc * T
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]
