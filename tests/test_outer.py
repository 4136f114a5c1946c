"""Outer loop: LPV model, certified design, terminal set, and the QP against an independent solver."""

import cvxpy as cp
import daqp
import numpy as np
import pytest
from set_oracles import reach_generators, zonotope_support

from tiltrotor.control.lmi import mismatch_gain
from tiltrotor.control.mpc import TubeMPC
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


def _planner(m: TubeMPC, policy=None, soft_penalty=0.0) -> TubeMPC:
    """The controller's MPC with another policy or soft penalty (0: hard, with fallbacks)."""
    return TubeMPC(
        m.A_list, m.B_list, m.Q, m.R, m.P, m.E, m.V, m.W, m.F, m.fo, m.Np, m.Nc,
        policy or m.policy, soft_penalty,
    )  # fmt: skip


@pytest.fixture(scope="module")
def hard(controller):
    """The MPC with hard constraints only (an infeasible QP falls back)."""
    return _planner(controller.mpc)


def _oracle_tube_mpc(design, zeta, x0, policy):
    """The tube MPC (32)-(34) as an uncondensed cvxpy problem: nominal states and inputs as
    variables, the tightening from explicit zonotopes of the reachable sets (27), K(zeta) by (26)
    from the interpolated model. Independent of the package's condensation and tightening code."""
    cfg = design.config
    A, B, _ = design.lpv.at(zeta)
    Q, R, P = np.diag(cfg.Q), np.diag(cfg.R), design.P
    K = mismatch_gain(A, B, P, R)
    Af = A + B @ K
    Np, Nc = cfg.Np, cfg.Nc
    E, V = np.array(cfg.E), np.array(cfg.V)
    F, f = design.omega.polytope.A, design.omega.polytope.b
    G = reach_generators(Af, np.array(cfg.W), Np)
    hE = [zonotope_support(Gi, np.eye(10)[:4]) for Gi in G]
    hV = [zonotope_support(Gi, K) for Gi in G]
    x = cp.Variable((Np + 1, 10))
    g = cp.Variable((Nc, 2))
    cons = [x[0] == x0]
    cost = 0
    for i in range(Np):
        if i < Nc:
            u = g[i]
        else:
            u = {"terminal": K @ x[i], "zero": np.zeros(2), "hold": g[Nc - 1]}[policy]
        cons.append(x[i + 1] == A @ x[i] + B @ u)
        if i < Nc or policy == "terminal":
            cons.append(cp.abs(u) <= V - hV[i])
        if i >= 1:
            cons.append(cp.abs(x[i, :4]) <= E - hE[i])
            cost += cp.quad_form(x[i], Q)
    for j in range(Nc):
        cost += cp.quad_form(g[j], R)
    cost += cp.quad_form(x[Np], P)
    cons.append(F @ x[Np] <= f - zonotope_support(G[Np], F))
    pr = cp.Problem(cp.Minimize(cost), cons)
    pr.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    return pr.status, g.value, K, np.array(hE), np.array(hV[:Np]), f - zonotope_support(G[Np], F)


