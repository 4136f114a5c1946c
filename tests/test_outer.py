"""Outer loop: LPV model, certified design, terminal set, and the QP against an independent solver."""

import cvxpy as cp
import numpy as np
import pytest

from tiltrotor.control.lmi import mismatch_gain
from tiltrotor.control.outer import OuterController


@pytest.fixture(scope="module")
def outer_design(design):
    return design.outer


def test_lpv_equilibrium_matches_trim(outer_design, trim):
    np.testing.assert_allclose(outer_design.lpv.gamma_eq, trim.q[8:10], atol=1e-10)


def test_lpv_is_affine_in_zeta(outer_design):
    lpv = outer_design.lpv
    A0, B0, _ = lpv.at(np.zeros(2))
    np.testing.assert_allclose(A0, lpv.A.mean(axis=0), atol=1e-14)
    spread = np.abs(lpv.A - lpv.A.mean(0)).max()
    assert 1e-7 < spread < 1e-3  # the vertices differ, but only slightly


def test_design_certificates(outer_design):
    s = outer_design.summary()
    assert s["lmi_certificate_ok"] and s["lmi_certificate_margin"] < 0
    assert s["spectral_radius_max"] < 1
    assert s["terminal_certified"]
    P = outer_design.P
    assert np.linalg.eigvalsh(P)[0] > 0
    Q = np.diag(outer_design.config.Q)
    R = np.diag(outer_design.config.R)
    for A, B in zip(outer_design.lpv.A, outer_design.lpv.B, strict=True):
        K = mismatch_gain(A, B, P, R)
        Af = A + B @ K
        lhs = Af.T @ P @ Af + K.T @ R @ K + Q - P
        assert np.linalg.eigvalsh(lhs).max() < 0  # inequality (23)


def _cvx_solve(prob):
    g = cp.Variable(prob.H.shape[0])
    cons = [prob.C @ g <= prob.upper]
    finite = prob.lower > -1e29
    if finite.any():
        cons.append(prob.C[finite] @ g >= prob.lower[finite])
    obj = cp.Minimize(0.5 * cp.quad_form(g, cp.psd_wrap(prob.H)) + prob.f @ g)
    pr = cp.Problem(obj, cons)
    pr.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return pr.status, g.value


SCALE = np.array([0.1, 0.1, 0.03, 0.03, 0.1, 0.1, 0.05, 0.05, 0.05, 0.05])


@pytest.fixture(scope="module")
def controller(outer_design, plant):
    return OuterController(plant.params, outer_design)


def test_compiled_step_equals_numpy_reference(outer_design, controller):
    """The fused compiled step (interpolation, K(zeta), tightening, condensation) equals the
    plain numpy construction of the same QP."""
    rng = np.random.default_rng(3)
    lpv = outer_design.lpv
    R = np.diag(outer_design.config.R)
    mpc = controller.mpc
    for _ in range(50):
        zeta = rng.uniform(-1, 1, 2)
        x0 = rng.normal(0, 1, 10) * SCALE
        iota, _ = lpv.weights(zeta)
        mpc.reset()
        sol, K, A, B = mpc.solve_at(iota, x0)
        A2, B2, _ = lpv.at(zeta)
        K2 = mismatch_gain(A2, B2, outer_design.P, R)
        ref = mpc.build(A2, B2, K2, x0)
        np.testing.assert_allclose(K, K2, rtol=1e-12, atol=1e-12)
        for name in ("H", "f", "C", "upper", "tightened_E", "tightened_V", "terminal_rhs"):
            np.testing.assert_allclose(
                getattr(sol.problem, name), getattr(ref, name), rtol=1e-11, atol=1e-11
            )


def test_qp_matches_independent_solver(outer_design, controller):
    rng = np.random.default_rng(7)
    lpv = outer_design.lpv
    compared = tried = 0
    while compared < 500 and tried < 2000:
        tried += 1
        iota, _ = lpv.weights(rng.uniform(-1, 1, 2))
        x0 = rng.normal(0, 1, 10) * SCALE
        controller.mpc.reset()
        sol, _, _, _ = controller.mpc.solve_at(iota, x0)
        if sol.fallback:
            continue
        status, g = _cvx_solve(sol.problem)
        assert status == "optimal"
        scale = max(1.0, np.abs(g).max())
        np.testing.assert_allclose(sol.g.ravel(), g, atol=1e-6 * scale)
        compared += 1
    assert compared == 500


