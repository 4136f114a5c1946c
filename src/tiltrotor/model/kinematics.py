"""Kinematics of the four bodies (Sec. 2), as CasADi expressions.

Conventions (docs/design-notes.md): inertial frame I has z up; R_B^I = Rz(psi) Ry(theta) Rx(phi);
omega_B = W_eta d(eta)/dt; R_C2^B = Rx(-beta) Ry(alpha_R), R_C3^B = Rx(+beta) Ry(alpha_L);
R_C4^B = Ry(gamma_2) Rx(gamma_1) and d_C4^B = R_C4^B [0, 0, -l].
All functions accept CasADi SX/MX or plain floats.
"""

from __future__ import annotations

import casadi as ca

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