@pytest.mark.parametrize("policy", ["terminal", "zero", "hold"])
def test_compiled_mpc_equals_uncondensed_oracle(outer_design, controller, hard, policy):
    """The compiled step (interpolation, K(zeta), tightening, condensation) and DAQP give the
    solution of the uncondensed problem, with the same tightened bounds."""
    rng = np.random.default_rng(3)
    m = controller.mpc
    mpc = hard if policy == "terminal" else _planner(m, policy)
    compared = 0
    for _ in range(40 if policy == "terminal" else 10):
        zeta = rng.uniform(-1, 1, 2)
        x0 = rng.normal(0, 1, 10) * SCALE * 3
        iota, _ = outer_design.lpv.weights(zeta)
        mpc.reset()
        # the compiled wrapper on the shipped planner; the CasADi function itself (the same
        # numbers, 0.3 ms a call) on the other policies, each a planner of its own
        o = mpc.evaluate(iota, x0, compiled=policy == "terminal")
        sol, K = mpc.solve_pre(o, x0), o["K"]
        status, g, K_ref, hE, hV, t_rhs = _oracle_tube_mpc(outer_design, zeta, x0, policy)
        np.testing.assert_allclose(K, K_ref, rtol=1e-12, atol=1e-12 * np.abs(K_ref).max())
        np.testing.assert_allclose(sol.problem.tightened_E, np.array(m.E) - hE, atol=1e-12)
        np.testing.assert_allclose(sol.problem.tightened_V, np.array(m.V) - hV, atol=1e-10)
        np.testing.assert_allclose(sol.problem.terminal_rhs, t_rhs, atol=1e-10)
        assert (status == "optimal") == (not sol.fallback)
        if status == "optimal":
            scale = max(1.0, np.abs(g).max())
            np.testing.assert_allclose(sol.g, g, atol=1e-6 * scale)
            compared += 1
    assert compared >= 5


def test_tightening_bounds_every_disturbance_sequence(outer_design, controller):
    """Monte Carlo: errors driven by extreme disturbances from W never exceed the support of the
    reachable sets that tightens E (the tube contains every mismatch trajectory)."""
    rng = np.random.default_rng(4)
    iota, _ = outer_design.lpv.weights(np.array([0.4, -0.7]))
    controller.mpc.reset()
    sol, K, A, B = controller.mpc.solve_at(iota, np.zeros(10))
    h = np.array(outer_design.config.E) - sol.problem.tightened_E  # (Np+1, 4)
    w = np.array(outer_design.config.W)
    e = np.zeros((20000, 10))
    for i in range(1, outer_design.config.Np + 1):
        e = e @ (A + B @ K).T + w * rng.choice([-1.0, 1.0], size=e.shape)
        assert np.all(np.abs(e[:, :4]) <= h[i] + 1e-12)
        assert np.all(np.abs(e[:, :4]).max(axis=0) >= 0.3 * h[i])  # and the bound is not loose


def test_qp_matches_independent_solver(outer_design, hard):
    rng = np.random.default_rng(7)
    lpv = outer_design.lpv
    compared = tried = 0
    while compared < 500 and tried < 2000:
        tried += 1
        iota, _ = lpv.weights(rng.uniform(-1, 1, 2))
        x0 = rng.normal(0, 1, 10) * SCALE
        hard.reset()
        sol, _, _, _ = hard.solve_at(iota, x0)
        if sol.fallback:
            continue
        status, g = _cvx_solve(sol.problem)
        assert status == "optimal"
        scale = max(1.0, np.abs(g).max())
        np.testing.assert_allclose(sol.g.ravel(), g, atol=1e-6 * scale)
        compared += 1
    assert compared == 500


def test_infeasible_qp_takes_fallback(outer_design, hard):
    mpc = hard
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


def _lp_min_violation(sp, nv):
    """The least sigma of the soft problem's rows by an LP (HiGHS), independent of the QP."""
    from scipy.optimize import linprog

    c = np.zeros(nv + 1)
    c[nv] = 1.0
    big = 1e20
    up, lo = sp.upper < big, sp.lower > -big
    A = np.vstack([sp.C[up], -sp.C[lo]])
    b = np.concatenate([sp.upper[up], -sp.lower[lo]])
    res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * (nv + 1), method="highs")
    assert res.status == 0, res.message
    return res.fun


