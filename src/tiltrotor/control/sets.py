"""Convex sets for the tube-based MPC: boxes, zonotopes, H-polytopes and invariant sets.

This module implements the set computations of Sec. 4.5-4.6 of the paper:

* the reachable sets of the mismatch error (27), ``R_0 = {0}``, ``R_{i+1} = A_f R_i (+) W``, through
  their support functions (:func:`reach_support`, :func:`reach_support_of_mapped`), cheap enough to be
  evaluated online at every outer-loop step;
* the Pontryagin differences of the constraint tightening (28), (29) and (31)
  (:func:`tighten`, :func:`terminal_tightened`);
* the maximal robust positively invariant set of the iteration (30) for all vertex maps of the polytopic
  model at once (:func:`max_rpi`), with an LP certificate.

Conventions
-----------
* ``n`` is the state dimension. A set of directions is an array of shape ``(m, n)`` whose rows are the
  directions; a single direction has shape ``(n,)``.
* A polytope is stored in half-space form ``{x : A x <= b}`` (:class:`Polytope`).
* Support function: ``h_S(d) = sup_{x in S} d' x``. For the Pontryagin difference of a polytope,
  ``{x : F x <= f} (-) S = {x : F x <= f - h_S(F_rows)}`` (exact for any set ``S``).
* All linear programs are solved with HiGHS through :func:`scipy.optimize.linprog`. ``pycddlib`` is only
  used for vertex enumeration in low dimension (tests, plots).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

__all__ = [
    "SetComputationError",
    "Box",
    "Zonotope",
    "Polytope",
    "RPIResult",
    "reach_support",
    "reach_support_of_mapped",
    "mrpi_support",
    "tighten",
    "terminal_tightened",
    "max_rpi",
    "lp_call_count",
]


class SetComputationError(RuntimeError):
    """A set computation failed: empty or unbounded set, LP failure or no convergence."""


# ----------------------------------------------------------------------------------------------
# Linear programming helpers
# ----------------------------------------------------------------------------------------------

_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
_LP_CALLS = [0]

_OPTIMAL, _INFEASIBLE, _UNBOUNDED = 0, 2, 3


def lp_call_count() -> int:
    """Number of linear programs solved by this module since the interpreter started."""
    return _LP_CALLS[0]


def _lp_max(c: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[int, float, np.ndarray | None]:
    """Solve ``max c'x s.t. A x <= b`` (free variables) with HiGHS.

    Returns
    -------
    status : int
        0 optimal, 2 infeasible, 3 unbounded.
    value : float
        Optimal value (``-inf`` if infeasible, ``+inf`` if unbounded).
    x : (n,) ndarray or None
        Maximiser when optimal.
    """
    _LP_CALLS[0] += 1
    res = None
    for method in ("highs-ds", "highs-ipm"):
        res = linprog(-c, A_ub=A, b_ub=b, bounds=(None, None), method=method, options=_LP_OPTIONS)
        if res.status == 0:
            return _OPTIMAL, float(-res.fun), res.x
        if res.status == 2:
            return _INFEASIBLE, -np.inf, None
        if res.status == 3:
            return _UNBOUNDED, np.inf, None
    raise SetComputationError(f"LP failed (status {res.status}): {res.message}")


def _as_directions(d: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
    """Return directions as an ``(m, n)`` array and whether a single direction was given."""
    d = np.asarray(d, dtype=float)
    single = d.ndim == 1
    d2 = d[None, :] if single else d
    if d2.ndim != 2 or d2.shape[1] != n:
        raise ValueError(f"expected shape (n,) or (m, n) with n={n}, got {d.shape}")
    return d2, single


def _normalize_rows(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scale the rows of ``A x <= b`` to unit Euclidean norm.

    Returns
    -------
    A_n : (q', n) ndarray
    b_n : (q',) ndarray
    zero_rhs : (z,) ndarray
        Right-hand sides of the rows with zero normal (dropped from ``A_n``): ``0 <= b``.
    """
    nrm = np.linalg.norm(A, axis=1)
    nz = nrm > 0.0
    return A[nz] / nrm[nz, None], b[nz] / nrm[nz], b[~nz]


def _dedupe_rows(A: np.ndarray, b: np.ndarray, dup_tol: float) -> np.ndarray:
    """Indices of the rows to keep after merging (near-)identical normalised rows.

    Rows whose normals agree after rounding to a grid of ``dup_tol`` are merged, keeping the smallest
    right-hand side. Costs one sort, no LP.
    """
    if A.shape[0] <= 1:
        return np.arange(A.shape[0])
    key = np.round(A / dup_tol).astype(np.int64) if dup_tol > 0 else A
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.lexsort((b, inv))  # group by key, then increasing b
    first = np.ones(order.size, dtype=bool)
    first[1:] = inv[order[1:]] != inv[order[:-1]]
    return np.sort(order[first])


