"""Euler-Lagrange model (1)-(6) of the tilt-rotor with suspended load, built by automatic differentiation.

The kinetic and potential energies of the four bodies are written from the kinematics; CasADi then
gives M(q) = d2T/d(dq)2, the Coriolis matrix from the Christoffel symbols of M, G(q) = dU/dq, and the
forward dynamics (with M and C dq formed again from the bodies' velocities, Kane's equations: the
same quantities in under a third of the operations). The physical parameters enter as a symbolic
vector ``p`` so that one compiled function serves every parameter set (nominal or perturbed
plants).

Coordinates and signals (one signature throughout the package; the names, indices and slices
in :mod:`tiltrotor.model.layout`)
---------------------------------------------------------------------------------------------
q  = [x, y, z, phi, theta, psi, alpha_R, alpha_L, gamma_1, gamma_2]  (10,) [m, rad]
dq = time derivative of q                                            (10,) [m/s, rad/s]
u  = [f_R, f_L, tau_alpha_R, tau_alpha_L]                             (4,)  [N, N, N m, N m]
d  = [d_x, d_y, d_z, dl_x, dl_y, dl_z] external forces on the vehicle and on the load in I (6,) [N]
x  = [q, dq]                                                          (20,)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from .kinematics import (
    body_to_inertial,
    euler_rate_matrix,
    load_offset,
    load_rate_matrix,
    load_rotation,
    rot_x,
    rot_y,
    skew,
)
from .layout import (
    ALPHA_L,
    ALPHA_R,
    ATTITUDE,
    D_NAMES,
    GAMMA_1,
    GAMMA_2,
    LOAD,
    ND,
    NQ,
    NU,
    NX,
    PHI,
    POSITION,
    PSI,
    Q_NAMES,
    Q_UNITS,
    THETA,
    U_NAMES,
    U_UNITS,
)
from .params import PlantParameters

__all__ = [
    "NQ",
    "NU",
    "ND",
    "NX",
    "Q_NAMES",
    "Q_UNITS",
    "U_NAMES",
    "U_UNITS",
    "D_NAMES",
    "PARAM_LAYOUT",
    "pack_parameters",
    "load_velocity_function",
    "SymbolicModel",
    "symbolic_model",
]


# Order of the symbolic parameter vector p; inertias are packed as (xx, yy, zz, xy, xz, yz).
PARAM_LAYOUT: tuple[tuple[str, int], ...] = (
    ("g_z", 1),
    ("d_C1", 3),
    ("d_C2", 3),
    ("d_C3", 3),
    ("beta", 1),
    ("rope_length", 1),
    ("m1", 1),
    ("m2", 1),
    ("m3", 1),
    ("m4", 1),
    ("I1", 6),
    ("I2", 6),
    ("I3", 6),
    ("I4", 6),
    ("k_d", 1),
    ("mu_gamma", 2),
    ("physical", 1),
    ("spin", 2),
)
NP = sum(n for _, n in PARAM_LAYOUT)


def _pack_inertia(inertia: np.ndarray) -> list[float]:
    i = np.asarray(inertia)
    return [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]


def _unpack_inertia(v):
    return ca.vertcat(
        ca.horzcat(v[0], v[3], v[4]), ca.horzcat(v[3], v[1], v[5]), ca.horzcat(v[4], v[5], v[2])
    )


def pack_parameters(params: PlantParameters) -> np.ndarray:
    """Numeric parameter vector p, shape (NP,), in the order of :data:`PARAM_LAYOUT`.

    ``physical`` is 1.0 for ``[forces] model = "physical"`` and 0.0 for ``"paper"``; ``spin``
    the rotors' spin directions (+-1, right then left)."""
    out: list[float] = []
    for name, _ in PARAM_LAYOUT:
        if name == "physical":
            out.append(1.0 if params.forces == "physical" else 0.0)
            continue
        value = getattr(params, name)
        if name.startswith("I"):
            out.extend(_pack_inertia(value))
        else:
            out.extend(np.atleast_1d(np.asarray(value, dtype=float)).tolist())
    return np.asarray(out, dtype=float)


