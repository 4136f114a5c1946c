"""Research inner loop for position servos: IOFL of relative degree 4 with the servo law in the
tilt rows (inputs [u_f, alpha_c]) and, optionally, the rotor lag in the model.

Controller model state xbar = [q1 (6), dq1 (6), thrust states (4)], q1 = [z, phi, theta, psi,
alpha_R, alpha_L], outer coordinates [x, y, gamma] frozen (dq2 = 0), A3 in the body rows' velocity
products (d alpha = 0 there).  Outputs: locked attitudes h = [z, phi, theta, psi] + C (alpha -
alpha_trim) with C = (M_bb^-1 M_b,alpha)[z..psi] frozen in the derivatives, so the servo's reaction
does not reach h''.  Tilt rows: the servo law alpha'' = kv (kp (alpha_c - alpha) - alpha').
Thrust: rotor="lag":  f_act' = (f_c - f_act)/tau_m, f_c' = u_f  (states [f_act, f_c]);
        rotor="none": f' = df, df' = u_f (states [f, df], the paper's extension; lag unmodelled).
Every output has relative degree 4 in u_bar = [u_f_R, u_f_L, alpha_c_R, alpha_c_L].
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from tiltrotor.model.dynamics import pack_parameters, symbolic_model
from tiltrotor.model.plant import Plant

Q1 = (2, 3, 4, 5, 6, 7)
BODY = (0, 1, 2, 3, 4, 5, 8, 9)


class HWInnerModel:
    def __init__(self, params, kp, kv, rotor="lag", tau_m=0.04):
        m = symbolic_model()
        pn = ca.DM(pack_parameters(params))
        xb = ca.SX.sym("xbar", 16)
        w = ca.SX.sym("gamma", 2)
        zero = ca.SX(0)
        q1, dq1 = xb[0:6], xb[6:12]
        th = xb[12:16]
        q = ca.vertcat(zero, zero, q1, w[0], w[1])
        dq_full = ca.vertcat(zero, zero, dq1, zero, zero)
        dq_h = ca.vertcat(zero, zero, dq1[0:4], zero, zero, zero, zero)
        f_thrust = th[0:2]  # f_act (lag) or f (none): the thrust acting

        def at(expr, dq, u):
            e = ca.substitute(expr, m.p, pn)
            return ca.substitute(
                e, ca.vertcat(m.q, m.dq, m.u, m.d), ca.vertcat(q, dq, u, ca.SX.zeros(6))
            )

        u_f = ca.vertcat(f_thrust, 0, 0)
        M = at(m.M, dq_full, u_f)
        rhs_h = at(m.B @ m.u - m.bias - m.G, dq_h, u_f)
        b_idx, a_idx = list(BODY), [6, 7]
        Mbb = M[b_idx, b_idx]
        Mba = M[b_idx, a_idx]
        a_alpha_drift = kv * (-kp * q1[4:6] - dq1[4:6])
        g_alpha = kv * kp
        # body accelerations with the tilt accelerations prescribed by the servo
        acc_b0 = ca.solve(Mbb, rhs_h[b_idx])
        Cmat = ca.solve(Mbb, Mba)  # (8, 2)
        acc_att_drift = acc_b0[2:6] - Cmat[2:6, :] @ a_alpha_drift
        g = ca.SX.zeros(16, 4)
        g[6:10, 2:4] = -Cmat[2:6, :] * g_alpha
        g[10, 2] = g_alpha
        g[11, 3] = g_alpha
        if rotor == "lag":
            fdot = (th[2:4] - th[0:2]) / tau_m
            th_dot = ca.vertcat(fdot, 0, 0)
            g[14, 0] = 1
            g[15, 1] = 1
        else:
            th_dot = ca.vertcat(th[2:4], 0, 0)
            g[14, 0] = 1
            g[15, 1] = 1
        self.f_bar = ca.vertcat(dq1, acc_att_drift, a_alpha_drift, th_dot)
        self.g_bar = g
        c_sym = ca.SX.sym("C", 4, 2)
        alpha0 = Plant(params).trim().q[6:8]
        lie = [q1[0:4] + c_sym @ (q1[4:6] - ca.DM(alpha0))]
        for _ in range(4):
            lie.append(ca.jtimes(lie[-1], xb, self.f_bar))
        Delta = ca.jtimes(lie[3], xb, g)
        c_expr = Cmat[2:6, :]
        self.lie = [ca.substitute(e, c_sym, c_expr) for e in lie]
        self.Delta = ca.substitute(Delta, c_sym, c_expr)
        self.xbar, self.w = xb, w
        self.rotor, self.tau_m = rotor, tau_m

    def step_function(self, Ts):
        """(x20, ref20, s8, K(4x20)) -> (u4 applied, s8 next).  s = [th (4), ie (4)]."""
        x = ca.SX.sym("x", 20)
        ref = ca.SX.sym("ref", 20)
        s = ca.SX.sym("s", 8)
        K = ca.SX.sym("K", 4, 20)
        th, ie = s[0:4], s[4:8]
        meas = list(Q1) + [10 + i for i in Q1]
        xb_in = ca.vertcat(x[meas], th)
        subs = lambda e: ca.substitute(e, ca.vertcat(self.xbar, self.w), ca.vertcat(xb_in, x[8:10]))  # noqa: E731
        lie = [subs(e) for e in self.lie]
        D = subs(self.Delta)
        R = ca.reshape(ref, 5, 4)
        cols = []
        for j in range(4):
            cols.append(ie[j])
            for k in range(4):
                cols.append(lie[k][j] - R[k, j])
        e_bar = ca.vertcat(*cols)
        v = R[4, :].T + K @ e_bar
        ub = ca.solve(D, v - lie[4])
        T = Ts
        if self.rotor == "lag":
            f_act, f_c = th[0:2], th[2:4]
            f_cmd = f_c + ub[0:2] * (T / 2)  # held: the mean of the ramp
            a = np.exp(-T / self.tau_m)
            th_next = ca.vertcat(a * f_act + (1 - a) * f_cmd, f_c + ub[0:2] * T)
        else:
            f, df = th[0:2], th[2:4]
            f_cmd = f + df * (T / 2) + ub[0:2] * (T * T / 6)
            th_next = ca.vertcat(f + df * T + ub[0:2] * (T * T / 2), df + ub[0:2] * T)
        e4 = K @ e_bar
        ie_next = ie + (
            e_bar[1::5] * T
            + e_bar[2::5] * (T**2 / 2)
            + e_bar[3::5] * (T**3 / 6)
            + e_bar[4::5] * (T**4 / 24)
            + e4 * (T**5 / 120)
        )
        u = ca.vertcat(f_cmd, ub[2:4])
        s_next = ca.vertcat(th_next, ie_next)
        F = ca.Function("hw_inner", [x, ref, s, K], [u, s_next, e_bar, D, lie[4]])
        return F

    def trim_state(self, x20, u_trim):
        """Controller state at a steady state: thrust states and zero integrals."""
        f = np.asarray(u_trim[0:2], dtype=float)
        th = np.concatenate([f, f]) if self.rotor == "lag" else np.concatenate([f, np.zeros(2)])
        return np.concatenate([th, np.zeros(4)])
