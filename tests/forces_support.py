"""Shared by test_forces, test_plant_seam and test_mujoco: the physical vehicle, its design
(computed once per session, then from the session cache) and an independent Newton-Euler sum of
the rotor wrenches, written here from the kinematics of Sec. 2 in numpy (not from the model)."""

from functools import cache

import numpy as np


@cache
def physical_params():
    from tiltrotor.model import load_parameters

    return load_parameters(forces="physical")


@cache
def physical_design():
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.design import get_design

    return get_design(physical_params(), load_controller_config())[0]


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _frames(q, p):
    """Inertial rotation of the body and of the two thruster groups (complex-safe)."""
    R = rz(q[5]) @ ry(q[4]) @ rx(q[3])
    return R, R @ rx(-p.beta) @ ry(q[6]), R @ rx(p.beta) @ ry(q[7])


def _points(q, p):
    R, _, _ = _frames(q, p)
    xi = q[0:3]
    return xi + R @ np.asarray(p.d_C2), xi + R @ np.asarray(p.d_C3)


def newton_euler_generalized_force(q, u, p) -> np.ndarray:
    """sum_i J_Pi' F_i + J_wi' tau_i over the rotor wrenches and the servo torque pairs.

    F_i = f_i n_i (inertial) at the rotor point P_i = xi + R d_Ci, tau_i = -spin_i k_d f_i n_i
    with n_i the thruster's z axis; each servo torque acts +tau j on its thruster and -tau j
    on the body (j the tilt axis). The Jacobians of the points and of the bodies' inertial
    angular velocities are taken by complex-step differentiation (exact to rounding)."""
    h = 1e-30
    J_P = np.zeros((2, 3, 10))
    for k in range(10):
        dq = np.zeros(10, dtype=complex)
        dq[k] = 1j * h
        P = _points(q + dq, p)
        for i in range(2):
            J_P[i, :, k] = P[i].imag / h
    R, R2, R3 = _frames(q, p)
    # angular velocity of the body: R omega_B; omega_B from d/dt R = R S(omega_B)
    J_wB = np.zeros((3, 10))
    for k in (3, 4, 5):
        dq = np.zeros(10, dtype=complex)
        dq[k] = 1j * h
        dR = _frames(q + dq, p)[0].imag / h  # dR/dq_k
        S = R.T @ dR
        J_wB[:, k] = R @ np.array([S[2, 1], S[0, 2], S[1, 0]])
    Q = np.zeros(10)
    for i, (Rc, col) in enumerate(((R2, 6), (R3, 7))):
        n = Rc[:, 2]
        J_w = J_wB.copy()
        J_w[:, col] = Rc[:, 1]  # the thruster also turns about its own y axis at d alpha
        F = u[i] * n
        tau = -p.spin[i] * p.k_d * u[i] * n
        Q += J_P[i].T @ F + J_w.T @ tau
        servo = u[2 + i] * Rc[:, 1]
        Q += J_w.T @ servo - J_wB.T @ servo
    return Q


def random_configuration(rng):
    """q with |phi|, |theta| <= 0.7, |alpha| <= 0.8, |gamma| <= 1 rad, any yaw and position."""
    q = np.zeros(10)
    q[0:3] = rng.uniform(-3, 3, 3)
    q[3:5] = rng.uniform(-0.7, 0.7, 2)
    q[5] = rng.uniform(-np.pi, np.pi)
    q[6:8] = rng.uniform(-0.8, 0.8, 2)
    q[8:10] = rng.uniform(-1, 1, 2)
    return q