def test_soft_problem_is_an_exact_penalty(outer_design, hard):
    """Where the hard QP is feasible, the soft problem with a penalty above the dual norm
    sum_i |lambda_i| s_i of the hard multipliers gives the hard solution with sigma = 0; below
    it, it may trade violation for cost. The rows of g_0 .. g_{Nc-1} are hard (scale 0)."""
    rng = np.random.default_rng(21)
    lpv, nv = outer_design.lpv, hard.m * hard.Nc
    s = hard.soft_scale
    assert s.shape == (hard.E.size * (hard.Np - 1) + hard.m * hard.Np + hard.F.shape[0],)
    assert np.all(s[hard.E.size * (hard.Np - 1) :][:nv] == 0)
    checked = binding = 0
    for _ in range(500):
        iota, _ = lpv.weights(rng.uniform(-1, 1, 2))
        x0 = rng.normal(0, 1, 10) * SCALE * 5  # near the edge of the feasible set
        o = hard.evaluate(iota, x0)
        prob = hard.problem_from(o)
        nc = prob.C.shape[0]
        g, _, status, info = daqp.solve(
            prob.H, prob.f, prob.C, prob.upper, prob.lower, np.zeros(nc, dtype=np.int32)
        )
        if status != 1:
            continue
        dual = float(np.abs(info["lam"]) @ s)
        binding += dual > 0
        rho = 2.0 * dual + 1.0
        soft = _planner(hard, soft_penalty=rho)
        sp = soft.soft_problem(prob)
        z, _, st, _ = daqp.solve(
            sp.H, sp.f, sp.C, sp.upper, sp.lower, np.zeros(sp.C.shape[0], dtype=np.int32)
        )
        assert st == 1
        scale = max(1.0, np.abs(g).max())
        np.testing.assert_allclose(z[:nv], g, atol=1e-7 * scale)
        assert abs(z[nv]) <= 1e-9
        checked += 1
    assert checked >= 80 and binding >= 5


def test_infeasible_qp_is_solved_soft(outer_design, hard):
    """Outside the feasible set the soft problem replaces the fallback: sigma is the least
    violation (an LP's) when the penalty dominates, g stays in V and within the rate limit,
    and the loss of recursive feasibility is counted once per feasible-to-infeasible change."""
    iota, _ = outer_design.lpv.weights(np.zeros(2))
    nv = hard.m * hard.Nc
    far = np.zeros(10)
    far[0], far[2] = 2.5, 0.4
    soft = _planner(hard, soft_penalty=1e6)
    sol, _, _, _ = soft.solve_at(iota, far)
    assert sol.status == 1 and not sol.fallback and sol.slack > 0 and sol.feasibility_lost
    prob = sol.problem
    sp = soft.soft_problem(prob)
    assert sol.slack == pytest.approx(_lp_min_violation(sp, nv), rel=1e-6, abs=1e-9)
    V = np.array(outer_design.config.V)
    assert np.all(np.abs(sol.g) <= V + 1e-9)
    # the rate rows stay hard
    prev, du = np.array([1.0, -1.0]), np.full(2, 0.5)
    sol2, _, _, _ = soft.solve_at(iota, far, rate=(prev, du))
    assert np.all(np.abs(sol2.g[0] - prev) <= du + 1e-9) and sol2.slack >= sol.slack - 1e-9
    assert not sol2.feasibility_lost  # still infeasible: lost once, not again
    ok, _, _, _ = soft.solve_at(iota, np.zeros(10))
    assert ok.slack == 0 and not ok.feasibility_lost
    again, _, _, _ = soft.solve_at(iota, far)
    assert again.feasibility_lost and again.slack > 0
    # the flight's penalty: the same rows, a plan that weighs violation against cost
    rho = outer_design.config.soft_penalty
    assert rho > 0
    gentle = _planner(hard, soft_penalty=rho).solve_at(iota, far)[0]
    assert gentle.slack >= sol.slack - 1e-9 and np.all(np.abs(gentle.g) <= V + 1e-9)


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
    m = controller.mpc
    mpc = TubeMPC(m.A_list, m.B_list, m.Q, m.R, m.P, m.E, m.V, m.W, m.F, m.fo, m.Np, m.Nc, policy)
    zeta = np.array([0.3, -0.2])
    A, B, _ = outer_design.lpv.at(zeta)
    K = mismatch_gain(A, B, outer_design.P, np.diag(outer_design.config.R))
    x0 = np.random.default_rng(2).normal(0, 1, 10) * SCALE
    sol, _, _, _ = mpc.solve_at(outer_design.lpv.weights(zeta)[0], x0)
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


