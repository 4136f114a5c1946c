"""Tests of the set helpers (boxes, polytopes: tiltrotor.control.polytope) and the maximal RPI set
(tiltrotor.control.invariant), against independent oracles (tests/set_oracles.py)."""

from __future__ import annotations

import time

import cdd
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.spatial import ConvexHull
from set_oracles import (
    bounds_polytope,
    box_polytope,
    box_vertices,
    intersect,
    issubset,
    mapped_box_polytope,
    mrpi_support,
    polytope_vertices,
)

from tiltrotor.control.invariant import dual_bound, max_rpi
from tiltrotor.control.polytope import Box, Polytope, SetComputationError

# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _unit_dirs(rng: np.random.Generator, m: int, n: int) -> np.ndarray:
    D = rng.standard_normal((m, n))
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def _hausdorff(P: np.ndarray, Q: np.ndarray) -> float:
    d = np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=2)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def _cdd_canonical(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mat = cdd.matrix_from_array(np.hstack([b[:, None], -A]), rep_type=cdd.RepType.INEQUALITY)
    cdd.matrix_canonicalize(mat)
    arr = np.array(mat.array, dtype=float)
    return -arr[:, 1:], arr[:, 0]


def _naive_cdd_max_rpi(maps, W: Box, X: Polytope, max_iter: int = 300) -> np.ndarray:
    """Reference: literal iteration Omega_{k+1} = Omega_k cap_i Pre_i(Omega_k) with cdd.

    Redundancy is removed by cdd and convergence is decided on the vertex sets. Returns vertices.
    """
    A, b = _cdd_canonical(X.A, X.b)
    V = polytope_vertices(Polytope(A, b))
    for _ in range(max_iter):
        rows = [A] + [A @ Ai for Ai in maps]
        rhs = [b] + [b - W.support(A)] * len(maps)
        A, b = _cdd_canonical(np.vstack(rows), np.concatenate(rhs))
        V_new = polytope_vertices(Polytope(A, b))
        if V_new.shape == V.shape and _hausdorff(V_new, V) < 1e-12:
            return V_new
        V = V_new
    raise AssertionError("naive iteration did not converge")


def _dlqr(A, B, Q, R):
    P = sla.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def _double_integrator(T=0.2, s_T=1.0, s_B=1.0):
    Ti = T * s_T
    return np.array([[1.0, Ti], [0.0, 1.0]]), s_B * np.array([[Ti * Ti / 2], [Ti]])


def _di_setup(umax=0.5, w=0.04):
    A, B = _double_integrator()
    K = _dlqr(A, B, np.eye(2), np.eye(1))
    X = intersect(box_polytope(Box([-1, -1], [1, 1])), mapped_box_polytope(K, Box([-umax], [umax])))
    return A, B, K, X, Box.symmetric([w, w])


# ----------------------------------------------------------------------------------------------
# Box
# ----------------------------------------------------------------------------------------------


def test_box_validation_and_basics():
    with pytest.raises(ValueError):
        Box([0.0, 1.0], [1.0, 0.0])
    with pytest.raises(ValueError):
        Box([0.0, -np.inf], [1.0, 1.0])
    with pytest.raises(ValueError):
        Box([0.0], [1.0, 2.0])
    b = Box([-1.0, 0.0, 2.0], [1.0, 0.5, 2.0])  # degenerate side allowed
    assert np.allclose(b.center, [0, 0.25, 2]) and np.allclose(b.radius, [1, 0.25, 0])
    d = np.array([1.0, -2.0, 3.0])
    assert b.support(d) == pytest.approx(1 + 0 + 6)
    D = np.vstack([d, -d])
    assert np.allclose(b.support(D), [b.support(d), b.support(-d)])
    P = box_polytope(b)
    assert P.n_constraints == 6 and np.allclose(P.support(D), b.support(D))
    assert b.contains([0.0, 0.1, 2.0]) and not b.contains([0.0, 0.6, 2.0])
    assert b.contains(np.array([[0, 0.1, 2], [2, 0, 2]])).tolist() == [True, False]
    assert b.contains([1.0 + 1e-12, 0.5, 2.0])


# ----------------------------------------------------------------------------------------------
# Polytope
# ----------------------------------------------------------------------------------------------


def test_polytope_lp_queries():
    P = box_polytope(Box([-1.0, -2.0], [3.0, 2.0]))
    c, r = P.chebyshev_center()
    assert r == pytest.approx(2.0) and c[1] == pytest.approx(0.0)
    bb = P.bounding_box()
    assert np.allclose(bb.lo, [-1, -2]) and np.allclose(bb.hi, [3, 2])
    Q = intersect(P, Polytope([[1.0, 0.0]], [-2.0]))
    assert Q.chebyshev_center()[1] < 0  # empty
    with pytest.raises(SetComputationError):
        Q.support([1.0, 0.0])
    half = Polytope([[1.0, 0.0]], [1.0])
    assert half.support([0.0, 1.0]) == np.inf
    with pytest.raises(SetComputationError):
        half.bounding_box()
    assert P.contains([0.0, 0.0]) and not P.contains([4.0, 0.0])
    V = polytope_vertices(P)
    assert V.shape == (4, 2) and _hausdorff(V, box_vertices(Box([-1, -2], [3, 2]))) < 1e-12
    D = _unit_dirs(np.random.default_rng(0), 20, 2)
    np.testing.assert_allclose(P.support(D), (D @ V.T).max(axis=1), atol=1e-12)


def test_remove_redundancy_keeps_set_and_drops_known_rows():
    rng = np.random.default_rng(4)
    n = 4
    A0 = _unit_dirs(rng, 40, n)
    b0 = rng.uniform(0.5, 1.0, 40)
    P0 = Polytope(A0, b0)
    # known redundant rows: loose outer rows, exact and scaled duplicates, near duplicates
    Ared = _unit_dirs(rng, 30, n)
    bred = P0.support(Ared) + rng.uniform(0.01, 0.5, 30)
    A = np.vstack([A0, Ared, 3.0 * A0[:5], A0[5:10] * (1 + 1e-14)])
    b = np.concatenate([b0, bred, 3.0 * b0[:5] + 1e-3, b0[5:10] * (1 + 1e-14)])
    A = np.vstack([A, np.zeros((1, n))])  # zero row 0 <= 1
    b = np.concatenate([b, [1.0]])
    P = Polytope(A, b)
    Pr = P.remove_redundancy()
    Ac, _ = _cdd_canonical(A0, b0)
    assert Pr.n_constraints == Ac.shape[0] <= 40
    # every kept row is one of the original 40 (the known redundant ones are gone)
    dist = np.abs(Pr.A[:, None, :] - A0[None, :, :]).sum(axis=2).min(axis=1)
    assert np.all(dist < 1e-9)
    D = _unit_dirs(rng, 50, n)
    assert np.allclose(Pr.support(D), P.support(D), atol=1e-9)
    assert issubset(Pr, P) and issubset(P, Pr)


# ----------------------------------------------------------------------------------------------
# Maximal RPI sets
# ----------------------------------------------------------------------------------------------


def test_max_rpi_scalar_analytic():
    # x+ = a x + w, |w| <= wbar, X = [-1, 2], a = -0.9. The set is
    # {x : a^k x + [-wbar s_k, wbar s_k] subset X for all k}, s_k = (1 - |a|^k) / (1 - |a|),
    # i.e. the intersection of the intervals [lo_k, hi_k] below. With wbar = 0.05 the binding
    # bounds are k = 0 (x >= -1) and k = 1 (-0.9 x - wbar >= -1, i.e. x <= (1 - wbar) / 0.9).
    a, wbar = -0.9, 0.05
    k = np.arange(0, 400)
    ak = a**k
    sk = (1 - abs(a) ** k) / (1 - abs(a))
    lo_k = np.where(ak > 0, (-1 + wbar * sk) / ak, (2 - wbar * sk) / ak)
    hi_k = np.where(ak > 0, (2 - wbar * sk) / ak, (-1 + wbar * sk) / ak)
    lo, hi = lo_k.max(), hi_k.min()
    assert lo == pytest.approx(-1.0) and hi == pytest.approx((1 - wbar) / 0.9)
    res = max_rpi([np.array([[a]])], Box([-wbar], [wbar]), Polytope([[1.0], [-1.0]], [2.0, 1.0]))
    bb = res.polytope.bounding_box()
    assert bb.lo[0] == pytest.approx(lo, abs=1e-9) and bb.hi[0] == pytest.approx(hi, abs=1e-9)
    assert res.certified and res.worst_slack <= 1e-7
    # symmetric X = [-1, 1], a = 0.5: the set is X itself iff wbar <= 1 - |a| and empty otherwise
    X1 = Polytope([[1.0], [-1.0]], [1.0, 1.0])
    res = max_rpi([np.array([[0.5]])], Box([-0.3], [0.3]), X1)
    assert issubset(res.polytope, X1) and issubset(X1, res.polytope)
    with pytest.raises(SetComputationError):
        max_rpi([np.array([[0.5]])], Box([-0.6], [0.6]), X1)


def test_max_rpi_double_integrator_against_brute_force():
    A, B, K, X, W = _di_setup()
    Af = A + B @ K
    res = max_rpi([Af], W, X)
    assert res.certified and res.iterations > 3
    Om = res.polytope
    # (1) same set as the literal iteration with cdd
    V_ref = _naive_cdd_max_rpi([Af], W, X)
    assert _hausdorff(polytope_vertices(Om), V_ref) < 1e-7
    # (2) gridded definition: x is in the maximal RPI set iff for all k
    #     F Af^k x + sum_{l<k} h_W(F Af^l) <= f (worst-case disturbance sequence)
    Xn = X.normalized()
    F, f = Xn.A, Xn.b
    rows, rhs, G, s = [], [], F.copy(), np.zeros(len(f))
    for _ in range(100):
        rows.append(G)
        rhs.append(f - s)
        s = s + W.support(G)
        G = G @ Af
    Rk, rk = np.vstack(rows), np.concatenate(rhs)
    # truncation at k = 100 is exact on the grid |x|_inf <= 1.05: the later rows (checked up to
    # k = 1000, where Af^k ~ 1e-70) are satisfied by every grid point
    tail = []
    for _ in range(900):
        tail.append(1.05 * np.abs(G).sum(axis=1))
        s = s + W.support(G)
        G = G @ Af
    assert np.max(tail) < np.min(f - s)
    g = np.linspace(-1.05, 1.05, 161)
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    viol = (pts @ Rk.T - rk).max(axis=1)
    clear = np.abs(viol) > 1e-6
    assert clear.sum() > 0.99 * len(pts)
    assert np.array_equal(Om.contains(pts[clear], tol=0.0), viol[clear] <= 0)
    # (3) forward simulation from the vertices with extreme disturbances stays inside
    rng = np.random.default_rng(5)
    x = polytope_vertices(Om)
    x = np.vstack([x, rng.dirichlet(np.ones(len(x)), 500) @ x])
    for _ in range(60):
        x = x @ Af.T + W.radius * rng.choice([-1.0, 1.0], size=x.shape)
        assert np.all(Om.contains(x, tol=1e-9)) and np.all(X.contains(x, tol=1e-9))


def _di_maps(K, eps):
    return [
        Ai + Bi @ K
        for Ai, Bi in (
            _double_integrator(s_T=sT, s_B=sB)
            for sT in (1 - eps, 1 + eps)
            for sB in (1 - eps, 1 + eps)
        )
    ]


def _hull(V: np.ndarray) -> Polytope:
    eq = ConvexHull(V).equations
    return Polytope(eq[:, :-1], -eq[:, -1])


def test_max_rpi_polytopic_certified_and_sandwiched():
    A, B, K, X, W = _di_setup(w=0.02)
    maps = _di_maps(K, 0.02)
    box = max_rpi(maps, W, X, spread_bound="box")
    lp = max_rpi(maps, W, X, spread_bound="lp")
    for res in (box, lp):
        assert res.certified and res.slack.shape == (4,) and np.all(res.slack <= 1e-7)
    # the exact polytopic set: the literal iteration done with cdd (independent)
    exact = _hull(_naive_cdd_max_rpi(maps, W, X))
    # inner (spread) subset exact subset outer (maximal RPI of the mean map); lp bound is tighter
    assert issubset(box.polytope, lp.polytope)
    assert issubset(lp.polytope, exact)
    assert issubset(exact, lp.outer)
    # large vertex spread (10 %): the box bound empties the set, the LP bound ("auto") does not
    maps10 = _di_maps(K, 0.1)
    with pytest.raises(SetComputationError, match="spread"):
        max_rpi(maps10, W, X, spread_bound="box")
    auto = max_rpi(maps10, W, X)
    exact10 = _hull(_naive_cdd_max_rpi(maps10, W, X))
    assert auto.certified
    assert issubset(auto.polytope, exact10)
    assert issubset(exact10, auto.outer)


def test_max_rpi_errors():
    A, B, K, X, W = _di_setup()
    Af = A + B @ K
    with pytest.raises(SetComputationError, match="empty"):
        max_rpi([Af], Box.symmetric([0.2, 0.2]), X)
    with pytest.raises(SetComputationError, match="converge"):
        max_rpi([Af], W, X, max_iter=2)
    with pytest.raises(SetComputationError, match="unbounded"):
        max_rpi([0.5 * np.eye(2)], W, bounds_polytope([-1, -np.inf], [1, np.inf]))
    with pytest.raises(SetComputationError, match="origin"):
        max_rpi([Af], Box([0.01, 0.01], [0.02, 0.02]), X)


# ----------------------------------------------------------------------------------------------
# 10-D stress case resembling the outer loop of the paper
# ----------------------------------------------------------------------------------------------

# Per axis a cart (mass of the three vehicle bodies) carrying a hanging pendulum (load m4, l = 1 m,
# friction mu_gamma), Euler-discretised with T = 0.12 s, plus the integral of the position error.
# State [x, y, g1, g2, dx, dy, dg1, dg2, int x, int y] (x with g1, y with g2), input the two planar
# generalized forces. Four vertex models perturbed entry-wise by 1e-4 relative, each with its own
# discrete LQR gain for the paper's weights Q, R (Sec. 6).
_T, _MC, _ML, _L, _G, _MU = 0.12, 1.70249 + 2 * 0.13973, 0.090, 1.0, 9.81, 0.005
_Q10 = np.diag(
    [1 / 4, 1 / 4, 5 / (np.pi / 2) ** 2, 5 / (np.pi / 2) ** 2, 1 / 4, 1 / 4]
    + [1 / (3 * np.pi) ** 2] * 2
    + [10.0, 10.0]
)
_R10 = np.diag([1 / 13**2, 1 / 15**2])
_W_PAPER = np.array([0.1, 0.1, 0.01, 0.01])


def _outer_model():
    a = np.zeros((4, 4))  # [p, g, dp, dg]
    bc = np.zeros(4)
    a[0, 2] = a[1, 3] = 1.0
    a[2, 1], a[2, 3], bc[2] = _ML * _G / _MC, _MU / (_L * _MC), 1.0 / _MC  # cart
    a[3] = -a[2] / _L  # pendulum: l g'' = -(p'' + g gamma) - mu gamma' / (m l)
    a[3, 1] -= _G / _L
    a[3, 3] -= _MU / (_ML * _L**2)
    bp = -bc[2] / _L
    Ac, Bc = np.zeros((10, 10)), np.zeros((10, 2))
    for ax, idx in enumerate(([0, 2, 4, 6], [1, 3, 5, 7])):
        Ac[np.ix_(idx, idx)] = a
        Bc[idx, ax] = [0.0, 0.0, bc[2], bp]
    Ac[8, 0] = Ac[9, 1] = 1.0
    return np.eye(10) + _T * Ac, _T * Bc


def _stress_case(seed=1, rel=1e-4):
    A, B = _outer_model()
    rng = np.random.default_rng(seed)
    maps, gains = [], []
    for _ in range(4):
        Ai = A * (1 + rel * rng.uniform(-1, 1, A.shape))
        Bi = B * (1 + rel * rng.uniform(-1, 1, B.shape))
        Ki = _dlqr(Ai, Bi, _Q10, _R10)
        maps.append(Ai + Bi @ Ki)
        gains.append(Ki)
    E = bounds_polytope([-1, -1, -0.5, -0.5] + [-np.inf] * 6, [1, 1, 0.5, 0.5] + [np.inf] * 6)
    V = Box([-13.0, -15.0], [13.0, 15.0])
    X = intersect(E, *(mapped_box_polytope(Ki, V) for Ki in gains))
    return maps, gains, E, X


def test_max_rpi_10d_paper_W_is_empty():
    """With W of the paper (remaining six components zero, the least restrictive choice) the minimal
    RPI set of the mean closed loop already leaves E, so no invariant set exists."""
    maps, gains, E, X = _stress_case()
    r = np.concatenate([_W_PAPER, np.zeros(6)])
    A_bar = np.mean(maps, axis=0)
    h = mrpi_support(A_bar, r, np.vstack([np.eye(10)[:4], gains[0]]))
    print(
        f"\nminimal RPI (mean map, paper W) half-widths x, y, g1, g2: {np.round(h[:4], 3)} "
        f"vs E (1, 1, 0.5, 0.5); |K x| <= {np.round(h[4:], 2)} vs V (13, 15)"
    )
    assert h[0] > 1.0 and h[2] > 0.5 and h[4] > 13.0
    with pytest.raises(SetComputationError, match="empty"):
        max_rpi(maps, Box.symmetric(r), X)


def test_max_rpi_10d_stress_certified():
    """W = 0.4 x paper's W on (x, y, g1, g2) and 1e-3 on the six velocity / integral states."""
    maps, gains, E, X = _stress_case()
    r = np.concatenate([0.4 * _W_PAPER, np.full(6, 1e-3)])
    W = Box.symmetric(r)
    t0 = time.perf_counter()
    res = max_rpi(maps, W, X)
    elapsed = time.perf_counter() - t0
    print(
        f"\n10-D max RPI: {elapsed:.2f} s, {res.n_halfspaces} half-spaces, {res.iterations} "
        f"iterations, {res.n_lp} LPs, worst slack per map {res.slack}"
    )
    assert res.certified
    assert np.all(res.slack <= 1e-7) and res.containment_slack <= 1e-7
    assert res.polytope.contains(np.zeros(10)) and res.interior_margin > 0
    assert np.all(res.bounding_box.lo >= res.spread_box.lo - 1e-7)
    assert np.all(res.bounding_box.hi <= res.spread_box.hi + 1e-7)
    # conservatism of the spread bound: bounding boxes of inner and outer sets nearly agree
    b_in, b_out = res.polytope.bounding_box(), res.outer.bounding_box()
    assert np.all(b_out.radius - b_in.radius <= 0.05 * b_out.radius + 1e-9)
    # forward simulation with random vertex maps and extreme disturbances from boundary points
    rng = np.random.default_rng(6)
    P = res.polytope
    x = np.zeros((400, 10))
    for _ in range(3):  # spread points to the boundary along random rays
        d = _unit_dirs(rng, 400, 10)
        with np.errstate(divide="ignore"):
            t = np.where(d @ P.A.T > 0, (P.b - x @ P.A.T) / (d @ P.A.T), np.inf).min(axis=1)
        x = x + rng.uniform(0.5, 1.0, (400, 1)) * t[:, None] * d
    for _ in range(40):
        i = rng.integers(0, 4, 400)
        x = np.einsum("kij,kj->ki", np.asarray(maps)[i], x)
        x = x + r * rng.choice([-1.0, 1.0], size=x.shape)
        assert np.all(P.contains(x, tol=1e-9)) and np.all(X.contains(x, tol=1e-9))


def test_dual_bound_is_an_upper_bound_that_does_not_rest_on_the_lp_s_accuracy():
    """dual_bound (the certificate's check of an LP maximum that reports a violation) against
    the exact maximum over the vertices (cdd): never below it, and within 1e-9 of it, also from
    a maximiser moved off its vertex as an inaccurate LP leaves it (5e-9 outside a facet). The
    case that failed the hardware design's certificate (issue 31): an objective along a facet,
    of norm 22.75, whose LP value overshoots by 22.75 x 5e-9 = 1.1e-7; the bound is exact."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = 3
        A = np.vstack([np.eye(n), -np.eye(n), _unit_dirs(rng, 6, n)])
        P = Polytope(A, np.concatenate([np.ones(2 * n), rng.uniform(0.3, 1.0, 6)])).normalized()
        F, f = P.A, P.b
        V = polytope_vertices(P)
        x_abs = np.abs(V).max(axis=0)
        for c in rng.standard_normal((5, n)) * 20.0:
            exact = float(np.max(V @ c))
            x = V[np.argmax(V @ c)]
            off = x + 5e-9 * c / np.linalg.norm(c)  # outside the set, the LP's error
            for xm in (x, off):
                bound = dual_bound(c, F, f, xm, x_abs)
                assert exact - 1e-12 <= bound <= exact + 1e-9
        k = int(np.argmax(np.max(V @ F.T, axis=0) - f > -1e-9))  # a facet (attained)
        c = 22.75 * F[k]
        x = V[np.argmax(V @ c)] + 5e-9 * F[k]
        assert c @ x - 22.75 * f[k] > 1e-7  # what the LP's value would claim
        assert dual_bound(c, F, f, x, x_abs) == pytest.approx(22.75 * f[k], abs=1e-12)
