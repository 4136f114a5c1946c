"""Tests of tiltrotor.control.sets (boxes, zonotopes, reachable sets, polytopes, maximal RPI sets)."""

from __future__ import annotations

import time
import timeit

import cdd
import numpy as np
import pytest
import scipy.linalg as sla

from tiltrotor.control.sets import (
    Box,
    Polytope,
    SetComputationError,
    Zonotope,
    max_rpi,
    mrpi_support,
    reach_support,
    reach_support_of_mapped,
    terminal_tightened,
    tighten,
)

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
    V = Polytope(A, b).vertices()
    for _ in range(max_iter):
        rows = [A] + [A @ Ai for Ai in maps]
        rhs = [b] + [b - W.support(A)] * len(maps)
        A, b = _cdd_canonical(np.vstack(rows), np.concatenate(rhs))
        V_new = Polytope(A, b).vertices()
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
    X = Box([-1, -1], [1, 1]).as_polytope() & Polytope.from_mapped_box(K, Box([-umax], [umax]))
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
    P = b.as_polytope()
    assert P.n_constraints == 6 and np.allclose(P.support(D), b.support(D))
    assert b.contains([0.0, 0.1, 2.0]) and not b.contains([0.0, 0.6, 2.0])
    assert b.contains(np.array([[0, 0.1, 2], [2, 0, 2]])).tolist() == [True, False]
    assert b.contains([1.0 + 1e-12, 0.5, 2.0])


# ----------------------------------------------------------------------------------------------
# Zonotope
# ----------------------------------------------------------------------------------------------


