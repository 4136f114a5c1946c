"""Kinematics of the four bodies (Sec. 2), as CasADi expressions.

Conventions (docs/design-notes.md): inertial frame I has z up; R_B^I = Rz(psi) Ry(theta) Rx(phi);
omega_B = W_eta d(eta)/dt; R_C2^B = Rx(-beta) Ry(alpha_R), R_C3^B = Rx(+beta) Ry(alpha_L);
R_C4^B = Ry(gamma_2) Rx(gamma_1) and d_C4^B = R_C4^B [0, 0, -l].
All functions accept CasADi SX/MX or plain floats.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .layout import GAMMA_1, GAMMA_2, LOAD, NQ, PHI, Q_SLICE, THETA

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "skew",
    "body_to_inertial",
    "euler_rate_matrix",
    "load_rotation",
    "load_offset",
    "load_rate_matrix",
    "load_offset_jacobian",
    "equivalent_load_angles",
    "equivalent_load_angle_function",
    "equivalent_load_angle_series",
]


def rot_x(a):
    """Rotation about X by angle a [rad], shape (3, 3)."""
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def rot_y(a):
    """Rotation about Y by angle a [rad], shape (3, 3)."""
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def rot_z(a):
    """Rotation about Z by angle a [rad], shape (3, 3)."""
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def skew(v):
    """Skew-symmetric matrix S(v) with S(v) w = v x w, shape (3, 3)."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


def body_to_inertial(phi, theta, psi):
    """R_B^I = Rz(psi) Ry(theta) Rx(phi) (ZYX Euler angles)."""
    return rot_z(psi) @ rot_y(theta) @ rot_x(phi)


def euler_rate_matrix(phi, theta):
    """W_eta of Sec. 2: omega_B = W_eta d(eta)/dt, shape (3, 3)."""
    cf, sf, ct, st = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta)
    return ca.vertcat(
        ca.horzcat(1, 0, -st), ca.horzcat(0, cf, sf * ct), ca.horzcat(0, -sf, cf * ct)
    )


def load_rotation(g1, g2):
    """R_C4^B = Ry(gamma_2) Rx(gamma_1)."""
    return rot_y(g2) @ rot_x(g1)


def load_offset(g1, g2, length):
    """d_C4^B = R_C4^B [0, 0, -l], the load position relative to the body origin in B [m]."""
    return load_rotation(g1, g2) @ ca.vertcat(0, 0, -length)


def load_rate_matrix(g1):
    """P of Sec. 2: load angular velocity in C4 is (R_C4^B)' omega_B + P [dgamma_1, dgamma_2]."""
    c, s = ca.cos(g1), ca.sin(g1)
    return ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, c), ca.horzcat(0, -s))


def load_offset_jacobian(g1, g2, length):
    """L of Sec. 2: d(d_C4^B)/d[gamma_1, gamma_2], shape (3, 2) (as printed in the paper)."""
    c1, s1, c2, s2 = ca.cos(g1), ca.sin(g1), ca.cos(g2), ca.sin(g2)
    return length * ca.vertcat(
        ca.horzcat(s1 * s2, -c1 * c2), ca.horzcat(c1, 0), ca.horzcat(s1 * c2, c1 * s2)
    )


def equivalent_load_angles(q, dq, att_trim, length):
    """Load angles and rates re-expressed as if roll and pitch were at the trim attitude.

    The outer model (8) is linearized with the attitude frozen at the hover trim, but the load
    angles gamma are measured relative to the body, which rolls and pitches: a body pitch of
    d theta reads as a load swing of -d theta although the rope has not moved. Feeding that back
    closes a spurious loop (the cascade then goes unstable). So the rope direction is taken in
    the heading frame, d_H = Ry(theta) Rx(phi) d_C4(gamma), rotated into the trim attitude and
    converted back to angles: gamma' with d_C4(gamma') = (Ry(theta_tr) Rx(phi_tr))' d_H. At the
    trim attitude gamma' = gamma exactly.

    Parameters
    ----------
    q, dq : (10,) coordinates and their rates (CasADi or numbers)
    att_trim : (2,) [phi_tr, theta_tr] [rad]
    length : rope length [m]

    Returns
    -------
    (gamma', dgamma') : two (2, 1) expressions [rad], [rad/s]
    """
    phi, theta, g1, g2 = q[PHI], q[THETA], q[GAMMA_1], q[GAMMA_2]
    d_b = load_offset(g1, g2, length)
    R_act = rot_y(theta) @ rot_x(phi)
    R_tr = rot_y(att_trim[1]) @ rot_x(att_trim[0])
    # body rate relative to the heading frame: W_eta [dphi, dtheta, 0]
    w_rel = ca.vertcat(dq[PHI], ca.cos(phi) * dq[THETA], -ca.sin(phi) * dq[THETA])
    e = R_tr.T @ (R_act @ d_b)
    de = R_tr.T @ (R_act @ (ca.cross(w_rel, d_b) + load_offset_jacobian(g1, g2, length) @ dq[LOAD]))
    s1 = e[1] / length  # clipped to [-1, 1] with NaN kept
    s1 = ca.if_else(s1 < -1.0, -1.0, ca.if_else(s1 > 1.0, 1.0, s1))
    g1e, g2e = ca.asin(s1), ca.atan2(-e[0], -e[2])
    Le = load_offset_jacobian(g1e, g2e, length)
    N = Le.T @ Le  # least squares: de = Le dgamma'
    rhs = Le.T @ de
    det = N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]
    dg = ca.vertcat(
        (N[1, 1] * rhs[0] - N[0, 1] * rhs[1]) / det, (N[0, 0] * rhs[1] - N[1, 0] * rhs[0]) / det
    )
    return ca.vertcat(g1e, g2e), dg


def equivalent_load_angle_function() -> ca.Function:
    """:func:`equivalent_load_angles` as a function of (q (10), dq (10), att_trim (2), length)."""
    q, dq = ca.SX.sym("q", NQ), ca.SX.sym("dq", NQ)
    att, length = ca.SX.sym("att_trim", 2), ca.SX.sym("length")
    g, dg = equivalent_load_angles(q, dq, att, length)
    return ca.Function(
        "equivalent_load_angles",
        [q, dq, att, length],
        [g, dg],
        ["q", "dq", "att_trim", "length"],
        ["gamma", "dgamma"],
    )


@functools.cache
def _angle_function() -> ca.Function:
    f = equivalent_load_angle_function()
    ins = f.mx_in()
    return ca.Function("equivalent_angles", ins, [f.call(ins)[0]])


def equivalent_load_angle_series(q, att_trim, length: float) -> np.ndarray:
    """The angles of :func:`equivalent_load_angles` for many states at once (no rates).

    Parameters
    ----------
    q : ndarray, shape (N, >= 10)
        Coordinates (rows of a logged state may be passed whole).
    att_trim : (2,) [phi_tr, theta_tr] [rad]
    length : rope length [m]

    Returns
    -------
    ndarray, shape (N, 2)
        gamma' [rad] per row.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))[:, Q_SLICE]
    if q.shape[0] == 0:
        return np.zeros((0, 2))
    f = _angle_function().map(q.shape[0])
    att = np.asarray(att_trim, dtype=float).reshape(2, 1)
    out = f(q.T, np.zeros_like(q.T), att, float(length))
    return np.array(out).T.reshape(-1, 2)