# ----------------------------------------------------------------------------------------------
# Box
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Box:
    """Axis-aligned box ``{x : lo <= x <= hi}``.

    Parameters
    ----------
    lo, hi : (n,) array_like
        Finite bounds with ``lo <= hi`` (a degenerate box with ``lo == hi`` is allowed).
    """

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        lo = np.array(self.lo, dtype=float, ndmin=1)
        hi = np.array(self.hi, dtype=float, ndmin=1)
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError(f"lo and hi must be 1-D of equal shape, got {lo.shape}, {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("box bounds must be finite")
        if np.any(lo > hi):
            raise ValueError("box bounds must satisfy lo <= hi")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def symmetric(cls, radius: np.ndarray, center: np.ndarray | None = None) -> Box:
        """Box ``center + [-radius, radius]``; ``radius`` of shape ``(n,)``, non-negative."""
        r = np.asarray(radius, dtype=float)
        c = np.zeros_like(r) if center is None else np.asarray(center, dtype=float)
        if np.any(r < 0):
            raise ValueError("radius must be non-negative")
        return cls(c - r, c + r)

    @property
    def dim(self) -> int:
        """State dimension ``n``."""
        return self.lo.size

    @property
    def center(self) -> np.ndarray:
        """Centre, shape ``(n,)``."""
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> np.ndarray:
        """Half-widths, shape ``(n,)``."""
        return 0.5 * (self.hi - self.lo)

    def as_polytope(self) -> Polytope:
        """H-representation with rows ``[I; -I]`` and right-hand side ``[hi; -lo]`` (``2n`` rows)."""
        eye = np.eye(self.dim)
        return Polytope(np.vstack([eye, -eye]), np.concatenate([self.hi, -self.lo]))

    def as_zonotope(self) -> Zonotope:
        """The box as a zonotope (see :meth:`Zonotope.from_box`)."""
        return Zonotope.from_box(self)

    def support(self, d: np.ndarray) -> float | np.ndarray:
        """Support function ``h(d) = d' c + |d|' r``.

        Parameters
        ----------
        d : (n,) or (m, n) array_like
            One direction or ``m`` directions (rows).

        Returns
        -------
        float or (m,) ndarray
        """
        D, single = _as_directions(d, self.dim)
        h = D @ self.center + np.abs(D) @ self.radius
        return float(h[0]) if single else h

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool | np.ndarray:
        """Membership test with tolerance ``tol``; ``x`` of shape ``(n,)`` or ``(m, n)``."""
        X, single = _as_directions(x, self.dim)
        ok = np.all((X >= self.lo - tol) & (X <= self.hi + tol), axis=1)
        return bool(ok[0]) if single else ok

    def vertices(self) -> np.ndarray:
        """All ``2^n`` corners, shape ``(2^n, n)`` (low dimension only)."""
        n = self.dim
        if n > 20:
            raise ValueError("too many vertices")
        signs = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)
        return np.where(signs, self.hi, self.lo)


# ----------------------------------------------------------------------------------------------
# Zonotope
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Zonotope:
    """Zonotope ``{c + G s : ||s||_inf <= 1}``.

    Parameters
    ----------
    center : (n,) array_like
    generators : (n, p) array_like
        Generator matrix, one generator per column (``p`` may be 0).
    """

    center: np.ndarray
    generators: np.ndarray

    __array_ufunc__ = None  # let ``M @ Z`` dispatch to ``Zonotope.__rmatmul__``

    def __post_init__(self) -> None:
        c = np.array(self.center, dtype=float, ndmin=1)
        G = np.array(self.generators, dtype=float)
        if c.ndim != 1:
            raise ValueError("center must be 1-D")
        if G.size == 0:
            G = np.zeros((c.size, 0))
        if G.ndim == 1:
            G = G[:, None]
        if G.ndim != 2 or G.shape[0] != c.size:
            raise ValueError(f"generators must have shape ({c.size}, p), got {G.shape}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(G))):
            raise ValueError("zonotope data must be finite")
        c.setflags(write=False)
        G.setflags(write=False)
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "generators", G)

    @classmethod
    def from_box(cls, box: Box) -> Zonotope:
        """Zonotope of a box: centre ``box.center`` and one generator ``r_k e_k`` per non-flat side."""
        r = box.radius
        idx = np.flatnonzero(r > 0)
        G = np.zeros((box.dim, idx.size))
        G[idx, np.arange(idx.size)] = r[idx]
        return cls(box.center, G)

    @classmethod
    def point(cls, x: np.ndarray) -> Zonotope:
        """The singleton ``{x}``."""
        x = np.asarray(x, dtype=float)
        return cls(x, np.zeros((x.size, 0)))

    @property
    def dim(self) -> int:
        """State dimension ``n``."""
        return self.center.size

    @property
    def n_generators(self) -> int:
        """Number of generators ``p``."""
        return self.generators.shape[1]

    def linear_map(self, M: np.ndarray) -> Zonotope:
        """Image ``M Z = {M x : x in Z}`` for ``M`` of shape ``(k, n)``."""
        M = np.asarray(M, dtype=float)
        if M.ndim != 2 or M.shape[1] != self.dim:
            raise ValueError(f"map must have shape (k, {self.dim}), got {M.shape}")
        return Zonotope(M @ self.center, M @ self.generators)

    def __rmatmul__(self, M: np.ndarray) -> Zonotope:
        return self.linear_map(M)

    def minkowski_sum(self, other: Zonotope | Box | np.ndarray) -> Zonotope:
        """Minkowski sum with a zonotope, a box or a point (translation); generators are concatenated."""
        if isinstance(other, Box):
            other = Zonotope.from_box(other)
        if isinstance(other, Zonotope):
            if other.dim != self.dim:
                raise ValueError("dimension mismatch")
            return Zonotope(
                self.center + other.center, np.hstack([self.generators, other.generators])
            )
        v = np.asarray(other, dtype=float)
        if v.shape != (self.dim,):
            raise ValueError("translation must have shape (n,)")
        return Zonotope(self.center + v, self.generators)

    def __add__(self, other: Zonotope | Box | np.ndarray) -> Zonotope:
        return self.minkowski_sum(other)

    __radd__ = __add__

    def support(self, d: np.ndarray) -> float | np.ndarray:
        """Support function ``h(d) = d' c + sum_j |d' g_j|``.

        Parameters
        ----------
        d : (n,) or (m, n) array_like
            One direction or ``m`` directions (rows).

        Returns
        -------
        float or (m,) ndarray
        """
        D, single = _as_directions(d, self.dim)
        h = D @ self.center + np.abs(D @ self.generators).sum(axis=1)
        return float(h[0]) if single else h

    def interval_hull(self) -> Box:
        """Smallest box containing the zonotope: ``c +- sum_j |g_j|``."""
        r = np.abs(self.generators).sum(axis=1)
        return Box(self.center - r, self.center + r)

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        """Membership of one point ``x`` (shape ``(n,)``) by an LP feasibility problem."""
        x = np.asarray(x, dtype=float)
        p = self.n_generators
        if p == 0:
            return bool(np.all(np.abs(x - self.center) <= tol))
        _LP_CALLS[0] += 1
        res = linprog(
            np.zeros(p),
            A_eq=self.generators,
            b_eq=x - self.center,
            bounds=[(-1.0 - tol, 1.0 + tol)] * p,
            method="highs",
        )
        return res.status == 0

    def vertices(self, max_generators: int = 16) -> np.ndarray:
        """Vertices by enumerating the ``2^p`` sign combinations (low dimension, tests only).

        Returns
        -------
        (v, n) ndarray
            The extreme points (redundant points are removed with cdd).
        """
        p = self.n_generators
        if p > max_generators:
            raise ValueError(f"{p} generators: too many for vertex enumeration")
        if p == 0:
            return self.center[None, :].copy()
        signs = 2.0 * ((np.arange(2**p)[:, None] >> np.arange(p)) & 1) - 1.0
        pts = self.center + signs @ self.generators.T
        return _extreme_points(pts)

    def to_polytope(self) -> Polytope:
        """H-representation via cdd (low dimension, full-dimensional zonotopes only)."""
        return Polytope.from_vertices(self.vertices())


