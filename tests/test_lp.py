"""The LP layer of the set computations (control/lp.py): one warm-started HiGHS model per
constraint set, checked against scipy's linprog (a fresh model per LP) as the reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from tiltrotor.control import lp as lpm


def _reference(c, A, b):
    keep = np.isfinite(b)
    res = linprog(-c, A_ub=A[keep], b_ub=b[keep], bounds=(None, None), method="highs")
    return {0: lpm.LP_OPTIMAL, 2: lpm.LP_INFEASIBLE, 3: lpm.LP_UNBOUNDED}[res.status], (
        -res.fun if res.status == 0 else None
    )


def _polytope(rng, m, n):
    """A bounded polytope holding the origin: m random unit rows (plus a box), b in [0.5, 2]."""
    A = rng.standard_normal((m, n))
    A = np.vstack([A / np.linalg.norm(A, axis=1, keepdims=True), np.eye(n), -np.eye(n)])
    return A, np.concatenate([rng.uniform(0.5, 2.0, m), np.full(2 * n, 3.0)])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 30), n=st.integers(1, 8))
def test_many_objectives_on_one_model_equal_a_fresh_lp_each(seed, m, n):
    rng = np.random.default_rng(seed)
    A, b = _polytope(rng, m, n)
    lp = lpm.LinearProgram(A, b)
    for c in rng.standard_normal((6, n)):
        status, val, x = lp.maximize(c)
        ref_status, ref_val = _reference(c, A, b)
        assert status == ref_status == lpm.LP_OPTIMAL
        scale = max(1.0, abs(ref_val))
        assert abs(val - ref_val) <= 1e-9 * scale
        assert abs(c @ x - val) <= 1e-9 * scale and np.all(A @ x <= b + 1e-9)


def test_changed_rows_and_bounds_are_the_lp_of_the_changed_set():
    rng = np.random.default_rng(3)
    A, b = _polytope(rng, 12, 4)
    lp = lpm.LinearProgram(A, b)
    c = rng.standard_normal(4)
    for _ in range(10):
        i = int(rng.integers(A.shape[0]))
        a = rng.standard_normal(4)
        a /= np.linalg.norm(a)
        beta = float(rng.uniform(0.2, 1.0))
        lp.set_row(i, a, beta)
        A[i], b[i] = a, beta
        j = int(rng.integers(A.shape[0]))
        lp.set_bound(j, np.inf if j % 3 == 0 else 1.5)  # +inf drops the row
        b[j] = np.inf if j % 3 == 0 else 1.5
        assert lp.maximize(c)[1] == pytest.approx(_reference(c, A, b)[1], abs=1e-9)


def test_infeasible_and_unbounded_are_decided():
    A = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert lpm.lp_max(np.array([1.0, 0.0]), A, np.array([-1.0, -1.0]))[0] == lpm.LP_INFEASIBLE
    status, val, x = lpm.lp_max(np.array([0.0, 1.0]), A, np.array([1.0, 1.0]))
    assert status == lpm.LP_UNBOUNDED and val == np.inf and x is None
    # the same model, bounded again by a new row: decided from the unbounded state
    lp = lpm.LinearProgram(np.vstack([A, [0.0, 1.0]]), np.array([1.0, 1.0, np.inf]))
    assert lp.maximize(np.array([0.0, 1.0]))[0] == lpm.LP_UNBOUNDED
    lp.set_bound(2, 2.5)
    assert lp.maximize(np.array([0.0, 1.0]))[:2] == (lpm.LP_OPTIMAL, 2.5)


def test_the_cold_ladder_decides_what_it_is_given():
    # the retry path on its own: the same answers as the warm model
    rng = np.random.default_rng(7)
    A, b = _polytope(rng, 8, 3)
    c = rng.standard_normal(3)
    assert lpm.lp_max_cold(c, A, b)[1] == pytest.approx(lpm.lp_max(c, A, b)[1], abs=1e-10)
    assert lpm.lp_max_cold(c, A[:1], b[:1])[0] == lpm.LP_UNBOUNDED