@dataclass(frozen=True)
class _P:
    """Symbolic parameters unpacked from p."""

    g_z: ca.SX
    d_C1: ca.SX
    d_C2: ca.SX
    d_C3: ca.SX
    beta: ca.SX
    rope_length: ca.SX
    m1: ca.SX
    m2: ca.SX
    m3: ca.SX
    m4: ca.SX
    I1: ca.SX
    I2: ca.SX
    I3: ca.SX
    I4: ca.SX
    k_d: ca.SX
    mu_gamma: ca.SX
    physical: ca.SX
    spin: ca.SX


def _unpack(p: ca.SX) -> _P:
    fields = {}
    k = 0
    for name, n in PARAM_LAYOUT:
        v = p[k : k + n]
        fields[name] = _unpack_inertia(v) if name.startswith("I") else (v if n > 1 else v[0])
        k += n
    return _P(**fields)


class SymbolicModel:
    """CasADi expressions of the model, in symbols ``q, dq, u, d, p`` (SX).

    Attributes
    ----------
    q, dq, u, d, p : casadi.SX
        Symbols, shapes (10,), (10,), (4,), (3,), (NP,).
    T, U : casadi.SX
        Kinetic and potential energy [J].
    M : casadi.SX, shape (10, 10)
        Inertia matrix M(q).
    C : casadi.SX, shape (10, 10)
        Coriolis matrix from the Christoffel symbols of the first kind.
    G : casadi.SX, shape (10,)
        Gravity vector dU/dq.
    B : casadi.SX, shape (10, 4)
        Input matrix: eq. (4) as printed, or the physical force model (``[forces]``).
    mu : casadi.SX, shape (10, 10)
        Friction matrix of eq. (5).
    Bd : casadi.SX, shape (10, 6)
        Disturbance map of eq. (6).
    bias : casadi.SX, shape (10,)
        C(q, dq) dq computed without forming C (cheaper; equal by construction).
    M_fd, bias_fd : casadi.SX, shapes (10, 10) and (10,)
        M and C dq again, formed for the forward dynamics from the bodies' velocities
        (:func:`_kane_terms`): equal to M and bias up to rounding, in under a third of the
        operations (the plant's xdot: 6531 -> 2128 instructions with the solve).
    ddq : casadi.SX, shape (10,)
        Forward dynamics M^-1 (B u - mu dq + Bd d - C dq - G), from M_fd and bias_fd.
    """

    def __init__(self) -> None:
        q = ca.SX.sym("q", NQ)
        dq = ca.SX.sym("dq", NQ)
        u = ca.SX.sym("u", NU)
        d = ca.SX.sym("d", ND)
        p = ca.SX.sym("p", NP)
        self.q, self.dq, self.u, self.d, self.p = q, dq, u, d, p
        P = _unpack(p)
        self._P = P

        xi = q[POSITION]
        phi, theta, psi = q[PHI], q[THETA], q[PSI]
        a_r, a_l, g1, g2 = q[ALPHA_R], q[ALPHA_L], q[GAMMA_1], q[GAMMA_2]
        R = body_to_inertial(phi, theta, psi)
        W = euler_rate_matrix(phi, theta)
        omega_b = W @ dq[ATTITUDE]

        R_c2 = rot_x(-P.beta) @ rot_y(a_r)
        R_c3 = rot_x(P.beta) @ rot_y(a_l)
        R_c4 = load_rotation(g1, g2)
        d_c4 = load_offset(g1, g2, P.rope_length)
        j = ca.vertcat(0, 1, 0)

        positions = [xi + R @ P.d_C1, xi + R @ P.d_C2, xi + R @ P.d_C3, xi + R @ d_c4]
        omegas = [
            omega_b,
            R_c2.T @ omega_b + j * dq[ALPHA_R],
            R_c3.T @ omega_b + j * dq[ALPHA_L],
            R_c4.T @ omega_b + load_rate_matrix(g1) @ dq[LOAD],
        ]
        masses = [P.m1, P.m2, P.m3, P.m4]
        inertias = [P.I1, P.I2, P.I3, P.I4]

        T = 0
        U = 0
        for pos, om, m, inertia in zip(positions, omegas, masses, inertias, strict=True):
            v = ca.jtimes(pos, q, dq)
            T += 0.5 * m * ca.dot(v, v) + 0.5 * ca.dot(om, inertia @ om)
            U += m * P.g_z * pos[2]
        self.T, self.U = T, U
        self.positions = positions
        self.R, self.W = R, W

        M = ca.hessian(T, dq)[0]
        M = 0.5 * (M + M.T)
        self.M = M
        self.G = ca.gradient(U, q)
        # Euler-Lagrange: d/dt(dT/d(dq)) - dT/dq = M ddq + C dq; the velocity-product part C dq is a
        # forward directional derivative (one sweep), far cheaper than forming C for simulation.
        self.bias = ca.jtimes(ca.gradient(T, dq), q, dq) - ca.gradient(T, q)

        self.B = self._input_matrix(P, R, W, R_c2, R_c3, a_r, a_l)
        self.mu = ca.diag(ca.vertcat(ca.SX.zeros(8), P.mu_gamma))
        # d = [force on the vehicle (acts on x, y, z), force on the load (through the Jacobian of
        # the load position)], both inertial [N]
        J_load = ca.jacobian(positions[3], q)
        self.Bd = ca.horzcat(ca.vertcat(ca.SX.eye(3), ca.SX.zeros(7, 3)), J_load.T)
        self.generalized_force = self.B @ u - self.mu @ dq + self.Bd @ d
        bodies = _Bodies(
            R=R,
            W=W,
            rotations=(
                (rot_x(-P.beta), rot_y(a_r)),
                (rot_x(P.beta), rot_y(a_l)),
                (rot_y(g2), rot_x(g1)),
            ),
            d_c4=d_c4,
            L=ca.jacobian(d_c4, q[LOAD]),
            P_rate=load_rate_matrix(g1),
        )
        self.M_fd, self.bias_fd = _kane_terms(P, bodies, q, dq)
        rhs = self.generalized_force - self.bias_fd - self.G
        self.ddq = _ordered_ldl_solve(self.M_fd, rhs, _SOLVE_ORDER)
        self.rhs = rhs

    @cached_property
    def C(self) -> ca.SX:
        """Coriolis matrix from the Christoffel symbols of the first kind, shape (10, 10).

        C_kj = 1/2 sum_i (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) dq_i = (Mdot + J - J')/2 with
        J = d(M dq)/dq.
        """
        J = ca.jacobian(self.M @ self.dq, self.q)
        return 0.5 * (self.Mdot + J - J.T)

    @cached_property
    def Mdot(self) -> ca.SX:
        """dM/dt along dq, shape (10, 10)."""
        return ca.reshape(ca.jacobian(ca.vec(self.M), self.q) @ self.dq, NQ, NQ)

    @staticmethod
    def _input_matrix(P: _P, R, W, R_c2, R_c3, a_r, a_l):
        """Input matrix B(q) (10, 4) of the configured force model (``P.physical`` 0 or 1).

        The thrust columns are [R r_i; W' tau_i; 0] with r_i the unit thrust direction in B and
        tau_i the moment of rotor i about the body origin in B. ``paper`` (physical = 0) takes
        tau_i from eq. (4) as printed (the left group with its own arms d_C3); ``physical``
        (physical = 1) is the moment of the thrust f_i r_i acting at the rotor point d_Ci plus
        the rotor's drag torque -spin_i k_d f_i r_i along its axis (docs/design-notes.md,
        "Force models"). The blend (1 - s) tau_paper + s tau_phys is exact for s in {0, 1}.
        """
        sb, cb = ca.sin(P.beta), ca.cos(P.beta)
        sr, cr, sl, cl = ca.sin(a_r), ca.cos(a_r), ca.sin(a_l), ca.cos(a_l)
        dy_r, dz_r = ca.fabs(P.d_C2[1]), P.d_C2[2]
        dy_l, dz_l = ca.fabs(P.d_C3[1]), P.d_C3[2]
        kd = P.k_d
        r_r = ca.vertcat(sr, cr * sb, cr * cb)
        r_l = ca.vertcat(sl, -cl * sb, cl * cb)
        tau_r = ca.vertcat(
            -cr * cb * dy_r - kd * sr, sr * dz_r + kd * cr * sb, sr * dy_r + kd * cr * cb
        )
        tau_l = ca.vertcat(
            cl * cb * dy_l + kd * sl, sl * dz_l - kd * cl * sb, -sl * dy_l - kd * cl * cb
        )
        # physical: the rotor axis is the third column of R_Ci^B (it equals r_i above)
        n_r, n_l = R_c2[:, 2], R_c3[:, 2]
        phys_r = ca.cross(P.d_C2, n_r) - P.spin[0] * kd * n_r
        phys_l = ca.cross(P.d_C3, n_l) - P.spin[1] * kd * n_l
        s = P.physical
        tau_r = (1 - s) * tau_r + s * phys_r
        tau_l = (1 - s) * tau_l + s * phys_l
        col_r = ca.vertcat(R @ r_r, W.T @ tau_r, ca.SX.zeros(4))
        col_l = ca.vertcat(R @ r_l, W.T @ tau_l, ca.SX.zeros(4))
        col_ar = ca.vertcat(ca.SX.zeros(6), 1, 0, 0, 0)
        col_al = ca.vertcat(ca.SX.zeros(6), 0, 1, 0, 0)
        return ca.horzcat(col_r, col_l, col_ar, col_al)

    def thrust_directions(self):
        """(r_R, r_L) in B as CasADi expressions of q and p (eq. 4)."""
        P = self._P
        sb, cb = ca.sin(P.beta), ca.cos(P.beta)
        a_r, a_l = self.q[ALPHA_R], self.q[ALPHA_L]
        return (
            ca.vertcat(ca.sin(a_r), ca.cos(a_r) * sb, ca.cos(a_r) * cb),
            ca.vertcat(ca.sin(a_l), -ca.cos(a_l) * sb, ca.cos(a_l) * cb),
        )

    @cached_property
    def state(self) -> ca.SX:
        """x = [q, dq], shape (20,)."""
        return ca.vertcat(self.q, self.dq)

    @cached_property
    def xdot(self) -> ca.SX:
        """State derivative [dq, ddq], shape (20,)."""
        return ca.vertcat(self.dq, self.ddq)

    def function(self, name: str, inputs: list[str], outputs: dict[str, ca.SX]) -> ca.Function:
        """A CasADi function of the named symbols (``q``, ``dq``, ``u``, ``d``, ``p``, ``x``)."""
        sym = {"q": self.q, "dq": self.dq, "u": self.u, "d": self.d, "p": self.p, "x": self.state}
        return ca.Function(
            name, [sym[i] for i in inputs], list(outputs.values()), inputs, list(outputs)
        )