def test_integrals_are_inertial_across_yaw(outer_design, plant, trim):
    """The x, y integrals accumulate the inertial error and are rotated into the heading frame
    with the other errors; a yaw turn must not turn what has been accumulated. (Checked on the
    measured error: no one-step delay prediction.)"""
    import dataclasses

    cfg = dataclasses.replace(outer_design.config, delay_steps=0)
    ctl = OuterController(plant.params, dataclasses.replace(outer_design, config=cfg))
    ctl.reset()
    ref = np.zeros((2, 3))
    x = trim.x.copy()
    x[0] = 0.1
    ctl.step(x, ref, trim.u)
    x[5] = np.pi / 2  # same inertial error, vehicle turned by 90 deg
    out = ctl.step(x, ref, trim.u)
    Ts = ctl.lpv.Ts
    np.testing.assert_allclose(ctl.memory.integral, [2 * 0.1 * Ts, 0.0], atol=1e-15)
    # In the heading frame (x forward = inertial y) the first integral lies along -y_heading.
    np.testing.assert_allclose(out.error[8:10], [0.0, -0.1 * Ts], atol=1e-15)
    np.testing.assert_allclose(out.error[0:2], [0.0, -0.1], atol=1e-12)


def test_attitude_inversion_is_finite_without_thrust():
    import casadi as ca
    from outer_oracle import upsilon_to_attitude

    from tiltrotor.control.outer_step import attitude_inversion

    def generated(ups, nxy, fz, psi):
        phi, theta, sat = attitude_inversion(ca.DM(ups), ca.DM([*nxy, fz]), psi)
        return float(phi), float(theta), bool(sat)

    rng = np.random.default_rng(3)
    for fz in (0.0, -1.0, float("nan")):
        for inversion in (upsilon_to_attitude, generated):
            phi, theta, sat = inversion(np.array([1.0, 2.0]), np.zeros(2), fz, 0.3)
            assert np.isfinite([phi, theta]).all() and sat
    for inversion in (upsilon_to_attitude, generated):
        phi, theta, sat = inversion(np.array([100.0, 0.0]), np.zeros(2), 20.0, 0.0)
        assert sat and abs(theta - np.pi / 2) < 1e-12  # sigma clips the arcsin argument
    for _ in range(50):  # the generated eq. (13) against the numpy oracle
        ups, nxy = rng.normal(0, 3, 2), rng.normal(0, 1, 2)
        fz, psi = rng.uniform(5, 30), rng.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(
            generated(ups, nxy, fz, psi)[:2], upsilon_to_attitude(ups, nxy, fz, psi)[:2], atol=1e-13
        )


def test_equivalent_load_angles_match_the_numpy_oracle(trim):
    """The one CasADi source (model.kinematics) against the numpy oracle, angles and rates."""
    from outer_oracle import equivalent_load_angle_series as oracle_series
    from outer_oracle import equivalent_load_angles as oracle

    from tiltrotor.model.kinematics import (
        equivalent_load_angle_function,
        equivalent_load_angle_series,
    )

    rng = np.random.default_rng(11)
    X = np.tile(trim.x, (50, 1))
    X[:, 3:5] += rng.uniform(-0.5, 0.5, (50, 2))
    X[:, 8:10] += rng.uniform(-0.8, 0.8, (50, 2))
    X[:, 10:] = rng.normal(size=(50, 10))
    att = trim.q[3:5]
    series = equivalent_load_angle_series(X, att, 1.3)
    np.testing.assert_allclose(series, oracle_series(X, trim.q, 1.3), rtol=0, atol=1e-12)
    fun = equivalent_load_angle_function()
    for k in range(50):
        one, rates = oracle(X[k, :10], X[k, 10:], trim.q, 1.3)
        g, dg = fun(X[k, :10], X[k, 10:], att, 1.3)
        np.testing.assert_allclose(series[k], one, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.array(g).ravel(), one, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            np.array(dg).ravel(), rates, rtol=0, atol=1e-11 * (1 + abs(rates).max())
        )
    # at the trim attitude the angles are the body-relative ones
    Y = np.tile(trim.x, (3, 1))
    Y[:, 8] = [0.1, -0.2, 0.3]
    np.testing.assert_allclose(equivalent_load_angle_series(Y, att, 1.0), Y[:, 8:10], atol=1e-12)


