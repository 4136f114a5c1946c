"""The invariant set of the tube MPC (Sec. 4.6): the maximal robust positively invariant set (30)
of all vertex closed loops of the polytopic model at once, with an LP certificate.

The constraint tightening (28), (29), (31) by the support functions of the reachable sets (27) is
part of the compiled online step (:mod:`tiltrotor.control.mpc`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..build.progress import stage
from .polytope import (
    LP_CALLS,
    LP_INFEASIBLE,
    LP_OPTIMAL,
    LP_RETRIES,
    Box,
    LinearProgram,
    Polytope,
    SetComputationError,
)

__all__ = ["RPIResult", "dual_bound", "max_rpi"]


@dataclass(frozen=True, eq=False)
class RPIResult:
    """Result of :func:`max_rpi`.

    Attributes
    ----------
    polytope : Polytope
        Irredundant H-representation of the invariant set (unit-norm rows).
    iterations : int
        Number of iterations of the last pass (the pre-set depth ``k`` at which it converged).
    time_s : float
        Wall-clock time of the whole computation, including the certificate.
    slack : (n_maps,) ndarray
        Worst invariance slack per vertex map,
        ``max_j [max_{x in Omega} F_j A_i x + h_W(F_j') - f_j]`` (``<= 0`` means invariant); each
        maximum by LP, or where the LP reports a violation the smaller weak-duality bound
        (:func:`dual_bound`).
    certified : bool
        All LP checks passed: ``slack <= cert_tol``, ``Omega subset X`` up to ``cert_tol``, origin in
        the interior.
    containment_slack : float
        ``max_j [h_Omega(X_j) - x_j]`` over the rows of ``X`` (``<= 0`` means ``Omega subset X``).
    interior_margin : float
        Euclidean distance from the origin to the boundary (``min_j f_j`` of the unit-norm rows).
    chebyshev_radius : float
    outer : Polytope or None
        The maximal RPI set of the mean map for the nominal ``W``, an outer
        bound of the exact polytopic maximal RPI set (``polytope subset exact subset outer``).
    spread_box : Box or None
        Box ``B`` (bounding box of ``outer``) used to bound ``D_i x``.
    bounding_box : Box or None
        Bounding box of ``polytope`` (inside ``spread_box``).
    n_lp : int
        Number of LPs solved.
    n_lp_retries : int
        Of those, the LPs the warm-started model left undecided and the cold ladder solved
        (:data:`tiltrotor.control.lp.LP_RETRIES`).
    """

    polytope: Polytope
    iterations: int
    time_s: float
    slack: np.ndarray
    certified: bool
    containment_slack: float
    interior_margin: float
    chebyshev_radius: float
    outer: Polytope | None = None
    spread_box: Box | None = None
    bounding_box: Box | None = None
    n_lp: int = 0
    n_lp_retries: int = 0

    @property
    def A(self) -> np.ndarray:
        """Constraint rows ``F``, shape ``(q, n)``."""
        return self.polytope.A

    @property
    def b(self) -> np.ndarray:
        """Right-hand side ``f``, shape ``(q,)``."""
        return self.polytope.b

    @property
    def n_halfspaces(self) -> int:
        """Number of half-spaces ``q``."""
        return self.polytope.n_constraints

    @property
    def worst_slack(self) -> float:
        """``max(slack)``."""
        return float(np.max(self.slack))


def _support_fn(W: Box) -> Callable[[np.ndarray], np.ndarray]:
    if not isinstance(W, Box):
        raise TypeError("W must be a Box")
    return W.support


def _spread_support(
    h_W: Callable[[np.ndarray], np.ndarray],
    D: np.ndarray,
    B: Box,
    outer: Polytope | None,
) -> Callable[[np.ndarray], np.ndarray]:
    """Support of ``W' = W (+) conv(cup_i D_i S)`` for ``S`` = ``B`` (box) or ``outer`` (by LP).

    ``D`` has shape ``(n_maps, n, n)``. The box bound is ``max_i [y' D_i c_B + |y' D_i| r_B]``. With
    ``outer`` (a polytope inside ``B``) the bound is ``max_i h_outer(D_i' y)``, one LP per direction
    and map, used only where the box bound is not negligible compared with ``h_W(y)`` (elsewhere the
    box bound, which is an upper bound too, is kept).
    """
    cB, rB = B.center, B.radius

    def h_ext(Y: np.ndarray) -> np.ndarray:
        YD = Y @ D  # (n_maps, m, n)
        hb = YD @ cB + np.abs(YD) @ rB  # (n_maps, m)
        hw = h_W(Y)
        if outer is not None:
            use = hb > 1e-3 * hw + 1e-12
            for i, j in zip(*np.nonzero(use), strict=True):
                hb[i, j] = min(hb[i, j], outer.support(YD[i, j]))
        return hw + np.max(hb, axis=0)

    return h_ext


def _max_rpi_single(
    A: np.ndarray,
    h_dist: Callable[[np.ndarray], np.ndarray],
    F: np.ndarray,
    f: np.ndarray,
    max_iter: int,
    tol: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Incremental maximal RPI set of ``x+ = A x + w`` in ``{F x <= f}`` (Kolmanovsky-Gilbert).

    ``O_k = {x : F A^l x <= f - sum_{j<l} h_W(A^j' F') , l = 0..k}``. At step ``k`` only the rows
    ``F A^k`` are considered and each is kept only if it is not redundant for ``O_{k-1}`` (one LP, or
    none if a bounding box of ``O_{k-1}`` already shows redundancy). The iteration stops when all new
    rows are redundant: then ``O_k = O_{k-1}`` and hence ``O_inf = O_{k-1}``.

    ``F`` must have unit-norm rows. Returns the rows of ``O_inf`` and the converged depth.
    """
    with stage("terminal set (30): maximal RPI iteration", total=max_iter) as progress:
        return _max_rpi_iterate(A, h_dist, F, f, max_iter, tol, progress)


def _max_rpi_iterate(A, h_dist, F, f, max_iter, tol, progress):
    """The iteration of :func:`_max_rpi_single`, one ``progress.advance()`` per depth."""
    n = A.shape[0]
    cur_A, cur_b = F.copy(), f.copy()
    G = F.copy()
    s = np.zeros(F.shape[0])
    box: Box | None = None
    next_box = 1
    for k in range(1, max_iter + 1):
        progress.advance()
        s += h_dist(G)
        G = G @ A
        rhs = f - s
        if np.any(rhs < 0.0):
            j = int(np.argmin(rhs))
            raise SetComputationError(
                f"maximal RPI set is empty: at depth {k} the disturbance accumulated along row {j} "
                f"of X is {s[j]:.6g} > {f[j]:.6g}: the support of the minimal RPI set exceeds X "
                "(for an unstable map: the set cannot contain the origin)"
            )
        nrm = np.linalg.norm(G, axis=1)
        nz = nrm > 1e-300
        Gn = G[nz] / nrm[nz, None]
        rn = rhs[nz] / nrm[nz]
        undecided = np.ones(Gn.shape[0], dtype=bool)
        if box is not None:
            ub = Gn @ box.center + np.abs(Gn) @ box.radius
            undecided = ub > rn
        new_rows = []
        todo = np.flatnonzero(undecided)
        # the rows so far and a probe row, each candidate's in turn (relaxed by 1)
        lp = LinearProgram(np.vstack([cur_A, Gn[todo[:1]]]), np.append(cur_b, np.inf))
        for j in todo:
            lp.set_row(-1, Gn[j], rn[j] + 1.0)
            status, val, _ = lp.maximize(Gn[j])
            if status == LP_INFEASIBLE:
                raise SetComputationError(f"maximal RPI set is empty (depth {k})")
            if val > rn[j] + tol:
                new_rows.append(j)
        if not new_rows:
            return cur_A, cur_b, k - 1
        cur_A = np.vstack([cur_A, Gn[new_rows]])
        cur_b = np.concatenate([cur_b, rn[new_rows]])
        if k >= next_box and cur_A.shape[0] > n:
            try:
                box = Polytope(cur_A, cur_b).bounding_box()
                next_box = 2 * k
            except SetComputationError:
                next_box = k + 1
    raise SetComputationError(f"maximal RPI iteration did not converge in {max_iter} iterations")


#: Distance [state units, unit-norm rows] within which a row counts as active at an LP's
#: maximiser in :func:`dual_bound`: far above the LP's accuracy (5e-9), far below the facets'
#: offsets (>= 0.26 on the hardware terminal set).
ACTIVE_TOL = 1e-6


def dual_bound(
    c: np.ndarray, F: np.ndarray, f: np.ndarray, x: np.ndarray, x_abs: np.ndarray
) -> float:
    """Weak-duality upper bound of ``max c'x s.t. F x <= f`` over a set inside ``|x| <= x_abs``.

    For any ``y >= 0``, ``c'x = y'F x + r'x <= y'f + |r|' x_abs`` with ``r = c - F'y``. ``y`` is
    the non-negative least-squares fit of ``F_A' y = c`` on the rows ``A`` active (within
    ``ACTIVE_TOL``) at the LP's maximiser ``x``. The bound holds whatever the accuracy of ``x``
    (a wrong active set only makes it looser), where the LP's own optimum is only as accurate as
    its solver: on the hardware design's terminal set (issue 31) HiGHS returns maximisers that
    violate a unit-norm row by 5e-9, worth 1.2e-7 along an objective of norm 22.75, where this
    bound is 1e-10.

    Parameters
    ----------
    c : (n,) ndarray
    F : (q, n) ndarray
        Unit-norm rows.
    f : (q,) ndarray
    x : (n,) ndarray
        The LP's maximiser.
    x_abs : (n,) ndarray
        Bound of ``|x|`` over the set (e.g. from its bounding box).
    """
    from scipy.optimize import nnls  # the designs' import, not every flight's

    act = np.flatnonzero(F @ x >= f - ACTIVE_TOL)
    y, _ = nnls(F[act].T, c)
    r = c - F[act].T @ y
    return float(y @ f[act] + np.abs(r) @ x_abs)


def _certified_max(lp: LinearProgram, c: np.ndarray, limit: float, x_abs) -> float:
    """``max c'x`` over the set ``{F x <= f}`` of ``lp`` by LP; where the LP's value exceeds
    ``limit`` (it reports a violation), the smaller :func:`dual_bound`, an upper bound that
    does not rest on the solver's accuracy."""
    status, val, x = lp.maximize(c)
    if status != LP_OPTIMAL:
        raise SetComputationError("certificate LP failed (empty or unbounded set)")
    if val > limit:
        val = min(val, dual_bound(c, lp.A, lp.b, x, x_abs))
    return val


def _certify(
    P: Polytope,
    maps: np.ndarray,
    h_W: Callable[[np.ndarray], np.ndarray],
    X: Polytope,
    box: Box,
) -> tuple[np.ndarray, float, float, float]:
    """LP certificate: invariance slack per map, containment slack in ``X``, interior margin and
    Chebyshev radius. Each maximum the LP reports beyond its limit is checked by a weak-duality
    bound (:func:`_certified_max`); ``box`` (doubled) bounds ``|x|`` for it."""
    F, f = P.A, P.b
    hW = h_W(F)
    x_abs = np.abs(box.center) + 2.0 * box.radius
    slack = np.empty(len(maps))
    lp = LinearProgram(F, f)
    for i, Ai in enumerate(maps):
        worst = -np.inf
        for j in range(F.shape[0]):
            val = _certified_max(lp, F[j] @ Ai, f[j] - hW[j], x_abs)
            worst = max(worst, val + hW[j] - f[j])
        slack[i] = worst
    XA, Xb = X.A, X.b
    ub = XA @ box.center + np.abs(XA) @ box.radius - Xb
    cont = -np.inf
    for j in range(XA.shape[0]):
        if ub[j] <= 0.0:  # the bounding box already lies inside the half-space
            cont = max(cont, ub[j])
            continue
        val = _certified_max(lp, XA[j], Xb[j], x_abs)
        cont = max(cont, val - Xb[j])
    _, r = P.chebyshev_center()
    margin = float(np.min(f / np.linalg.norm(F, axis=1)))
    return slack, float(cont), margin, float(r)


def _checked_maps(
    A_list: Sequence[np.ndarray] | np.ndarray, W: Box, X: Polytope
) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """The vertex maps as one ``(n_maps, n, n)`` array and the support function of ``W``,
    after checking the shapes and that ``W`` contains the origin.

    Raises
    ------
    ValueError
        If the maps are not square or their dimension differs from that of ``W`` or ``X``.
    TypeError
        If ``W`` is not a :class:`Box`.
    SetComputationError
        If ``W`` does not contain the origin.
    """
    maps = np.asarray(A_list, dtype=float)
    if maps.ndim == 2:
        maps = maps[None]
    if maps.ndim != 3 or maps.shape[1] != maps.shape[2]:
        raise ValueError("A_list must be a sequence of square matrices")
    n = maps.shape[1]
    if X.dim != n or W.dim != n:
        raise ValueError("dimension mismatch between maps, W and X")
    h_W = _support_fn(W)
    if not W.contains(np.zeros(n)):
        raise SetComputationError("W must contain the origin")
    return maps, h_W


def _interior_rows(X: Polytope, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """The irredundant rows ``(F, f)`` of ``X`` (unit norm), shapes ``(q, n)`` and ``(q,)``,
    after checking that the origin is in its interior (every ``f_j > tol``)."""
    Xn = X.remove_redundancy(tol)
    F, f = Xn.A, Xn.b
    if np.any(f <= tol):
        raise SetComputationError("the origin is not in the interior of X")
    return F, f


def _mean_map_set(
    A_bar: np.ndarray,
    h_W: Callable[[np.ndarray], np.ndarray],
    F: np.ndarray,
    f: np.ndarray,
    max_iter: int,
    tol: float,
) -> tuple[Polytope, Box, int]:
    """Step 1 of :func:`max_rpi`: the maximal RPI set ``O`` of the mean map ``A_bar`` (an outer
    bound of the exact set), its bounding box ``B`` and the converged depth.

    Raises
    ------
    SetComputationError
        If ``O`` is empty or unbounded.
    """
    OA, Ob, it = _max_rpi_single(A_bar, h_W, F, f, max_iter, tol)
    outer = Polytope(OA, Ob)
    try:
        B = outer.bounding_box()
    except SetComputationError as exc:
        raise SetComputationError(
            "maximal RPI set of the mean map is unbounded (is the pair (A, F) observable?)"
        ) from exc
    return outer, B, it


def _spread_set(
    A_bar: np.ndarray,
    D: np.ndarray,
    h_W: Callable[[np.ndarray], np.ndarray],
    B: Box,
    outer: Polytope,
    F: np.ndarray,
    f: np.ndarray,
    max_iter: int,
    tol: float,
    spread_bound: str,
    spread_gap: float,
) -> tuple[Polytope, int, Box]:
    """Step 2 of :func:`max_rpi`: the maximal RPI set of ``A_bar`` for ``W (+) conv(cup_i D_i S)``,
    with the box bound first and (for ``"auto"``, if the box pass fails or loses more than
    ``spread_gap`` of the bounding box of ``outer``) the LP bound.

    ``D`` has shape ``(n_maps, n, n)``; ``outer`` is the irredundant set of the mean map, ``B``
    its bounding box. Returns the irredundant set, its converged depth and its bounding box.

    Raises
    ------
    SetComputationError
        If no pass gives a set (the vertex-spread bound is too conservative).
    """
    P, it, err, bbox = None, 0, None, None
    for bound in ("box", "lp"):
        if spread_bound not in ("auto", bound):
            continue
        h_ext = _spread_support(h_W, D, B, outer if bound == "lp" else None)
        try:
            OA, Ob, it_b = _max_rpi_single(A_bar, h_ext, F, f, max_iter, tol)
        except SetComputationError as exc:
            err = exc
            continue
        P, it = Polytope(OA, Ob).remove_redundancy(tol), it_b
        bbox = P.bounding_box()
        # relative loss of the bounding box compared with the outer set
        loss = np.max((B.radius - bbox.radius) / np.maximum(B.radius, 1e-300))
        if spread_bound != "auto" or loss <= spread_gap:
            break
    if P is None:
        raise SetComputationError(
            f"spread method: {err}. The maximal RPI set of the mean map is non-empty, so "
            "the vertex-spread bound is too conservative (reduce W or the vertex spread)"
        ) from err
    return P, it, bbox


def max_rpi(
    A_list: Sequence[np.ndarray] | np.ndarray,
    W: Box,
    X: Polytope,
    max_iter: int = 500,
    tol: float = 1e-9,
    *,
    cert_tol: float = 1e-7,
    spread_bound: str = "auto",
    spread_gap: float = 0.05,
) -> RPIResult:
    """Maximal robust positively invariant set of ``x+ = A_i x + w``, ``w in W``, for all maps ``A_i``.

    This is the set of (30)-(31): the largest set ``Omega subset X`` with ``A_i Omega (+) W subset
    Omega`` for every vertex map ``A_i`` (the closed loops ``A_hat_i + B_hat_i K_i``), hence for every
    convex combination of them.

    Method
    ------
        Write ``A_i = A_bar + D_i`` with ``A_bar`` the mean map, so ``sum_i D_i = 0``.

        1. Compute ``O = MRPI(A_bar, W, X)`` with the incremental algorithm. Every set that is RPI
           for all ``A_i`` is RPI for ``A_bar`` (convexity), so the exact polytopic set is contained
           in ``O``; if ``O`` is empty so is the exact set. Let ``B`` be the bounding box of ``O``.
        2. For ``x in S`` (``S = B`` or ``S = O``), ``D_i x in D_i S``, whose convex hull over ``i``
           has support ``max_i h_S(D_i' d) >= 0`` (non-negative because ``sum_i D_i = 0``). Treat it
           as extra disturbance, ``W' = W (+) conv(cup_i D_i S)``, and compute
           ``Omega = MRPI(A_bar, W', X)``. Since ``W'`` contains ``W``, ``Omega subset O subset S``,
           hence for ``x in Omega``: ``A_i x + w = A_bar x + (D_i x + w)`` with ``D_i x + w in W'``,
           so ``Omega`` is RPI for all ``A_i``: ``Omega subset exact subset O`` (no fixed-point
           iteration on ``B`` is needed). With ``S = B`` (``spread_bound="box"``) the bound is
           closed form, ``max_i [d' D_i c_B + |d' D_i| r_B]``; with ``S = O`` (``"lp"``) it is one
           LP per direction and map: tighter, about twice the time.

        Each pass adds only the rows ``F A_bar^k`` (one LP each), so the representation stays small.
    The result is certified by LP for every map exactly (each LP maximum beyond its limit checked
    by a weak-duality bound, :func:`dual_bound`):
    ``max_{x in Omega} F_j A_i x + h_W(F_j') <= f_j + cert_tol`` for all facets ``j`` and maps ``i``,
    ``Omega subset X`` and the origin in the interior.

    Parameters
    ----------
    A_list : sequence of (n, n) ndarrays or (n_maps, n, n) ndarray
        Vertex maps (closed-loop matrices).
    W : Box
        Disturbance set.
    X : Polytope
        Constraint set (e.g. ``E cap {K_i x in V for all i}``); may be unbounded if the maps make
        the invariant set bounded.
    max_iter : int
        Iteration cap of each pass.
    tol : float
        Redundancy tolerance (distance, unit-norm rows).
    cert_tol : float
        Tolerance of the final LP certificate.
    spread_bound : {"auto", "box", "lp"}
        Bound of ``D_i x`` for the spread method. ``"auto"`` uses the box bound and redoes the pass
        with the LP bound if the set is empty or its bounding box loses more than ``spread_gap``
        (relative, in some coordinate) against the bounding box of ``O``.
    spread_gap : float
        Threshold of ``"auto"``.

    Returns
    -------
    RPIResult

    Raises
    ------
    SetComputationError
        If the set is empty, unbounded, does not contain the origin in its interior, or the
        iteration does not converge within ``max_iter``.
    """
    t0 = time.perf_counter()
    lp0, retries0 = LP_CALLS[0], LP_RETRIES[0]
    maps, h_W = _checked_maps(A_list, W, X)
    F, f = _interior_rows(X, tol)
    bbox: Box | None = None
    A_bar = maps.mean(axis=0)
    D = maps - A_bar
    outer, B, it = _mean_map_set(A_bar, h_W, F, f, max_iter, tol)
    if np.any(np.abs(D) > 0):
        if spread_bound not in ("auto", "box", "lp"):
            raise ValueError(f"unknown spread_bound {spread_bound!r}")
        outer = outer.remove_redundancy(tol)
        P, it, bbox = _spread_set(
            A_bar, D, h_W, B, outer, F, f, max_iter, tol, spread_bound, spread_gap
        )
    else:  # a single map: no spread, one pass
        P = outer = outer.remove_redundancy(tol)
    try:
        bbox = P.bounding_box() if bbox is None else bbox
    except SetComputationError as exc:
        raise SetComputationError("maximal RPI set is unbounded") from exc
    slack, cont, margin, r = _certify(P, maps, h_W, X.normalized(), bbox)
    certified = bool(np.all(slack <= cert_tol) and cont <= cert_tol and margin > tol and r > 0)
    if margin <= tol:
        raise SetComputationError("the origin is not in the interior of the invariant set")
    return RPIResult(
        polytope=P,
        iterations=it,
        time_s=time.perf_counter() - t0,
        slack=slack,
        certified=certified,
        containment_slack=cont,
        interior_margin=margin,
        chebyshev_radius=r,
        outer=outer,
        spread_box=B,
        bounding_box=bbox,
        n_lp=LP_CALLS[0] - lp0,
        n_lp_retries=LP_RETRIES[0] - retries0,
    )
