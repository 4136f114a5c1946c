"""An independent numpy evaluation of the model, for tests only.

Written from the paper's printed formulas and the kinematics of docs/design-notes.md without CasADi: body
velocities are formed explicitly (v = dxi + R (omega x d) + R d_dot), the inertia matrix by
polarization of the (quadratic in dq) kinetic energy, and all q-derivatives by complex-step
differentiation, so the only shared ingredient with the package is the parameter file.
"""

from __future__ import annotations

import numpy as np


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.result_type(a, float))


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.result_type(a, float))


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.result_type(a, float))


def w_eta(phi, theta):
    return np.array(
        [
            [1, 0, -np.sin(theta)],
            [0, np.cos(phi), np.sin(phi) * np.cos(theta)],
            [0, -np.sin(phi), np.cos(phi) * np.cos(theta)],
        ]
    )


class ReferenceModel:
    def __init__(self, params):
        self.p = params

    def kinetic(self, q, dq):
        p = self.p
        phi, th, psi, ar, al, g1, g2 = q[3], q[4], q[5], q[6], q[7], q[8], q[9]
        R = rz(psi) @ ry(th) @ rx(phi)
        om = w_eta(phi, th) @ dq[3:6]
        l = p.rope_length
        # Load offset and its time derivative, written out by hand.
        d4 = np.array([-l * np.cos(g1) * np.sin(g2), l * np.sin(g1), -l * np.cos(g1) * np.cos(g2)])
        dd4 = np.array(
            [
                l * np.sin(g1) * np.sin(g2) * dq[8] - l * np.cos(g1) * np.cos(g2) * dq[9],
                l * np.cos(g1) * dq[8],
                l * np.sin(g1) * np.cos(g2) * dq[8] + l * np.cos(g1) * np.sin(g2) * dq[9],
            ]
        )
        Rc = [np.eye(3), rx(-p.beta) @ ry(ar), rx(p.beta) @ ry(al), ry(g2) @ rx(g1)]
        rel = [
            np.zeros(3),
            np.array([0, dq[6], 0]),
            np.array([0, dq[7], 0]),
            np.array([dq[8], np.cos(g1) * dq[9], -np.sin(g1) * dq[9]]),
        ]
        ds = [p.d_C1, p.d_C2, p.d_C3, d4]
        dds = [np.zeros(3), np.zeros(3), np.zeros(3), dd4]
        ms = [p.m1, p.m2, p.m3, p.m4]
        Is = [p.I1, p.I2, p.I3, p.I4]
        T = 0.0
        for Ri, reli, di, ddi, mi, Ii in zip(Rc, rel, ds, dds, ms, Is, strict=True):
            v = dq[0:3] + R @ (np.cross(om, di) + ddi)
            w = Ri.T @ om + reli
            T = T + 0.5 * mi * (v @ v) + 0.5 * (w @ Ii @ w)
        return T

    def potential(self, q):
        p = self.p
        phi, th, psi, g1, g2 = q[3], q[4], q[5], q[8], q[9]
        R = rz(psi) @ ry(th) @ rx(phi)
        l = p.rope_length
        d4 = np.array([-l * np.cos(g1) * np.sin(g2), l * np.sin(g1), -l * np.cos(g1) * np.cos(g2)])
        U = 0.0
        for di, mi in zip([p.d_C1, p.d_C2, p.d_C3, d4], [p.m1, p.m2, p.m3, p.m4], strict=True):
            U = U + mi * p.g_z * (q[2] + (R @ di)[2])
        return U

    def mass_matrix(self, q):
        n = 10
        E = np.eye(n)
        Tii = [self.kinetic(q, E[i]) for i in range(n)]
        M = np.empty((n, n), dtype=np.result_type(q, float))
        for i in range(n):
            for j in range(n):
                M[i, j] = 2 * Tii[i] if i == j else self.kinetic(q, E[i] + E[j]) - Tii[i] - Tii[j]
        return M

    def input_matrix(self, q):
        p = self.p
        phi, th, psi, ar, al = q[3], q[4], q[5], q[6], q[7]
        R = rz(psi) @ ry(th) @ rx(phi)
        W = w_eta(phi, th)
        sb, cb = np.sin(p.beta), np.cos(p.beta)
        dy, dz, kd = abs(p.d_C2[1]), p.d_C2[2], p.k_d
        sr, cr, sl, cl = np.sin(ar), np.cos(ar), np.sin(al), np.cos(al)
        r_r = np.array([sr, cr * sb, cr * cb])
        r_l = np.array([sl, -cl * sb, cl * cb])
        t_r = np.array([-cr * cb * dy - kd * sr, sr * dz + kd * cr * sb, sr * dy + kd * cr * cb])
        t_l = np.array([cl * cb * dy + kd * sl, sl * dz - kd * cl * sb, -sl * dy - kd * cl * cb])
        B = np.zeros((10, 4))
        B[0:3, 0], B[0:3, 1] = R @ r_r, R @ r_l
        B[3:6, 0], B[3:6, 1] = W.T @ t_r, W.T @ t_l
        B[6, 2] = B[7, 3] = 1.0
        return B

    def accelerations(self, q, dq, u, d, h=1e-30):
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        M = self.mass_matrix(q)
        # Complex-step derivatives (exact to rounding).
        dMdq_dq = np.imag(self.mass_matrix(q + 1j * h * dq)) / h @ dq
        dTdq = np.array([np.imag(self.kinetic(q + 1j * h * e, dq)) / h for e in np.eye(10)])
        G = np.array([np.imag(self.potential(q + 1j * h * e)) / h for e in np.eye(10)])
        mu = np.zeros(10)
        mu[8:10] = self.p.mu_gamma
        Q = self.input_matrix(q) @ u - mu * dq
        Q[0:3] += d
        return np.linalg.solve(M, Q - (dMdq_dq - dTdq) - G)
