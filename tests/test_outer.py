"""Outer loop: LPV model, certified design, terminal set, and the QP against an independent solver."""

import cvxpy as cp
import numpy as np
import pytest

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.lmi import mismatch_gain
from tiltrotor.control.outer import OuterController, design_outer


@pytest.fixture(scope="module")
def outer_design(plant, trim):
    return design_outer(plant.params, trim.q, load_controller_config().outer)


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


def test_qp_matches_independent_solver(outer_design, plant):
    ctl = OuterController(plant.params, outer_design)
    rng = np.random.default_rng(7)
    lpv = outer_design.lpv
    R = np.diag(outer_design.config.R)
    compared = 0
    for _ in range(500):
        zeta = rng.uniform(-1, 1, 2)
        A, B, _ = lpv.at(zeta)
        K = mismatch_gain(A, B, outer_design.P, R)
        x0 = rng.normal(0, 1, 10) * np.array(
            [0.1, 0.1, 0.03, 0.03, 0.1, 0.1, 0.05, 0.05, 0.05, 0.05]
        )
        ctl.mpc.reset()
        sol = ctl.mpc.solve(A, B, K, x0)
        if sol.fallback:
            continue
        status, g = _cvx_solve(sol.problem)
        assert status == "optimal"
        scale = max(1.0, np.abs(g).max())
        np.testing.assert_allclose(sol.g.ravel(), g, atol=1e-6 * scale)
        compared += 1
    assert compared > 250


def test_infeasible_qp_takes_fallback(outer_design, plant):
    ctl = OuterController(plant.params, outer_design)
    A, B, _ = outer_design.lpv.at(np.zeros(2))
    K = mismatch_gain(A, B, outer_design.P, np.diag(outer_design.config.R))
    far = np.zeros(10)
    far[0] = 5.0  # 5 m outside E: no admissible nominal plan
    sol = ctl.mpc.solve(A, B, K, far)
    assert sol.status != 1 and sol.fallback == "feedback"
    assert np.all(sol.g == 0)
    ok = ctl.mpc.solve(A, B, K, np.zeros(10))
    assert ok.status == 1 and not ok.fallback
    again = ctl.mpc.solve(A, B, K, far)
    assert again.fallback == "shifted"


def test_outer_step_outputs_finite_attitude(outer_design, plant, trim):
    ctl = OuterController(plant.params, outer_design)
    x = trim.x.copy()
    x[0] = 0.2
    out = ctl.step(x, np.zeros((2, 3)), trim.u)
    assert np.isfinite([out.phi_d, out.theta_d]).all()
    assert out.theta_d < trim.q[4]  # x too far positive: pitch back (negative theta accelerates -x)
    with pytest.raises(ValueError):
        ctl.step(np.full(20, np.nan), np.zeros((2, 3)), trim.u)