@dataclass(frozen=True)
class _Bodies:
    """Kinematic pieces of the bodies (CasADi SX) that :func:`_kane_terms` reads: R_B^I (3, 3),
    W_eta (3, 3), R_C2^B, R_C3^B and R_C4^B each as its two elementary factors (applied one
    after the other: fewer operations than their product), d_C4^B (3,) [m], L = d d_C4^B /
    d gamma (3, 2) [m] and the load's rate matrix P (3, 2)."""

    R: ca.SX
    W: ca.SX
    rotations: tuple
    d_c4: ca.SX
    L: ca.SX
    P_rate: ca.SX


def _kane_terms(P: _P, b: _Bodies, q: ca.SX, dq: ca.SX) -> tuple[ca.SX, ca.SX]:
    """M(q) (10, 10) and the velocity products C(q, dq) dq (10,) from the bodies' velocities.

    The same quantities as the Hessian of T and the Euler-Lagrange bias of
    :class:`SymbolicModel` (equal up to rounding: tests/test_model.py), formed without
    differentiating the energy. With omega = W deta and c_i = omega x d_Ci (+ L dgamma for the
    load) the body-frame velocity of body i relative to the origin, body i moves at
    dxi + R c_i and turns at Omega_i = R_Ci' omega + its joint's rate. M is the sum of the
    bodies' blocks in the quasi-velocities [dxi, omega, dalpha, dgamma], pulled back by
    blockdiag(1, W, 1); the bias is Kane's: the velocity-product forces m_i (omega x c_i +
    dc_i/dt) and moments I_i dOmega_i/dt + Omega_i x I_i Omega_i (the rates at ddq = 0)
    projected on the partial velocities.
    """
    R_c2, R_c3, R_c4 = b.rotations

    def turn(f, X):  # R_Ci X
        return f[0] @ (f[1] @ X)

    def turn_back(f, X):  # R_Ci' X
        return f[1].T @ (f[0].T @ X)

    def inertia_in_b(f, inertia):  # R_Ci I R_Ci'
        return turn(f, turn(f, inertia).T)

    masses = (P.m1, P.m2, P.m3, P.m4)
    offsets = (P.d_C1, P.d_C2, P.d_C3, b.d_c4)
    first_moment = sum((m * d for m, d in zip(masses, offsets, strict=True)), ca.SX.zeros(3))
    Mb = ca.SX.zeros(NQ, NQ)  # in [dxi, omega, dalpha_R, dalpha_L, dgamma]
    Mb[POSITION, POSITION] = (P.m1 + P.m2 + P.m3 + P.m4) * ca.SX.eye(3)
    Mb[POSITION, ATTITUDE] = -b.R @ skew(first_moment)
    Mb[POSITION, LOAD] = P.m4 * (b.R @ b.L)
    M_ww = P.I1 + inertia_in_b(R_c2, P.I2) + inertia_in_b(R_c3, P.I3) + inertia_in_b(R_c4, P.I4)
    for m, d in zip(masses, offsets, strict=True):
        M_ww += m * (skew(d).T @ skew(d))
    Mb[ATTITUDE, ATTITUDE] = M_ww
    Mb[ATTITUDE, ALPHA_R] = turn(R_c2, P.I2[:, 1])
    Mb[ATTITUDE, ALPHA_L] = turn(R_c3, P.I3[:, 1])
    Mb[ATTITUDE, LOAD] = P.m4 * (skew(b.d_c4) @ b.L) + turn(R_c4, P.I4 @ b.P_rate)
    Mb[ALPHA_R, ALPHA_R] = P.I2[1, 1]
    Mb[ALPHA_L, ALPHA_L] = P.I3[1, 1]
    Mb[LOAD, LOAD] = P.m4 * (b.L.T @ b.L) + b.P_rate.T @ P.I4 @ b.P_rate
    for i in range(NQ):  # symmetric: the upper triangle above
        for k in range(i):
            Mb[i, k] = Mb[k, i]
    S = ca.SX.eye(NQ)
    S[ATTITUDE, ATTITUDE] = b.W
    M = S.T @ Mb @ S

    omega = b.W @ dq[ATTITUDE]
    j = ca.vertcat(0, 1, 0)
    c = [ca.cross(omega, d) for d in offsets]
    c[3] += b.L @ dq[LOAD]
    spin = [
        omega,
        turn_back(R_c2, omega) + j * dq[ALPHA_R],
        turn_back(R_c3, omega) + j * dq[ALPHA_L],
        turn_back(R_c4, omega) + b.P_rate @ dq[LOAD],
    ]
    inertias = (P.I1, P.I2, P.I3, P.I4)
    V = ca.vertcat(*c, *spin)
    rates = ca.vertsplit(ca.jtimes(V, q, dq), 3)  # d/dt at ddq = 0: one forward sweep
    forces = [
        m * (ca.cross(omega, ci) + dc) for m, ci, dc in zip(masses, c, rates[:4], strict=True)
    ]
    moments = [
        inertia @ dw + ca.cross(w, inertia @ w)
        for inertia, w, dw in zip(inertias, spin, rates[4:], strict=True)
    ]
    # J' F by one reverse sweep of the velocities (linear in dq); the translation rows are
    # R times the summed body-frame forces
    bias = ca.jtimes(V, dq, ca.vertcat(*forces, *moments), True)
    bias[POSITION] = b.R @ (forces[0] + forces[1] + forces[2] + forces[3])
    return M, bias