def test_zonotope_support_matches_vertex_enumeration_3d():
    rng = np.random.default_rng(0)
    Z = Zonotope(rng.standard_normal(3), rng.standard_normal((3, 6)))
    V = Z.vertices()
    D = _unit_dirs(rng, 200, 3)
    assert np.allclose(Z.support(D), (D @ V.T).max(axis=1), atol=1e-12)
    # the enumeration returned extreme points only, each a maximiser for some direction
    assert V.shape[0] < 2**6
    # linear map, Minkowski sum, interval hull, box conversion
    M = rng.standard_normal((3, 3))
    assert np.allclose((M @ Z).support(D), Z.support(D @ M))
    Z2 = Zonotope.from_box(Box([-1, 0, 0], [1, 2, 0]))
    assert Z2.n_generators == 2
    assert np.allclose((Z + Z2).support(D), Z.support(D) + Z2.support(D))
    assert np.allclose((Z + Box([-1, 0, 0], [1, 2, 0])).support(D), (Z + Z2).support(D))
    hull = Z.interval_hull()
    assert np.allclose(hull.hi, V.max(axis=0)) and np.allclose(hull.lo, V.min(axis=0))
    assert Z.contains(Z.center) and not Z.contains(hull.hi + 1.0)
    P = Z.to_polytope()
    assert np.allclose(P.support(D[:20]), Z.support(D[:20]), atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Reachable sets and tightening
# ----------------------------------------------------------------------------------------------


def _random_stable(rng, n, rho=0.9):
    M = rng.standard_normal((n, n))
    return rho * M / np.max(np.abs(np.linalg.eigvals(M)))


def test_reach_support_equals_explicit_zonotopes_10d():
    rng = np.random.default_rng(1)
    n, N = 10, 5
    Af = _random_stable(rng, n)
    r = rng.uniform(0.0, 0.1, n)
    W = Box.symmetric(r)
    D = _unit_dirs(rng, 30, n)
    h = reach_support(Af, r, D, N)
    h_gen = reach_support(Af, np.diag(r), D, N)
    assert h.shape == (N + 1, 30) and np.allclose(h, h_gen, rtol=1e-13, atol=1e-15)
    R = Zonotope.point(np.zeros(n))
    for i in range(N + 1):
        assert np.allclose(h[i], R.support(D), rtol=1e-12, atol=1e-15)
        R = Af @ R + W
    # single direction, N = 0, non-centred W
    assert np.allclose(reach_support(Af, r, D[0], N), h[:, 0])
    assert np.allclose(reach_support(Af, r, D, 0), 0.0)
    c = rng.standard_normal(n) * 0.01
    Wc = Zonotope(c, np.diag(r))
    R = Zonotope.point(np.zeros(n))
    for _ in range(N):
        R = Af @ R + Wc
    assert np.allclose(reach_support(Af, r, D, N, W_center=c)[N], R.support(D))


def test_reach_support_bounds_monte_carlo_and_is_attained():
    rng = np.random.default_rng(2)
    n, N, S = 10, 5, 100_000
    Af = _random_stable(rng, n)
    r = rng.uniform(0.01, 0.1, n)
    D = _unit_dirs(rng, 30, n)
    h = reach_support(Af, r, D, N)
    # Monte Carlo: disturbance vertices (random signs) are the extreme points of W
    e = np.zeros((S, n))
    for i in range(1, N + 1):
        w = r * rng.choice([-1.0, 1.0], size=(S, n))
        e = e @ Af.T + w
        proj = e @ D.T
        assert np.all(proj <= h[i] + 1e-12)
        assert np.all(proj.max(axis=0) >= 0.5 * h[i])
    # the worst-case sequence w_j = r * sign(Af^(N-1-j)' d) attains the support exactly
    for k, d in enumerate(D):
        x = np.zeros(n)
        for j in range(N):
            x = Af @ x + r * np.sign(np.linalg.matrix_power(Af, N - 1 - j).T @ d)
        assert d @ x == pytest.approx(h[N, k], rel=1e-12)


def test_reach_support_of_mapped_and_tighten():
    rng = np.random.default_rng(3)
    n, N = 10, 5
    Af = _random_stable(rng, n)
    Kmat = rng.standard_normal((2, n))
    r = rng.uniform(0.0, 0.1, n)
    h = reach_support_of_mapped(Kmat, Af, r, N)
    assert h.shape == (N + 1, 4)
    R = Zonotope.point(np.zeros(n))
    V = Box([-13.0, -15.0], [13.0, 15.0]).as_polytope()
    for i in range(N + 1):
        assert np.allclose(h[i], (Kmat @ R).support(V.A), rtol=1e-12, atol=1e-15)
        R = Af @ R + Box.symmetric(r)
    E = np.vstack([np.eye(2), -np.eye(2)])
    assert np.allclose(reach_support_of_mapped(Kmat, Af, r, N, directions=E), h)
    fb = tighten(V.A, V.b, h)
    assert fb.shape == (N + 1, 4) and np.allclose(fb[0], V.b)


def test_pontryagin_box_minus_box_is_analytic():
    X = Box([-1.0, -2.0, 0.0], [1.0, 3.0, 1.0])
    S = Box([-0.1, -0.5, 0.0], [0.2, 0.5, 0.3])
    P = X.as_polytope()
    b_callable = tighten(P.A, P.b, S.support)
    b_values = tighten(P.A, P.b, S.support(P.A))
    expected = Box(X.lo - S.lo, X.hi - S.hi).as_polytope()
    assert np.allclose(b_callable, expected.b) and np.allclose(b_values, expected.b)
    # the Pontryagin difference as a set: x + S subset X for its vertices
    D = P.pontryagin_difference(S.support)
    for v in D.vertices():
        assert np.all(X.contains(v + S.vertices(), tol=1e-12))
    with pytest.raises(ValueError):
        tighten(P.A, P.b, np.zeros(3))


# ----------------------------------------------------------------------------------------------
# Polytope
# ----------------------------------------------------------------------------------------------


def test_polytope_lp_queries():
    P = Box([-1.0, -2.0], [3.0, 2.0]).as_polytope()
    c, r = P.chebyshev_center()
    assert r == pytest.approx(2.0) and c[1] == pytest.approx(0.0)
    bb = P.bounding_box()
    assert np.allclose(bb.lo, [-1, -2]) and np.allclose(bb.hi, [3, 2])
    assert not P.is_empty()
    Q = P & Polytope([[1.0, 0.0]], [-2.0])
    assert Q.is_empty()
    with pytest.raises(SetComputationError):
        Q.support([1.0, 0.0])
    half = Polytope([[1.0, 0.0]], [1.0])
    assert half.support([0.0, 1.0]) == np.inf
    with pytest.raises(SetComputationError):
        half.bounding_box()
    with pytest.raises(SetComputationError):
        half.vertices()
    assert P.contains([0.0, 0.0]) and not P.contains([4.0, 0.0])
    small = Box([0.0, 0.0], [1.0, 1.0]).as_polytope()
    assert small.issubset(P) and P.issuperset(small) and not P.issubset(small)
    assert small.equals(Polytope.from_vertices(small.vertices()))
    V = P.vertices()
    assert V.shape == (4, 2) and _hausdorff(V, Box([-1, -2], [3, 2]).vertices()) < 1e-12
    E = Polytope.from_bounds([-1, -np.inf], [1, np.inf])
    assert E.n_constraints == 2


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
    assert Pr.equals(P)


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
    assert res.polytope.equals(X1)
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
    assert _hausdorff(Om.vertices(), V_ref) < 1e-7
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
    x = Om.vertices()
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


def test_max_rpi_polytopic_certified_and_sandwiched():
    A, B, K, X, W = _di_setup(w=0.02)
    maps = _di_maps(K, 0.02)
    box = max_rpi(maps, W, X, spread_bound="box")
    lp = max_rpi(maps, W, X, spread_bound="lp")
    exact = max_rpi(maps, W, X, method="exact")
    for res in (box, lp, exact):
        assert res.certified and res.slack.shape == (4,) and np.all(res.slack <= 1e-7)
    # inner (spread) subset exact subset outer (maximal RPI of the mean map); lp bound is tighter
    assert box.polytope.issubset(lp.polytope)
    assert lp.polytope.issubset(exact.polytope)
    assert exact.polytope.issubset(lp.outer)
    # exact method equals the literal polytopic iteration done with cdd
    V_ref = _naive_cdd_max_rpi(maps, W, X)
    assert _hausdorff(exact.polytope.vertices(), V_ref) < 1e-7
    # large vertex spread (10 %): the box bound empties the set, the LP bound ("auto") does not
    maps10 = _di_maps(K, 0.1)
    with pytest.raises(SetComputationError, match="spread"):
        max_rpi(maps10, W, X, spread_bound="box")
    auto = max_rpi(maps10, W, X)
    exact10 = max_rpi(maps10, W, X, method="exact")
    assert auto.certified and exact10.certified
    assert auto.polytope.issubset(exact10.polytope)
    assert exact10.polytope.issubset(auto.outer)


def test_max_rpi_errors():
    A, B, K, X, W = _di_setup()
    Af = A + B @ K
    with pytest.raises(SetComputationError, match="empty"):
        max_rpi([Af], Box.symmetric([0.2, 0.2]), X)
    with pytest.raises(SetComputationError, match="converge"):
        max_rpi([Af], W, X, max_iter=2)
    with pytest.raises(SetComputationError, match="unbounded"):
        max_rpi([0.5 * np.eye(2)], W, Polytope.from_bounds([-1, -np.inf], [1, np.inf]))
    with pytest.raises(SetComputationError, match="origin"):
        max_rpi([Af], Box([0.01, 0.01], [0.02, 0.02]), X)


def test_terminal_tightened():
    A, B, K, X, W = _di_setup()
    Af = A + B @ K
    res = max_rpi([Af], W, X)
    h = reach_support(Af, W.radius, res.A, 5)
    T = terminal_tightened(res, h[5])
    assert np.allclose(T.b, res.b - h[5]) and not T.is_empty()
    # x in Omega (-) R_5 implies x + R_5 subset Omega (check on vertices with the R_5 zonotope)
    R = Zonotope.point(np.zeros(2))
    for _ in range(5):
        R = Af @ R + W
    VR = R.vertices()
    for v in T.vertices():
        assert np.all(res.polytope.contains(v + VR, tol=1e-9))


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
    E = Polytope.from_bounds([-1, -1, -0.5, -0.5] + [-np.inf] * 6, [1, 1, 0.5, 0.5] + [np.inf] * 6)
    V = Box([-13.0, -15.0], [13.0, 15.0])
    X = E
    for Ki in gains:
        X = X & Polytope.from_mapped_box(Ki, V)
    return maps, gains, E, X


def test_max_rpi_10d_paper_W_is_empty():
    """With W of the paper (remaining six components zero, the least restrictive choice) the minimal
    RPI set of the mean closed loop already leaves E, so no invariant set exists."""
    maps, gains, E, X = _stress_case()
    r = np.concatenate([_W_PAPER, np.zeros(6)])
    A_bar = np.mean(maps, axis=0)
    h, _ = mrpi_support(A_bar, r, np.vstack([np.eye(10)[:4], gains[0]]))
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
    assert res.certified and elapsed < 60.0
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


def test_reach_support_online_timing():
    maps, gains, E, X = _stress_case()
    r = np.concatenate([0.4 * _W_PAPER, np.full(6, 1e-3)])
    D = np.random.default_rng(7).standard_normal((30, 10))
    n = 2000
    t = min(timeit.repeat(lambda: reach_support(maps[0], r, D, 5), number=n, repeat=5)) / n
    print(f"\nreach_support (10-D, N=5, 30 directions): {t * 1e6:.1f} us per call")
    assert t < 1e-3
