"""The compiled loop's QP solver (``tr_qp.c``, Goldfarb-Idnani) on degenerate problems.

The stochastic tube's QPs from the nominal state z carry the shifted plan's active rows: a row
free of the variables whose bound is 0 to rounding (1.5e-18 on the wrong side), and rows nearly
dependent on the active ones. The solver must never call a feasible QP infeasible there (issue
34: it did on 17 % of the fragile-load flights, which then flew another plan than the Python
loop's DAQP), so it is checked on the QPs extracted from those flights and on seeded random
QPs with duplicated, scaled, opposite, combined, nearly parallel and zero rows, many of them
active at the optimum, against DAQP and against an independent check of the KKT conditions.
"""

from pathlib import Path

import daqp
import numpy as np
import pytest

from tiltrotor.native.library import solve_qp

#: the QPs of fragile-load runs 8 and 26 (stochastic90, the Python loop, seed 2121) that the
#: solver called infeasible before (``tests/data/README.md``)
FLIGHT_QPS = Path(__file__).parent / "data" / "qp_fragile_load.npz"
ABSENT = 1e20  # tr_qp.h's TR_QP_INF


def _kkt_residuals(H, f, C, lo, up, x, lam):
    """(primal violation over 1 + |bound|, stationarity over its largest term, the largest
    complementarity gap of a row with a multiplier, the largest multiplier of the wrong sign
    over the largest multiplier): all 0 at the optimum of a convex QP, which they certify."""
    v = C @ x
    has_lo, has_up = lo > -ABSENT, up < ABSENT
    scale = 1.0 + np.abs(np.where(has_lo, lo, 0.0)) + np.abs(np.where(has_up, up, 0.0))
    viol = np.maximum(np.where(has_lo, lo - v, -np.inf), np.where(has_up, v - up, -np.inf))
    grad, cl = H @ x + f, C.T @ lam
    terms = max(np.abs(H @ x).max(), np.abs(f).max(), np.abs(cl).max(), 1e-300)
    stationarity = np.abs(grad + cl).max() / terms
    gap_up = np.where(lam > 0, np.abs(v - np.where(has_up, up, np.inf)) / scale, 0.0)
    gap_lo = np.where(lam < 0, np.abs(v - np.where(has_lo, lo, -np.inf)) / scale, 0.0)
    lam_max = max(np.abs(lam).max(initial=0.0), 1e-300)
    wrong = np.where(lam > 0, ~has_up, False) | np.where(lam < 0, ~has_lo, False)
    return (
        max(float(np.max(viol / scale, initial=0.0)), 0.0),
        float(stationarity),
        float(max(gap_up.max(initial=0.0), gap_lo.max(initial=0.0))),
        float(np.abs(lam[wrong]).max(initial=0.0) / lam_max),
    )


def _daqp(H, f, C, lo, up):
    x, _, status, info = daqp.solve(
        H, f, C, np.minimum(up, 1e30), np.maximum(lo, -1e30), np.zeros(lo.size, dtype=np.int32)
    )
    return x, status


def test_the_flight_qps_are_feasible_and_solved_as_daqp_solves_them():
    data = np.load(FLIGHT_QPS)
    assert data["H"].shape[0] >= 9
    for k, source in enumerate(data["source"]):
        H, f, C, lo, up = (data[n][k] for n in ("H", "f", "C", "lower", "upper"))
        # what made them hard: a row free of the variables whose bound misses 0 by rounding
        zero = np.all(C == 0.0, axis=1)
        miss = np.maximum(lo[zero], -up[zero])
        assert 0.0 < miss.max() < 1e-16, source
        x, status, lam, _ = solve_qp(H, f, C, lo, up)
        assert status == 1, source
        np.testing.assert_allclose(x, data["x_daqp"][k], rtol=0, atol=1e-12, err_msg=str(source))
        primal, stationarity, gap, wrong = _kkt_residuals(H, f, C, lo, up, x, lam)
        assert primal <= 1e-12 and stationarity <= 1e-10 and gap <= 1e-12 and wrong == 0, source


def test_a_zero_row_is_held_to_the_tolerance_of_every_other_row():
    H, f = np.eye(2), np.array([-1.0, 0.0])
    C = np.array([[0.0, 0.0], [1.0, 0.0]])
    x, status, _, _ = solve_qp(H, f, C, [-1.0, -2.0], [-1e-17, 0.5])
    assert status == 1
    np.testing.assert_allclose(x, [0.5, 0.0], atol=1e-15)
    assert solve_qp(H, f, C, [-1.0, -2.0], [-1e-9, 0.5])[1] == -1  # 0 is outside by 1e-9