def _extreme_points(pts: np.ndarray) -> np.ndarray:
    """Extreme points of the convex hull of ``pts`` (shape ``(k, n)``) with cdd."""
    import cdd

    pts = np.unique(np.round(pts, 13), axis=0)
    if pts.shape[0] <= 1:
        return pts
    mat = cdd.matrix_from_array(
        np.hstack([np.ones((pts.shape[0], 1)), pts]), rep_type=cdd.RepType.GENERATOR
    )
    cdd.matrix_redundancy_remove(mat)
    arr = np.array(mat.array, dtype=float)
    return arr[:, 1:]


# ----------------------------------------------------------------------------------------------
# Polytope
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Polytope:
    """Convex polyhedron in half-space form ``{x : A x <= b}``.

    Parameters
    ----------
    A : (q, n) array_like
        Constraint normals (one per row).
    b : (q,) array_like
        Right-hand sides.

    Notes
    -----
    The set need not be bounded; methods that need boundedness (:meth:`bounding_box`,
    :meth:`vertices`) raise :class:`SetComputationError` otherwise.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        A = np.array(self.A, dtype=float)
        b = np.array(self.b, dtype=float, ndmin=1)
        if A.ndim == 1:
            A = A[None, :]
        if A.ndim != 2 or b.ndim != 1 or A.shape[0] != b.size:
            raise ValueError(f"A must be (q, n) and b (q,), got {A.shape}, {b.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("polytope data must be finite")
        A.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)

    # -- constructors ----------------------------------------------------------------------------

    @classmethod
    def from_box(cls, box: Box) -> Polytope:
        """Same as :meth:`Box.as_polytope`."""
        return box.as_polytope()

    @classmethod
    def from_bounds(cls, lo: np.ndarray, hi: np.ndarray) -> Polytope:
        """``{x : lo <= x <= hi}`` where infinite bounds give no row.

        Parameters
        ----------
        lo, hi : (n,) array_like
            Bounds, ``-inf`` / ``+inf`` allowed.
        """
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        eye = np.eye(lo.size)
        up = np.isfinite(hi)
        dn = np.isfinite(lo)
        return cls(np.vstack([eye[up], -eye[dn]]), np.concatenate([hi[up], -lo[dn]]))

    @classmethod
    def from_mapped_box(cls, M: np.ndarray, box: Box) -> Polytope:
        """Preimage ``{x : M x in box}`` with rows ``[M; -M]``, ``M`` of shape ``(k, n)``."""
        M = np.asarray(M, dtype=float)
        return cls(np.vstack([M, -M]), np.concatenate([box.hi, -box.lo]))

    @classmethod
    def from_vertices(cls, V: np.ndarray) -> Polytope:
        """Convex hull of points ``V`` (shape ``(k, n)``) as an H-polytope, with cdd."""
        import cdd

        V = np.asarray(V, dtype=float)
        mat = cdd.matrix_from_array(
            np.hstack([np.ones((V.shape[0], 1)), V]), rep_type=cdd.RepType.GENERATOR
        )
        poly = cdd.polyhedron_from_matrix(mat)
        ineq = cdd.copy_inequalities(poly)
        arr = np.array(ineq.array, dtype=float)
        if len(ineq.lin_set) > 0:
            raise SetComputationError("convex hull is not full-dimensional")
        return cls(-arr[:, 1:], arr[:, 0])

    # -- basic properties ------------------------------------------------------------------------

    @property
    def dim(self) -> int:
        """State dimension ``n``."""
        return self.A.shape[1]

    @property
    def n_constraints(self) -> int:
        """Number of half-spaces ``q``."""
        return self.A.shape[0]

    def normalized(self) -> Polytope:
        """Same set with unit-norm rows (zero rows with ``b >= 0`` dropped).

        Raises
        ------
        SetComputationError
            If a zero row has ``b < 0`` (the set is empty).
        """
        A, b, z = _normalize_rows(self.A, self.b)
        if np.any(z < 0):
            raise SetComputationError("polytope has a row 0'x <= b with b < 0: empty")
        return Polytope(A, b)

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool | np.ndarray:
        """Membership ``A x <= b + tol`` for ``x`` of shape ``(n,)`` or ``(m, n)``."""
        X, single = _as_directions(x, self.dim)
        ok = np.all(X @ self.A.T <= self.b + tol, axis=1)
        return bool(ok[0]) if single else ok

    def intersect(self, other: Polytope) -> Polytope:
        """Intersection (rows stacked, no redundancy removal)."""
        if other.dim != self.dim:
            raise ValueError("dimension mismatch")
        return Polytope(np.vstack([self.A, other.A]), np.concatenate([self.b, other.b]))

    __and__ = intersect

    def linear_preimage(
        self, M: np.ndarray, support: Callable | np.ndarray | None = None
    ) -> Polytope:
        """``{x : M x (+) S subset P}`` = ``{x : A M x <= b - h_S(A_rows)}``.

        Parameters
        ----------
        M : (n, k) array_like
            Linear map from ``R^k`` to ``R^n``.
        support : callable or (q,) array_like, optional
            Support function ``h_S`` (vectorised over rows) or its values on the rows of ``A``.
        """
        M = np.asarray(M, dtype=float)
        b = self.b if support is None else tighten(self.A, self.b, support)
        return Polytope(self.A @ M, b)

    def pontryagin_difference(self, support: Callable | np.ndarray) -> Polytope:
        """``P (-) S`` for a set ``S`` given by its support function or its values on the rows."""
        return Polytope(self.A, tighten(self.A, self.b, support))

    # -- LP based queries ------------------------------------------------------------------------

    def is_empty(self, tol: float = 0.0) -> bool:
        """``True`` if no ``x`` satisfies ``A x <= b + tol ||A_row||`` (one LP)."""
        A, b, z = _normalize_rows(self.A, self.b)
        if np.any(z < -tol):
            return True
        if A.shape[0] == 0:
            return False
        status, _, _ = _lp_max(np.zeros(self.dim), A, b + tol)
        return status == _INFEASIBLE

    def chebyshev_center(self, max_radius: float | None = None) -> tuple[np.ndarray, float]:
        """Centre and radius of the largest Euclidean ball inside the set (one LP).

        Parameters
        ----------
        max_radius : float, optional
            Cap on the radius (makes the LP bounded for sets containing arbitrarily large balls).

        Returns
        -------
        center : (n,) ndarray
        radius : float
            Negative if the set is empty (then ``center`` is the point of least violation).

        Raises
        ------
        SetComputationError
            If the set contains arbitrarily large balls, or has a zero row with ``b < 0``.
        """
        A, b, z = _normalize_rows(self.A, self.b)
        if np.any(z < 0):
            raise SetComputationError("polytope is empty (0'x <= b with b < 0)")
        n = self.dim
        Ar = np.hstack([A, np.ones((A.shape[0], 1))])
        c = np.zeros(n + 1)
        c[-1] = 1.0
        if max_radius is not None:
            Ar = np.vstack([Ar, c])
            b = np.concatenate([b, [max_radius]])
        status, val, x = _lp_max(c, Ar, b)
        if status == _UNBOUNDED:
            raise SetComputationError("Chebyshev ball is unbounded")
        if status != _OPTIMAL:
            raise SetComputationError("Chebyshev LP infeasible")
        return x[:n], val

    def support(self, d: np.ndarray) -> float | np.ndarray:
        """Support function by LP, ``+inf`` in unbounded directions.

        Parameters
        ----------
        d : (n,) or (m, n) array_like

        Returns
        -------
        float or (m,) ndarray

        Raises
        ------
        SetComputationError
            If the polytope is empty.
        """
        D, single = _as_directions(d, self.dim)
        out = np.empty(D.shape[0])
        for k, dk in enumerate(D):
            status, val, _ = _lp_max(dk, self.A, self.b)
            if status == _INFEASIBLE:
                raise SetComputationError("support of an empty polytope")
            out[k] = val
        return float(out[0]) if single else out

    def bounding_box(self) -> Box:
        """Smallest enclosing box (``2n`` LPs).

        Raises
        ------
        SetComputationError
            If the set is empty or unbounded.
        """
        n = self.dim
        eye = np.eye(n)
        h = self.support(np.vstack([eye, -eye]))
        if not np.all(np.isfinite(h)):
            raise SetComputationError("polytope is unbounded")
        return Box(np.minimum(-h[n:], h[:n]), np.maximum(-h[n:], h[:n]))

    def remove_redundancy(self, tol: float = 1e-9, dup_tol: float = 1e-12) -> Polytope:
        """Minimal H-representation (rows normalised to unit norm).

        Steps: normalise rows; merge (near-)duplicate rows by sorting (no LP); find certainly
        irredundant rows by ray shooting from the Chebyshev centre (no LP); finally one LP per
        remaining row: row ``i`` is redundant if ``max a_i x`` over the other kept rows is
        ``<= b_i + tol``.

        Parameters
        ----------
        tol : float
            Redundancy tolerance (a distance, since the rows are normalised). A removed row may cut
            the set by at most ``tol``.
        dup_tol : float
            Rounding grid for the duplicate detection of normalised rows.

        Raises
        ------
        SetComputationError
            If the polytope is empty.
        """
        A, b, z = _normalize_rows(self.A, self.b)
        if np.any(z < -tol):
            raise SetComputationError("polytope is empty")
        if A.shape[0] == 0:
            return Polytope(np.zeros((0, self.dim)), np.zeros(0))
        keep = _dedupe_rows(A, b, dup_tol)
        A, b = A[keep], b[keep]
        return Polytope(*_remove_redundant_rows(A, b, tol))

    # -- set comparisons -------------------------------------------------------------------------

    def issubset(self, other: Polytope, tol: float = 1e-7) -> bool:
        """``self subset other`` (up to ``tol``): ``h_self(a_j) <= b_j + tol ||a_j||`` for all rows
        of ``other`` (one LP per row of ``other``)."""
        if self.is_empty():
            return True
        A, b, z = _normalize_rows(other.A, other.b)
        if np.any(z < -tol):
            return False
        return bool(np.all(self.support(A) <= b + tol))

    def issuperset(self, other: Polytope, tol: float = 1e-7) -> bool:
        """``other subset self`` (up to ``tol``)."""
        return other.issubset(self, tol)

    def equals(self, other: Polytope, tol: float = 1e-7) -> bool:
        """Set equality up to ``tol`` (mutual containment by LP)."""
        return self.issubset(other, tol) and other.issubset(self, tol)

    def vertices(self) -> np.ndarray:
        """Vertices via cdd (low dimension only).

        Returns
        -------
        (v, n) ndarray

        Raises
        ------
        SetComputationError
            If the set is unbounded (rays or lines).
        """
        import cdd

        mat = cdd.matrix_from_array(
            np.hstack([self.b[:, None], -self.A]), rep_type=cdd.RepType.INEQUALITY
        )
        poly = cdd.polyhedron_from_matrix(mat)
        gen = cdd.copy_generators(poly)
        arr = np.array(gen.array, dtype=float).reshape(-1, self.dim + 1)
        if len(gen.lin_set) > 0 or np.any(arr[:, 0] == 0.0):
            raise SetComputationError("polytope is unbounded")
        return arr[:, 1:]


def _ray_shoot_irredundant(
    A: np.ndarray, b: np.ndarray, c: np.ndarray, n_rays: int, rng: np.random.Generator
) -> np.ndarray:
    """Rows that are certainly irredundant, found by shooting rays from an interior point ``c``.

    The first hyperplane hit by a ray (with a clear margin to the second one) carries a boundary point
    where all other constraints are slack, so that row is irredundant.
    """
    q, n = A.shape
    slack = b - A @ c
    dirs = np.vstack([A, rng.standard_normal((n_rays, n))])
    found = np.zeros(q, dtype=bool)
    for start in range(0, dirs.shape[0], 512):
        Dk = dirs[start : start + 512]
        AD = A @ Dk.T  # (q, r)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(AD > 1e-12, slack[:, None] / AD, np.inf)
        if q >= 2:
            part = np.partition(t, 1, axis=0)
            t1, t2 = part[0], part[1]
        else:
            t1, t2 = t[0], np.full(t.shape[1], np.inf)
        ok = np.isfinite(t1) & (t2 > t1 * (1.0 + 1e-7) + 1e-12)
        found[np.argmin(t, axis=0)[ok]] = True
    return found


def _remove_redundant_rows(
    A: np.ndarray, b: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """LP redundancy removal for normalised, de-duplicated rows (see :meth:`Polytope.remove_redundancy`)."""
    q, n = A.shape
    essential = np.zeros(q, dtype=bool)
    c, r = Polytope(A, b).chebyshev_center(max_radius=1.0)
    if r < -tol:
        raise SetComputationError(f"polytope is empty (Chebyshev radius {r:.3g})")
    interior = c if r > tol else None
    if interior is not None and q > n + 1:
        essential = _ray_shoot_irredundant(A, b, interior, 40 * n + 100, np.random.default_rng(0))
    kept = np.ones(q, dtype=bool)
    for i in np.flatnonzero(~essential):
        kept[i] = False
        Ai = np.vstack([A[kept], A[i]])
        bi = np.concatenate([b[kept], [b[i] + 1.0]])
        status, val, _ = _lp_max(A[i], Ai, bi)
        if status == _INFEASIBLE:
            raise SetComputationError("polytope is empty")
        if val > b[i] + tol:
            kept[i] = True
    return A[kept], b[kept]


# ----------------------------------------------------------------------------------------------
# Reachable sets of the tube and constraint tightening
# ----------------------------------------------------------------------------------------------


def reach_support(
    Af: np.ndarray,
    W_generators: np.ndarray,
    directions: np.ndarray,
    N: int,
    W_center: np.ndarray | None = None,
) -> np.ndarray:
    """Support values of the reachable sets ``R_0 = {0}``, ``R_{i+1} = Af R_i (+) W`` (27).

    Closed form ``h_{R_i}(d) = sum_{j<i} h_W(Af^j' d) = sum_{j<i} sum_k |d' Af^j g_k|`` (plus
    ``d' Af^j c_W`` for a non-centred ``W``), evaluated with ``N - 1`` matrix products of the
    ``(m, n)`` direction block and one cumulative sum. Nothing depends on ``Af`` beyond the call,
    so it can be evaluated online with a new ``Af`` at every step.

    Parameters
    ----------
    Af : (n, n) ndarray
        Closed-loop matrix ``A_hat + B_hat K``.
    W_generators : (n, p) or (n,) ndarray
        Generators of the centred zonotope ``W - c_W``; a 1-D array is read as the half-widths of a
        centred box (diagonal generators, cheaper).
    directions : (m, n) or (n,) ndarray
        Directions (rows), e.g. the rows of the constraint matrix to tighten.
    N : int
        Horizon (``N >= 0``).
    W_center : (n,) ndarray, optional
        Centre of ``W`` (default 0).

    Returns
    -------
    (N + 1, m) ndarray, or (N + 1,) for a single direction
        Row ``i`` holds ``h_{R_i}`` for all directions; row 0 is zero.
    """
    D = np.asarray(directions, dtype=float)
    single = D.ndim == 1
    if single:
        D = D[None, :]
    m, n = D.shape
    Af = np.asarray(Af, dtype=float)
    W_generators = np.asarray(W_generators, dtype=float)
    out = np.zeros((N + 1, m))
    if N > 0:
        Y = np.empty((N, m, n))
        Y[0] = D
        for j in range(1, N):
            np.matmul(Y[j - 1], Af, out=Y[j])
        if W_generators.ndim == 1:
            terms = np.abs(Y) @ W_generators
        else:
            terms = np.abs(Y @ W_generators).sum(axis=2)
        if W_center is not None:
            terms += Y @ W_center
        np.cumsum(terms, axis=0, out=out[1:])
    return out[:, 0] if single else out


def reach_support_of_mapped(
    Kmat: np.ndarray,
    Af: np.ndarray,
    W_gens: np.ndarray,
    N: int,
    directions: np.ndarray | None = None,
    W_center: np.ndarray | None = None,
) -> np.ndarray:
    """Support values of ``K R_i`` for the input-constraint tightening (29).

    ``h_{K R_i}(e) = h_{R_i}(K' e)``.

    Parameters
    ----------
    Kmat : (n_u, n) ndarray
        Feedback gain.
    Af, W_gens, N, W_center
        As in :func:`reach_support`.
    directions : (m, n_u) ndarray, optional
        Directions in input space; default ``[I; -I]``, i.e. the rows of
        ``Box.as_polytope()`` of the input box ``V``.

    Returns
    -------
    (N + 1, m) ndarray
        ``(N + 1, 2 n_u)`` by default, ordered like ``[I; -I]``.
    """
    Kmat = np.asarray(Kmat, dtype=float)
    if directions is None:
        if W_center is None:  # centred W: R_i symmetric, h(-d) = h(d)
            h = reach_support(Af, W_gens, Kmat, N)
            return np.concatenate([h, h], axis=1)
        nu = Kmat.shape[0]
        directions = np.vstack([np.eye(nu), -np.eye(nu)])
    E = np.asarray(directions, dtype=float)
    return reach_support(Af, W_gens, E @ Kmat, N, W_center)


def mrpi_support(
    A: np.ndarray,
    W_generators: np.ndarray,
    directions: np.ndarray,
    tol: float = 1e-12,
    max_terms: int = 100_000,
) -> tuple[np.ndarray, int]:
    """Partial sums ``sum_{j<k} h_W(A^j' d)`` of the support of the minimal RPI set.

    The partial sums are the supports of ``R_k`` and increase to the support of the minimal RPI set
    ``F_inf = (+)_j A^j W`` of a stable ``A``: they are lower bounds. Any non-empty closed RPI set of
    ``x+ = A x + w`` contains ``F_inf``, so ``h > f`` for a row ``F x <= f`` proves that no RPI set
    exists inside ``{F x <= f}``.

    Parameters
    ----------
    A : (n, n) ndarray
    W_generators : (n, p) or (n,) ndarray
        As in :func:`reach_support` (centred ``W``).
    directions : (m, n) ndarray
    tol : float
        Stop when the largest increment is below ``tol``.
    max_terms : int

    Returns
    -------
    h : (m,) ndarray
        Lower bounds of ``h_{F_inf}`` in the given directions.
    k : int
        Number of terms summed.
    """
    Y = np.atleast_2d(np.asarray(directions, dtype=float)).copy()
    W_generators = np.asarray(W_generators, dtype=float)
    h = np.zeros(Y.shape[0])
    for k in range(1, max_terms + 1):
        inc = (
            np.abs(Y) @ W_generators
            if W_generators.ndim == 1
            else np.abs(Y @ W_generators).sum(axis=1)
        )
        h += inc
        if inc.max() < tol:
            return h, k
        Y = Y @ A
    return h, max_terms


def tighten(
    F: np.ndarray, f: np.ndarray, support_values: np.ndarray | Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """Right-hand side of the Pontryagin difference ``{F x <= f} (-) S = {F x <= f - h_S(F_rows)}``.

    Parameters
    ----------
    F : (q, n) ndarray
        Constraint rows.
    f : (q,) ndarray
    support_values : (..., q) ndarray or callable
        ``h_S`` on the rows of ``F`` (e.g. one row of :func:`reach_support` with
        ``directions=F``, or the whole ``(N + 1, q)`` array for all ``i`` at once), or a vectorised
        support function ``h(F) -> (q,)`` such as :meth:`Box.support` or :meth:`Zonotope.support`.

    Returns
    -------
    (..., q) ndarray
        Tightened right-hand side(s) ``f - h``.
    """
    F = np.asarray(F, dtype=float)
    f = np.asarray(f, dtype=float)
    h = support_values(F) if callable(support_values) else np.asarray(support_values, dtype=float)
    if F.ndim != 2 or f.shape != (F.shape[0],) or h.shape[-1:] != f.shape:
        raise ValueError(f"shape mismatch: F {F.shape}, f {f.shape}, support values {h.shape}")
    return f - h


def terminal_tightened(
    Omega: Polytope | RPIResult, support_values: np.ndarray | Callable[[np.ndarray], np.ndarray]
) -> Polytope:
    """Terminal set of (31), ``Omega (-) R_Np``, obtained by tightening the rows of ``Omega``.

    Parameters
    ----------
    Omega : Polytope or RPIResult
        Terminal invariant set ``{F x <= f}``.
    support_values : (q,) ndarray or callable
        ``h_{R_Np}`` on the rows of ``Omega.A``, e.g. ``reach_support(Af, W, Omega.A, Np)[Np]``.

    Returns
    -------
    Polytope
        Same rows, right-hand side ``f - h`` (may be empty; check with :meth:`Polytope.is_empty`).
    """
    P = Omega.polytope if isinstance(Omega, RPIResult) else Omega
    return P.pontryagin_difference(support_values)


# ----------------------------------------------------------------------------------------------
# Maximal robust positively invariant set
# ----------------------------------------------------------------------------------------------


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
        ``max_j [max_{x in Omega} F_j A_i x + h_W(F_j') - f_j]`` (``<= 0`` means invariant).
    certified : bool
        All LP checks passed: ``slack <= cert_tol``, ``Omega subset X`` up to ``cert_tol``, origin in
        the interior.
    containment_slack : float
        ``max_j [h_Omega(X_j) - x_j]`` over the rows of ``X`` (``<= 0`` means ``Omega subset X``).
    interior_margin : float
        Euclidean distance from the origin to the boundary (``min_j f_j`` of the unit-norm rows).
    chebyshev_radius : float
    method : str
        ``"spread"`` or ``"exact"``.
    outer : Polytope or None
        Method ``"spread"``: the maximal RPI set of the mean map for the nominal ``W``, an outer
        bound of the exact polytopic maximal RPI set (``polytope subset exact subset outer``).
    spread_box : Box or None
        Method ``"spread"``: box ``B`` (bounding box of ``outer``) used to bound ``D_i x``.
    bounding_box : Box or None
        Bounding box of ``polytope`` (inside ``spread_box`` for the spread method).
    n_lp : int
        Number of LPs solved.
    """

    polytope: Polytope
    iterations: int
    time_s: float
    slack: np.ndarray
    certified: bool
    containment_slack: float
    interior_margin: float
    chebyshev_radius: float
    method: str
    outer: Polytope | None = None
    spread_box: Box | None = None
    bounding_box: Box | None = None
    n_lp: int = 0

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


def _support_fn(W: Box | Zonotope) -> Callable[[np.ndarray], np.ndarray]:
    if not isinstance(W, Box | Zonotope):
        raise TypeError("W must be a Box or a Zonotope")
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
    n = A.shape[0]
    cur_A, cur_b = F.copy(), f.copy()
    G = F.copy()
    s = np.zeros(F.shape[0])
    box: Box | None = None
    next_box = 1
    for k in range(1, max_iter + 1):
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
        for j in np.flatnonzero(undecided):
            Aj = np.vstack([cur_A, Gn[j]])
            bj = np.concatenate([cur_b, [rn[j] + 1.0]])
            status, val, _ = _lp_max(Gn[j], Aj, bj)
            if status == _INFEASIBLE:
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


def _max_rpi_exact(
    maps: np.ndarray,
    h_W: Callable[[np.ndarray], np.ndarray],
    F: np.ndarray,
    f: np.ndarray,
    max_iter: int,
    tol: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Literal iteration (30): ``Omega_{k+1} = Omega_k cap_i Pre_i(Omega_k)`` with redundancy removal.

    New rows ``F_Omega A_i`` (right-hand side ``f_Omega - h_W(F_Omega')``) are tested against
    ``Omega_k`` by LP; the iteration stops when all are redundant. Practical in low dimension or when
    the vertex maps differ a lot; for nearly equal maps in high dimension use the spread method.
    """
    cur_A, cur_b = F, f
    for k in range(1, max_iter + 1):
        hW = h_W(cur_A)
        cand_A = np.vstack([cur_A @ Ai for Ai in maps])
        cand_b = np.tile(cur_b - hW, len(maps))
        if np.any(cand_b < 0.0):
            raise SetComputationError(f"maximal RPI set is empty (origin excluded at step {k})")
        cand_A, cand_b, z = _normalize_rows(cand_A, cand_b)
        if np.any(z < 0.0):
            raise SetComputationError(f"maximal RPI set is empty (step {k})")
        keep = _dedupe_rows(cand_A, cand_b, 1e-12)
        cand_A, cand_b = cand_A[keep], cand_b[keep]
        new_rows = []
        for j in range(cand_A.shape[0]):
            Aj = np.vstack([cur_A, cand_A[j]])
            bj = np.concatenate([cur_b, [cand_b[j] + 1.0]])
            status, val, _ = _lp_max(cand_A[j], Aj, bj)
            if status == _INFEASIBLE:
                raise SetComputationError(f"maximal RPI set is empty (step {k})")
            if val > cand_b[j] + tol:
                new_rows.append(j)
        if not new_rows:
            return cur_A, cur_b, k - 1
        nxt = Polytope(
            np.vstack([cur_A, cand_A[new_rows]]), np.concatenate([cur_b, cand_b[new_rows]])
        )
        try:
            nxt = nxt.remove_redundancy(tol)
        except SetComputationError as exc:
            raise SetComputationError(f"maximal RPI set is empty (step {k})") from exc
        cur_A, cur_b = nxt.A, nxt.b
    raise SetComputationError(f"maximal RPI iteration did not converge in {max_iter} iterations")


def _certify(
    P: Polytope,
    maps: np.ndarray,
    h_W: Callable[[np.ndarray], np.ndarray],
    X: Polytope,
    box: Box,
) -> tuple[np.ndarray, float, float, float]:
    """LP certificate: invariance slack per map, containment slack in ``X``, interior margin and
    Chebyshev radius."""
    F, f = P.A, P.b
    hW = h_W(F)
    slack = np.empty(len(maps))
    for i, Ai in enumerate(maps):
        worst = -np.inf
        for j in range(F.shape[0]):
            status, val, _ = _lp_max(F[j] @ Ai, F, f)
            if status != _OPTIMAL:
                raise SetComputationError("certificate LP failed (empty or unbounded set)")
            worst = max(worst, val + hW[j] - f[j])
        slack[i] = worst
    XA, Xb = X.A, X.b
    ub = XA @ box.center + np.abs(XA) @ box.radius - Xb
    cont = -np.inf
    for j in range(XA.shape[0]):
        if ub[j] <= 0.0:  # the bounding box already lies inside the half-space
            cont = max(cont, ub[j])
            continue
        status, val, _ = _lp_max(XA[j], F, f)
        cont = max(cont, val - Xb[j])
    _, r = P.chebyshev_center()
    margin = float(np.min(f / np.linalg.norm(F, axis=1)))
    return slack, float(cont), margin, float(r)


def max_rpi(
    A_list: Sequence[np.ndarray] | np.ndarray,
    W: Box | Zonotope,
    X: Polytope,
    max_iter: int = 500,
    tol: float = 1e-9,
    *,
    cert_tol: float = 1e-7,
    method: str = "spread",
    spread_bound: str = "auto",
    spread_gap: float = 0.05,
) -> RPIResult:
    """Maximal robust positively invariant set of ``x+ = A_i x + w``, ``w in W``, for all maps ``A_i``.

    This is the set of (30)-(31): the largest set ``Omega subset X`` with ``A_i Omega (+) W subset
    Omega`` for every vertex map ``A_i`` (the closed loops ``A_hat_i + B_hat_i K_i``), hence for every
    convex combination of them.

    Methods
    -------
    ``"spread"`` (default)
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
    ``"exact"``
        The literal iteration ``Omega_{k+1} = Omega_k cap_i Pre_i(Omega_k)`` with LP redundancy
        removal (low dimension, or maps that differ a lot).

    Whatever the method, the result is certified by LP for every map exactly:
    ``max_{x in Omega} F_j A_i x + h_W(F_j') <= f_j + cert_tol`` for all facets ``j`` and maps ``i``,
    ``Omega subset X`` and the origin in the interior.

    Parameters
    ----------
    A_list : sequence of (n, n) ndarrays or (n_maps, n, n) ndarray
        Vertex maps (closed-loop matrices).
    W : Box or Zonotope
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
    method : {"spread", "exact"}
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
    lp0 = _LP_CALLS[0]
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

    Xn = X.remove_redundancy(tol)
    F, f = Xn.A, Xn.b
    if np.any(f <= tol):
        raise SetComputationError("the origin is not in the interior of X")

    outer: Polytope | None = None
    B: Box | None = None
    bbox: Box | None = None
    if method == "spread":
        A_bar = maps.mean(axis=0)
        D = maps - A_bar
        OA, Ob, it = _max_rpi_single(A_bar, h_W, F, f, max_iter, tol)
        outer = Polytope(OA, Ob)
        try:
            B = outer.bounding_box()
        except SetComputationError as exc:
            raise SetComputationError(
                "maximal RPI set of the mean map is unbounded (is the pair (A, F) observable?)"
            ) from exc
        if np.any(np.abs(D) > 0):
            if spread_bound not in ("auto", "box", "lp"):
                raise ValueError(f"unknown spread_bound {spread_bound!r}")
            outer = outer.remove_redundancy(tol)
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
                    "the vertex-spread bound is too conservative; try method='exact'"
                ) from err
        else:  # a single map: no spread, one pass
            P = outer = outer.remove_redundancy(tol)
    elif method == "exact":
        OA, Ob, it = _max_rpi_exact(maps, h_W, F, f, max_iter, tol)
        P = Polytope(OA, Ob).remove_redundancy(tol)
    else:
        raise ValueError(f"unknown method {method!r}")

    try:
        bbox = P.bounding_box() if bbox is None else bbox
    except SetComputationError as exc:
        raise SetComputationError("maximal RPI set is unbounded") from exc
    slack, cont, margin, r = _certify(P, maps, h_W, X.normalized(), bbox)
    certified = bool(np.all(slack <= cert_tol) and cont <= cert_tol and margin > tol and r > 0)
    if margin <= tol:
        raise SetComputationError("the origin is not in the interior of the invariant set")
    if not certified:
        warnings.warn(
            f"max_rpi: certificate failed (invariance slack {slack.max():.3g}, "
            f"containment slack {cont:.3g})",
            RuntimeWarning,
            stacklevel=2,
        )
    return RPIResult(
        polytope=P,
        iterations=it,
        time_s=time.perf_counter() - t0,
        slack=slack,
        certified=certified,
        containment_slack=cont,
        interior_margin=margin,
        chebyshev_radius=r,
        method=method,
        outer=outer,
        spread_box=B,
        bounding_box=bbox,
        n_lp=_LP_CALLS[0] - lp0,
    )
