"""Properties of the Euler-Lagrange model: structure of M, skew symmetry, energy, accelerations."""

import numpy as np
import pytest
from conftest import random_state
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_model import ReferenceModel, rx, ry, rz, w_eta

angles = st.floats(-1.2, 1.2, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(angles, min_size=10, max_size=10))
def test_mass_matrix_symmetric_positive_definite(plant, qs):
    q = np.array(qs)
    M = plant.mass_matrix(q)
    assert np.allclose(M, M.T, atol=1e-15)
    assert np.linalg.eigvalsh(M)[0] > 1e-6


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def test_mass_matrix_equals_printed_blocks(plant, rng):
    """Eq. (2): m11 = m I, m12 = -R H W, m15 = m4 R L, m22 = W'JW, m23, m24, m25, m33, m55, zeros."""
    p = plant.params
    j = np.array([0.0, 1.0, 0.0])
    for _ in range(20):
        q, _ = random_state(rng)
        M = plant.mass_matrix(q)
        phi, th, psi, ar, al, g1, g2 = q[3:10]
        R = rz(psi) @ ry(th) @ rx(phi)
        W = w_eta(phi, th)
        l = p.rope_length
        Rc = [np.eye(3), rx(-p.beta) @ ry(ar), rx(p.beta) @ ry(al), ry(g2) @ rx(g1)]
        d4 = Rc[3] @ np.array([0, 0, -l])
        ds = [p.d_C1, p.d_C2, p.d_C3, d4]
        ms = [p.m1, p.m2, p.m3, p.m4]
        Is = [p.I1, p.I2, p.I3, p.I4]
        Jt = sum(
            Ri @ Ii @ Ri.T + mi * _skew(di).T @ _skew(di)
            for Ri, Ii, mi, di in zip(Rc, Is, ms, ds, strict=True)
        )
        H = _skew(sum(mi * di for mi, di in zip(ms, ds, strict=True)))
        L = l * np.array(
            [
                [np.sin(g1) * np.sin(g2), -np.cos(g1) * np.cos(g2)],
                [np.cos(g1), 0],
                [np.sin(g1) * np.cos(g2), np.cos(g1) * np.sin(g2)],
            ]
        )
        P = np.array([[1, 0], [0, np.cos(g1)], [0, -np.sin(g1)]])
        tol = dict(rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(M[0:3, 0:3], p.total_mass * np.eye(3), **tol)
        np.testing.assert_allclose(M[0:3, 3:6], -R @ H @ W, **tol)
        np.testing.assert_allclose(M[0:3, 6:8], 0, atol=1e-14)
        np.testing.assert_allclose(M[0:3, 8:10], p.m4 * R @ L, **tol)
        np.testing.assert_allclose(M[3:6, 3:6], W.T @ Jt @ W, **tol)
        np.testing.assert_allclose(M[3:6, 6], W.T @ Rc[1] @ p.I2 @ j, **tol)
        np.testing.assert_allclose(M[3:6, 7], W.T @ Rc[2] @ p.I3 @ j, **tol)
        m25 = W.T @ Rc[3] @ p.I4 @ P + p.m4 * W.T @ _skew(d4) @ L
        np.testing.assert_allclose(M[3:6, 8:10], m25, **tol)
        np.testing.assert_allclose(M[6, 6], j @ p.I2 @ j, **tol)
        np.testing.assert_allclose(M[7, 7], j @ p.I3 @ j, **tol)
        np.testing.assert_allclose(M[6, 7], 0, atol=1e-15)
        np.testing.assert_allclose(M[6:8, 8:10], 0, atol=1e-15)
        np.testing.assert_allclose(M[8:10, 8:10], p.m4 * L.T @ L + P.T @ p.I4 @ P, **tol)


def test_mdot_minus_2c_is_skew_symmetric(plant, rng):
    for _ in range(20):
        q, dq = random_state(rng)
        N = plant.mass_matrix_rate(q, dq) - 2 * plant.coriolis(q, dq)
        assert np.abs(N + N.T).max() < 1e-12 * max(1.0, np.abs(N).max())
        # C must not be trivially zero: the check above would then be vacuous.
        assert np.abs(plant.coriolis(q, dq)).max() > 1e-3


def test_mdot_matches_finite_difference(plant, rng):
    q, dq = random_state(rng)
    h = 1e-6
    fd = (plant.mass_matrix(q + h * dq) - plant.mass_matrix(q - h * dq)) / (2 * h)
    np.testing.assert_allclose(plant.mass_matrix_rate(q, dq), fd, atol=1e-8)


def test_accelerations_match_independent_euler_lagrange(plant, rng):
    ref = ReferenceModel(plant.params)
    for _ in range(15):
        q, dq = random_state(rng)
        u = rng.uniform([0, 0, -0.1, -0.1], [15, 15, 0.1, 0.1])
        d = rng.uniform(-3, 3, 3)
        a = plant.accelerations(q, dq, u, d)
        a_ref = ref.accelerations(q, dq, u, d)
        np.testing.assert_allclose(a, a_ref, rtol=1e-8, atol=1e-8 * np.abs(a_ref).max())
        np.testing.assert_allclose(plant.mass_matrix(q), ref.mass_matrix(q), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(plant.input_matrix(q), ref.input_matrix(q), atol=1e-14)
        # Coriolis from Christoffel symbols gives the same velocity-product forces.
        M = plant.mass_matrix(q)
        rhs = plant.input_matrix(q) @ u - plant.friction_matrix() @ dq
        rhs[0:3] += d
        a_c = np.linalg.solve(M, rhs - plant.coriolis(q, dq) @ dq - plant.gravity(q))
        np.testing.assert_allclose(a_c, a_ref, rtol=1e-8, atol=1e-8 * np.abs(a_ref).max())


def _tumbling_state():
    q = np.array([0.0, 0.0, 0.0, 0.3, -0.2, 0.5, 0.4, -0.3, 0.6, -0.5])
    dq = np.array([0.5, -0.3, 0.2, 1.5, -1.0, 2.0, 3.0, -2.0, 1.5, -1.0])
    return np.concatenate([q, dq])


def test_energy_conserved_without_inputs_and_friction(plant):
    frictionless = plant.__class__(
        plant.params.replace(**{"friction.mu_gamma_1": 0.0, "friction.mu_gamma_2": 0.0})
    )
    sim = frictionless.simulator(dt=2.5e-4)
    x = _tumbling_state()
    e0 = frictionless.energy(x[:10], x[10:])
    t_max, drift = 0.0, 0.0
    for _ in range(int(5.0 / 0.05)):
        x = sim.step(x, np.zeros(4), np.zeros(3), T=0.05)
        drift = max(drift, abs(frictionless.energy(x[:10], x[10:]) - e0))
        t_max = max(t_max, frictionless.kinetic_energy(x[:10], x[10:]))
    # Relative to the largest kinetic energy reached (free fall makes T grow to ~2.7 kJ).
    print(f"relative energy drift {drift / t_max:.2e}")
    assert drift / t_max < 1e-8, drift / t_max


def test_energy_never_increases_with_friction(plant):
    sim = plant.simulator(dt=2.5e-4)
    x = _tumbling_state()
    e_prev = plant.energy(x[:10], x[10:])
    decreased = 0.0
    for _ in range(100):
        x = sim.step(x, np.zeros(4), np.zeros(3), T=0.02)
        e = plant.energy(x[:10], x[10:])
        assert e <= e_prev + 1e-9 * abs(e_prev) + 1e-9
        decreased += e_prev - e
        e_prev = e
    assert decreased > 1e-4  # friction really dissipates


def test_simulator_matches_adaptive_reference(plant, trim):
    x0 = trim.x.copy()
    x0[18] = 0.5  # swing the load
    u = trim.u + np.array([0.3, -0.2, 0.001, -0.001])
    a = plant.simulator(dt=1e-3).step(x0, u, np.array([0.5, 0, -0.5]), T=0.12)
    b = plant.simulator(method="adaptive").step(x0, u, np.array([0.5, 0, -0.5]), T=0.12)
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_simulator_rejects_non_finite(plant, trim):
    from tiltrotor.model import SimulationError

    sim = plant.simulator()
    with pytest.raises(SimulationError):
        sim.step(trim.x, np.array([np.nan, 1, 0, 0]), T=0.012)
    with pytest.raises(SimulationError):
        sim.step(np.full(20, np.inf), trim.u, T=0.012)
    with pytest.raises(ValueError, match=r"^T: the interval \[s\] is required"):
        sim.step(trim.x, trim.u)


@pytest.mark.parametrize("vehicle", ["paper", "hardware"])
def test_forward_dynamics_terms_equal_the_energy_forms(vehicle, rng):
    """The forward dynamics' M and velocity products (Kane, from the bodies' velocities) equal
    the Hessian of T and the Euler-Lagrange bias differentiated from T, and their ordered
    Cholesky solve equals a dense solve, to rounding, on random states of both vehicles."""
    import casadi as ca

    from tiltrotor.model import load_parameters
    from tiltrotor.model.dynamics import pack_parameters, symbolic_model

    m = symbolic_model()
    terms = ca.Function("terms", [m.q, m.dq, m.p], [m.M, m.bias, m.M_fd, m.bias_fd])
    solve = ca.Function("solve", [m.q, m.dq, m.u, m.d, m.p], [m.ddq, m.rhs])
    p = pack_parameters(load_parameters(vehicle))
    for _ in range(30):
        q, dq = random_state(rng, scale_q=1.2, scale_dq=3.0)
        M, bias, M_fd, bias_fd = (np.array(v) for v in terms(q, dq, p))
        assert np.abs(M_fd - M).max() <= 1e-13 * np.abs(M).max()
        assert np.abs(bias_fd - bias).max() <= 1e-13 * np.abs(bias).max()
        u, d = rng.uniform([0, 0, -0.1, -0.1], [15, 15, 0.1, 0.1]), rng.uniform(-3, 3, 6)
        ddq, rhs = (np.array(v).ravel() for v in solve(q, dq, u, d, p))
        ref = np.linalg.solve(M, rhs)
        assert np.abs(ddq - ref).max() <= 1e-12 * np.abs(ref).max()