def _degenerate_qp(rng, near=1e-6):
    """A feasible QP (x_feas satisfies it up to 1e-16 of its bounds) of 2-8 variables whose rows
    are duplicated, scaled, opposite, combined, nearly parallel (angle ``near``) or zero, and
    about half of whose bounds are tight at x_feas."""
    n = int(rng.integers(2, 9))
    M = rng.standard_normal((n, n))
    H = (M @ M.T + 0.1 * np.eye(n)) * 10.0 ** rng.uniform(-2, 2)
    f = rng.standard_normal(n) * 10.0 ** rng.uniform(-1, 2)
    rows = []
    for r in rng.standard_normal((int(rng.integers(1, 3 * n)), n)) * 10.0 ** rng.uniform(-3, 1):
        rows.append(r)
        kind = rng.integers(6)
        if kind == 0:
            rows.append(r.copy())
        elif kind == 1:
            rows.append(r * rng.uniform(0.1, 10.0))
        elif kind == 2:
            rows.append(-r)
        elif kind == 3:
            rows.append(r + near * np.linalg.norm(r) * rng.standard_normal(n))
    for _ in range(int(rng.integers(0, 4))):
        a, b = rng.choice(len(rows), 2) if len(rows) > 1 else (0, 0)
        rows.append(rng.uniform(0.2, 2.0) * rows[a] + rng.uniform(0.2, 2.0) * rows[b])
    if rng.random() < 0.3:
        rows.append(np.zeros(n))
    C = np.array(rows)
    v = C @ rng.standard_normal(n)
    nc = v.size
    lo = v - np.where(rng.random(nc) < 0.5, 0.0, rng.uniform(0.0, 1.0, nc))
    up = v + np.where(rng.random(nc) < 0.5, 0.0, rng.uniform(0.0, 1.0, nc))
    one_sided = rng.random(nc)
    lo[one_sided < 0.3] = -1e30
    up[(one_sided >= 0.3) & (one_sided < 0.6)] = 1e30
    for b in (lo, up):  # rounding of the bounds, as a condensed QP's are
        finite = np.abs(b) < ABSENT
        b[finite] += 1e-16 * (1.0 + np.abs(b[finite])) * rng.standard_normal(int(finite.sum()))
    lo = np.minimum(lo, up)
    return H, f, C, lo, up


@pytest.mark.parametrize("seed", range(4))
def test_a_feasible_degenerate_qp_is_never_called_infeasible(seed):
    """Every QP is feasible: the solver reports its optimum, which the KKT conditions certify,
    and it costs no more than DAQP's where DAQP finds one inside the tolerance (DAQP fails some
    of these)."""
    rng = np.random.default_rng(seed)
    compared = 0
    for k in range(150):
        H, f, C, lo, up = _degenerate_qp(rng)
        x, status, lam, n_active = solve_qp(H, f, C, lo, up)
        assert status == 1, (seed, k)
        primal, stationarity, gap, wrong = _kkt_residuals(H, f, C, lo, up, x, lam)
        # a row set aside as implied by an ill-conditioned active set may miss its bound by
        # the rounding of that vertex: sum_k |r_k| 1e-12 (1 + |b_k|), up to 1e-8 here
        assert primal <= 1e-7 and stationarity <= 1e-7 and gap <= 1e-7, (seed, k)
        assert wrong <= 1e-12 and n_active <= H.shape[0], (seed, k)
        z, daqp_status = _daqp(H, f, C, lo, up)
        # DAQP's own primal tolerance is 1e-6: on nearly parallel rows a point 1e-9 outside
        # costs visibly less, so only its points inside our tolerance compare
        if daqp_status == 1 and _kkt_residuals(H, f, C, lo, up, z, 0.0 * lam)[0] <= 1e-12:
            cost = 0.5 * x @ H @ x + f @ x
            assert cost <= 0.5 * z @ H @ z + f @ z + 1e-9 * (1.0 + abs(cost)), (seed, k)
            compared += 1
    assert compared >= 100  # most of them


def test_an_infeasible_degenerate_qp_is_called_infeasible():
    """Duplicated and combined rows whose bounds contradict each other beyond the tolerances:
    the Farkas certificate the solver finds is verified, so they stay infeasible."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(2, 6))
        M = rng.standard_normal((n, n))
        H, f = M @ M.T + np.eye(n), rng.standard_normal(n)
        a, b = rng.standard_normal((2, n))
        gap = 10.0 ** rng.uniform(-6, 0)
        # a x >= 1, b x >= 1 and (a + b) x <= 2 - gap; a duplicate of a; a zero row
        C = np.array([a, b, a + b, 2.0 * a, np.zeros(n)])
        lo = np.array([1.0, 1.0, -1e30, 2.0, -1.0])
        up = np.array([1e30, 1e30, 2.0 - gap, 1e30, 1.0])
        assert solve_qp(H, f, C, lo, up)[1] == -1


def test_both_loops_agree_on_a_fragile_load_flight_in_the_stochastic_mode():
    """Fragile-load run 26 at p = 0.9 (E_gamma = 0.15 rad), 6 s: its QPs from z carry the
    shifted plan's active rows; the compiled loop's solver called the one at 5.3 s infeasible
    (a zero row 1.5e-18 outside) and flew the soft problem where the Python loop's DAQP planned.
    Both loops now take the same steps, to 1e-9."""
    from test_stochastic import _assert_agree, _both

    from tiltrotor._config import from_table
    from tiltrotor.campaign import Plan, load_campaign
    from tiltrotor.control.config import ControllerConfig
    from tiltrotor.scenario.scenario import Scenario

    camp, base = load_campaign("fragile-load")
    plan = Plan(camp, base, runs=27, controllers=["stochastic90"])
    task = plan.task(26, "stochastic90", "", None)
    scenario = from_table(Scenario, task.scenario).shortened(6.0)
    config = from_table(ControllerConfig, task.config)
    a, b = _both(scenario, config)
    _assert_agree(a, b)
    assert a["outer_recovery"].sum() >= 2  # the QPs from z were solved
    assert a.meta["counters"]["outer_soft_steps"] == 0