@pytest.mark.parametrize(
    "planner",
    [
        "tube",
        "nominal",
        "lqr",
        "tube-rate-weight",
        "tube-hard",
        "tube-estimate",
        "lqr-estimate",
        "tube-no-estimate",
    ],
)
def test_generated_step_equals_the_numpy_oracle(outer_design, plant, trim, planner):
    """The Python runtime's step (the generated tr_outer_pre and tr_outer_post around the QP)
    against the numpy step it replaced, over a sequence that exercises the memory: turns, the
    delay prediction, rate-limited plans, infeasible QPs with shifted and feedback fallbacks,
    and (``-estimate``) the offset-free disturbance estimate."""
    from outer_oracle import NumpyOuterStep

    from tiltrotor.control.baselines import GainOnlyOuterController, NominalOuterController

    cls = {
        "tube": OuterController,
        "nominal": NominalOuterController,
        "lqr": GainOnlyOuterController,
        "tube-rate-weight": OuterController,
        "tube-hard": OuterController,
        "tube-estimate": OuterController,
        "lqr-estimate": GainOnlyOuterController,
        "tube-no-estimate": OuterController,
    }[planner]
    import dataclasses

    if planner == "tube-rate-weight":  # the QP's cost on the command's change
        cfg = dataclasses.replace(outer_design.config, rate_weight=(0.05, 0.2))
        outer_design = dataclasses.replace(outer_design, config=cfg)
    if planner == "tube-hard":  # no soft problem: the fallbacks act
        cfg = dataclasses.replace(outer_design.config, soft_penalty=0.0)
        outer_design = dataclasses.replace(outer_design, config=cfg)
    if planner.endswith("-estimate"):  # a fast estimate, or (no-) none
        gain = 0.0 if planner.endswith("no-estimate") else 0.4
        cfg = dataclasses.replace(outer_design.config, disturbance_gain=gain)
        outer_design = dataclasses.replace(outer_design, config=cfg)
    ctl, ref_ctl = cls(plant.params, outer_design), cls(plant.params, outer_design)
    oracle = NumpyOuterStep(ref_ctl, plant.params)
    ctl.reset()
    oracle.reset()
    rng = np.random.default_rng(17)
    kinds, slacks = set(), []
    for k in range(60):
        x = trim.x.copy()
        far = k % 13 in (5, 6, 7)  # three infeasible steps in a row: shifted, then feedback
        x[0:2] += rng.normal(0, 2.0 if far else 0.15, 2)
        x[3:5] += rng.normal(0, 0.03, 2)
        x[5] = 0.4 * np.sin(0.2 * k)
        x[8:10] += rng.normal(0, 0.05, 2)
        x[10:12] += rng.normal(0, 0.2, 2)
        x[18:20] += rng.normal(0, 0.1, 2)
        ref = np.column_stack([rng.normal(0, 0.1, 2), rng.normal(0, 0.3, 2), rng.normal(0, 1, 2)])
        u = trim.u + rng.normal(0, [0.3, 0.3, 0.01, 0.01])
        out = ctl.step(x, ref, u)
        phi, theta, ups, d_ups, err, sol, K = oracle.step(x, ref, u)
        kinds.add(out.solution.fallback)
        slacks.append(out.solution.slack)
        assert out.solution.fallback == sol.fallback and out.solution.status == sol.status
        assert out.solution.slack == pytest.approx(sol.slack, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(out.error, err, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(out.K, K, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(out.solution.x_nom, sol.x_nom, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(out.delta_upsilon, d_ups, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(out.upsilon, ups, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose([out.phi_d, out.theta_d], [phi, theta], rtol=0, atol=1e-11)
        np.testing.assert_allclose(ctl.memory.integral, oracle.integral, rtol=0, atol=1e-14)
        np.testing.assert_allclose(out.error_measured, oracle.extra["error_measured"], atol=1e-12)
        np.testing.assert_allclose(out.prediction, oracle.extra["prediction"], atol=1e-9)
        np.testing.assert_allclose(out.demand, oracle.extra["demand"], rtol=1e-9, atol=1e-9)
        dh = oracle.extra["disturbance"]
        np.testing.assert_allclose(out.disturbance, dh, rtol=1e-9, atol=1e-9 * (1 + abs(dh).max()))
        if outer_design.config.disturbance_gain > 0 and k > 0:
            assert np.abs(out.disturbance).max() > 0.01  # the estimate acts
        elif outer_design.config.disturbance_gain == 0:
            assert not out.disturbance.any()
    if planner == "tube-hard":
        assert {"", "shifted", "feedback"} <= kinds
    elif not planner.startswith("lqr"):  # the soft problem instead of every fallback
        assert kinds == {""} and sum(s > 0 for s in slacks) >= 3


def test_the_two_forms_of_eq_26_agree(outer_design):
    """The offline numeric gain and the generated online expression are one formula."""
    import casadi as ca

    from tiltrotor.control.outer_step import mismatch_gain_expr

    P, R = outer_design.P, np.diag(outer_design.config.R)
    rng = np.random.default_rng(4)
    for iota in rng.dirichlet(np.ones(4), size=10):
        A = np.tensordot(iota, outer_design.lpv.A, axes=1)
        B = np.tensordot(iota, outer_design.lpv.B, axes=1)
        K = np.array(mismatch_gain_expr(ca.DM(A), ca.DM(B), ca.DM(P), ca.DM(R)))
        np.testing.assert_allclose(K, mismatch_gain(A, B, P, R), rtol=1e-12, atol=1e-13)


def test_the_zero_order_hold_model_designs_with_a_certified_terminal_set(plant, trim, outer_design):
    """outer.discretisation = "zoh": the RPI iteration has LPs that HiGHS with presolve stops
    on ("Not Set", every method); without presolve they solve, and the set is certified. The
    design reads none of the keys a cached design serves every value of."""
    import dataclasses

    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.design import OUTER_RUN_TIME_KEYS
    from tiltrotor.control.outer import design_outer

    class Recording:  # the configuration, with the keys the design reads recorded
        def __init__(self, cfg):
            self.cfg, self.read = cfg, set()

        def __getattr__(self, name):
            self.read.add(name)
            return getattr(self.cfg, name)

    cfg = Recording(dataclasses.replace(load_controller_config().outer, discretisation="zoh"))
    d = design_outer(plant.params, trim.q, cfg)
    # a cached design serves every value of the run-time keys: the design must not read them
    assert cfg.read and not cfg.read & set(OUTER_RUN_TIME_KEYS), cfg.read
    s = d.summary()
    assert s["terminal_certified"] and s["terminal_halfspaces"] > 0
    assert d.omega.polytope.contains(np.zeros(10))
    assert not np.allclose(d.lpv.A, outer_design.lpv.A)  # another model than the Euler one


def test_the_step_evaluates_alike_compiled_or_not(controller):
    """evaluate(compiled=False) (analysis without a compile) returns what the compiled step
    does, shaped alike."""
    mpc = controller.mpc
    iota, x0 = np.array([0.1, 0.2, 0.3, 0.4]), np.linspace(-0.05, 0.05, 10)
    a, b = mpc.evaluate(iota, x0), mpc.evaluate(iota, x0, compiled=False)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].shape == b[k].shape, k
        np.testing.assert_allclose(
            b[k], a[k], rtol=1e-12, atol=1e-12 * max(1.0, np.abs(a[k]).max())
        )