def cholesky_solve(A, b):
    """Solve A x = b for symmetric positive definite A by an unrolled Cholesky factorization.

    Several times fewer operations than CasADi's generic symbolic QR ``solve`` for a dense 10x10.
    """
    return cholesky_solve_columns(A, b)[:, 0]


def cholesky_solve_columns(A, B):
    """A^-1 B, column by column, for symmetric positive definite A (n, n) and B (n, m): one
    unrolled Cholesky factorization for every column."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    cols = []
    for c in range(B.shape[1]):
        y = [None] * n
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i][k] * y[k]
            y[i] = s / L[i][i]
        x = [None] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k][i] * x[k]
            x[i] = s / L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


#: The order the forward dynamics factor M_fd in: the tilts and the position first (none of
#: them couples to another: a diagonal leading block whose pivots do not wait on each other),
#: then the load and the attitude, which fill in.
_SOLVE_ORDER = (ALPHA_R, ALPHA_L, *range(3), GAMMA_1, GAMMA_2, PHI, THETA, PSI)


def _pairwise_sum(terms: list) -> ca.SX:
    """Sum of SX scalars as a balanced tree (a chain of additions waits on each one in turn);
    terms that are exactly zero are left out. 0 when none is left."""
    terms = [t for t in terms if not t.is_zero()]
    if not terms:
        return ca.SX(0)
    while len(terms) > 1:
        pairs = [terms[i] + terms[i + 1] for i in range(0, len(terms) - 1, 2)]
        terms = pairs + terms[len(terms) - len(terms) % 2 :]
    return terms[0]


def _ordered_ldl_solve(A, b, order):
    """A^-1 b (n,) for symmetric positive definite A (n, n): A = L D L' in the given order.

    The same solution as :func:`cholesky_solve` up to rounding, with a shorter critical path
    (the forward dynamics wait on it): the order lets independent pivots run side by side,
    there is no square root, and every inner product is summed as a tree.
    """
    n = A.shape[0]
    A, b = A[list(order), list(order)], b[list(order)]
    L = [[None] * n for _ in range(n)]  # unit lower triangular
    Wd = [[None] * n for _ in range(n)]  # L D, below the diagonal
    D = [None] * n
    for j in range(n):
        D[j] = A[j, j] - _pairwise_sum([L[j][k] * Wd[j][k] for k in range(j)])
        for i in range(j + 1, n):
            Wd[i][j] = A[i, j] - _pairwise_sum([L[i][k] * Wd[j][k] for k in range(j)])
            L[i][j] = Wd[i][j] / D[j]
    y = [None] * n
    for i in range(n):
        y[i] = b[i] - _pairwise_sum([L[i][k] * y[k] for k in range(i)])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = y[i] / D[i] - _pairwise_sum([L[k][i] * x[k] for k in range(i + 1, n)])
    out = [None] * n
    for i, k in enumerate(order):
        out[k] = x[i]
    return ca.vertcat(*out)


_MODEL: SymbolicModel | None = None


def symbolic_model() -> SymbolicModel:
    """The (process-wide, built once) symbolic model."""
    global _MODEL
    if _MODEL is None:
        _MODEL = SymbolicModel()
    return _MODEL


def load_velocity_function() -> ca.Function:
    """(q, dq, p) -> the load's inertial velocity [m/s] (wind drag on the load)."""
    m = symbolic_model()
    pos = m.positions[3]
    return ca.Function("load_velocity", [m.q, m.dq, m.p], [ca.jtimes(pos, m.q, m.dq)])
