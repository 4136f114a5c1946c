"""Generic convex-set helpers: axis-aligned boxes and H-polytopes, with HiGHS linear programs.

Conventions
-----------
* ``n`` is the state dimension. A set of directions is an array of shape ``(m, n)`` whose rows are the
  directions; a single direction has shape ``(n,)``.
* A polytope is stored in half-space form ``{x : A x <= b}`` (:class:`Polytope`).
* Support function: ``h_S(d) = sup_{x in S} d' x``.
* All linear programs are solved with HiGHS (:mod:`tiltrotor.control.lp`, one warm-started
  model per constraint set); a failed LP raises :class:`SetComputationError` with HiGHS's status.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lp import (  # noqa: F401  (the LP layer's names, re-exported for the set code)
    LP_CALLS,
    LP_INFEASIBLE,
    LP_OPTIMAL,
    LP_RETRIES,
    LP_UNBOUNDED,
    LinearProgram,
    SetComputationError,
    lp_max,
)

__all__ = ["SetComputationError", "Box", "Polytope"]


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
        status, val, x = lp_max(c, Ar, b)
        if status == LP_UNBOUNDED:
            raise SetComputationError("Chebyshev ball is unbounded")
        if status != LP_OPTIMAL:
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
        lp = LinearProgram(self.A, self.b)
        for k, dk in enumerate(D):
            status, val, _ = lp.maximize(dk)
            if status == LP_INFEASIBLE:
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
    lp = LinearProgram(A, b)  # row i relaxed by 1 while tested; a redundant row is dropped
    for i in np.flatnonzero(~essential):
        lp.set_bound(i, b[i] + 1.0)
        status, val, _ = lp.maximize(A[i])
        if status == LP_INFEASIBLE:
            raise SetComputationError("polytope is empty")
        kept[i] = val > b[i] + tol
        lp.set_bound(i, b[i] if kept[i] else np.inf)
    return A[kept], b[kept]