def test_infeasible_qp_takes_fallback(outer_design, controller):
    mpc = controller.mpc
    mpc.reset()
    iota, _ = outer_design.lpv.weights(np.zeros(2))
    far = np.zeros(10)
    far[0] = 5.0  # 5 m outside E: no admissible nominal plan
    sol, _, _, _ = mpc.solve_at(iota, far)
    assert sol.status != 1 and sol.fallback == "feedback"
    assert np.all(sol.g == 0) and np.all(sol.x_nom_now == 0)  # K(zeta) acts on the whole error
    ok, _, _, _ = mpc.solve_at(iota, np.zeros(10))
    assert ok.status == 1 and not ok.fallback
    again, _, _, _ = mpc.solve_at(iota, far)
    assert again.fallback == "shifted"
    np.testing.assert_allclose(again.x_nom_now, ok.x_nom[1])
    third, _, _, _ = mpc.solve_at(iota, far)
    assert third.fallback == "feedback"  # a second failure in a row: no stale plan


def test_literal_initial_condition_makes_mpc_trivial(outer_design, controller):
    """Eq. (33) read literally: the nominal starts at 0, so g = 0 is optimal and feasible."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        iota, _ = outer_design.lpv.weights(rng.uniform(-1, 1, 2))
        controller.mpc.reset()
        sol, _, _, _ = controller.mpc.solve_at(iota, np.zeros(10))
        assert sol.status == 1
        assert np.abs(sol.g).max() < 1e-9


@pytest.mark.parametrize("policy", ["terminal", "zero", "hold"])
def test_policy_beyond_control_horizon(outer_design, controller, policy):
    """What g is for i >= Nc: K x_nom (terminal), 0, or g_{Nc-1}, checked on the prediction."""
    from tiltrotor.control.mpc import TubeMPC

    m = controller.mpc
    mpc = TubeMPC(m.Q, m.R, m.P, m.E, m.V, m.W, m.F, m.fo, m.Np, m.Nc, policy)
    A, B, _ = outer_design.lpv.at(np.array([0.3, -0.2]))
    K = mismatch_gain(A, B, outer_design.P, np.diag(outer_design.config.R))
    x0 = np.random.default_rng(2).normal(0, 1, 10) * SCALE
    sol = mpc.solve(A, B, K, x0)
    assert sol.status == 1
    g = sol.g
    for i in range(m.Nc, m.Np):
        u_i = {"terminal": K @ sol.x_nom[i], "zero": np.zeros(2), "hold": g[-1]}[policy]
        np.testing.assert_allclose(sol.x_nom[i + 1], A @ sol.x_nom[i] + B @ u_i, atol=1e-12)


def test_outer_step_outputs_finite_attitude(controller, trim):
    ctl = controller
    ctl.reset()
    x = trim.x.copy()
    x[0] = 0.2
    out = ctl.step(x, np.zeros((2, 3)), trim.u)
    assert np.isfinite([out.phi_d, out.theta_d]).all()
    assert out.theta_d < trim.q[4]  # x too far positive: pitch back (negative theta accelerates -x)
    with pytest.raises(ValueError):
        ctl.step(np.full(20, np.nan), np.zeros((2, 3)), trim.u)


def test_integrals_are_inertial_across_yaw(controller, trim):
    """The x, y integrals accumulate the inertial error and are rotated into the heading frame
    with the other errors; a yaw turn must not turn what has been accumulated."""
    ctl = controller
    ctl.reset()
    ref = np.zeros((2, 3))
    x = trim.x.copy()
    x[0] = 0.1
    ctl.step(x, ref, trim.u)
    x[5] = np.pi / 2  # same inertial error, vehicle turned by 90 deg
    out = ctl.step(x, ref, trim.u)
    Ts = ctl.lpv.Ts
    np.testing.assert_allclose(ctl.integral, [2 * 0.1 * Ts, 0.0], atol=1e-15)
    # In the heading frame (x forward = inertial y) the first integral lies along -y_heading.
    np.testing.assert_allclose(out.error[8:10], [0.0, -0.1 * Ts], atol=1e-15)
    np.testing.assert_allclose(out.error[0:2], [0.0, -0.1], atol=1e-12)


def test_attitude_inversion_is_finite_without_thrust():
    from tiltrotor.control.outer_model import upsilon_to_attitude

    for fz in (0.0, -1.0, float("nan")):
        phi, theta, sat = upsilon_to_attitude(np.array([1.0, 2.0]), np.zeros(2), fz, 0.3)
        assert np.isfinite([phi, theta]).all() and sat
    phi, theta, sat = upsilon_to_attitude(np.array([100.0, 0.0]), np.zeros(2), 20.0, 0.0)
    assert sat and abs(theta - np.pi / 2) < 1e-12  # sigma clips the arcsin argument
