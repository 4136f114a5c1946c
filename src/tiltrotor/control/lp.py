"""Linear programs ``max c'x s.t. A x <= b`` over free ``x``, with HiGHS.

The set computations solve thousands of LPs that share their constraints and differ in the
objective (a support function, a certificate) or in one row (a redundancy test, a new row of
the RPI iteration). :class:`LinearProgram` holds one HiGHS model (``highspy``, the HiGHS that
cvxpy already installs) for a constraint set: changing the objective or a row keeps the last
optimal basis, so each LP starts from its neighbour's. That replaces scipy's ``linprog``, which
builds and checks a new model and its options for every LP (70 % of the paper design's LP
time, profiled).

Every LP that the warm-started model does not bring to a decided status (optimal, infeasible,
unbounded) is solved again from scratch through the ladder of :func:`lp_max_cold` (the
tolerance and method retries the set computations needed), and counted in
:data:`LP_RETRIES`.
"""

from __future__ import annotations

import highspy
import numpy as np

__all__ = [
    "LP_OPTIMAL",
    "LP_INFEASIBLE",
    "LP_UNBOUNDED",
    "LP_CALLS",
    "LP_RETRIES",
    "LinearProgram",
    "lp_max",
    "lp_max_cold",
    "SetComputationError",
]


class SetComputationError(RuntimeError):
    """A set computation failed: empty or unbounded set, LP failure or no convergence."""


LP_OPTIMAL, LP_INFEASIBLE, LP_UNBOUNDED = 0, 2, 3
#: LPs solved, and LPs solved again by the cold ladder (process-wide counters).
LP_CALLS = [0]
LP_RETRIES = [0]

#: Feasibility tolerances of the first attempt: the sets' rows are certified to 1e-9.
_TIGHT = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
_MS = highspy.HighsModelStatus


def _solver(options: dict) -> highspy.Highs:
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)  # one LP at a time; a design may run in a Dask worker
    for key, value in options.items():
        h.setOptionValue(key, value)
    return h


class LinearProgram:
    """``max c'x s.t. A x <= b`` (free ``x``) for many ``c``, on one warm-started HiGHS model.

    Parameters
    ----------
    A : (m, n) array_like
        Constraint rows.
    b : (m,) array_like
        Right-hand sides (``+inf``: a row that constrains nothing).
    options : dict, optional
        HiGHS options (default: the tight feasibility tolerances).
    """

    def __init__(self, A: np.ndarray, b: np.ndarray, options: dict | None = None):
        A = np.ascontiguousarray(A, dtype=float)
        b = np.asarray(b, dtype=float)
        self.m, self.n = A.shape
        self._A, self._b = A.copy(), b.copy()
        self._h = _solver(_TIGHT if options is None else options)
        inf = highspy.kHighsInf
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = self.n, self.m
        lp.col_cost_ = np.zeros(self.n)
        lp.col_lower_ = np.full(self.n, -inf)
        lp.col_upper_ = np.full(self.n, inf)
        lp.row_lower_ = np.full(self.m, -inf)
        lp.row_upper_ = np.minimum(b, inf)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
        lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = self.n, self.m
        lp.a_matrix_.start_ = np.arange(0, self.m * self.n + 1, self.n, dtype=np.int32)
        lp.a_matrix_.index_ = np.tile(np.arange(self.n, dtype=np.int32), self.m)
        lp.a_matrix_.value_ = A.ravel()
        self._h.passModel(lp)
        self._h.changeObjectiveSense(highspy.ObjSense.kMaximize)
        self._cols = np.arange(self.n, dtype=np.int32)

    @property
    def A(self) -> np.ndarray:
        """The constraint rows as they are now, (m, n) (a copy)."""
        return self._A.copy()

    @property
    def b(self) -> np.ndarray:
        """The right-hand sides as they are now, (m,) (a copy; ``+inf``: a dropped row)."""
        return self._b.copy()

    def set_bound(self, i: int, beta: float) -> None:
        """Row ``i``'s right-hand side becomes ``beta`` (``+inf`` drops the row)."""
        i = int(i) % self.m
        self._b[i] = beta
        self._h.changeRowBounds(int(i), -highspy.kHighsInf, min(beta, highspy.kHighsInf))

    def set_row(self, i: int, a: np.ndarray, beta: float) -> None:
        """Row ``i`` becomes ``a' x <= beta``."""
        i = int(i) % self.m
        a = np.asarray(a, dtype=float)
        for j in range(self.n):
            if a[j] != self._A[i, j]:
                self._h.changeCoeff(int(i), j, float(a[j]))
        self._A[i] = a
        self.set_bound(i, beta)

    def maximize(self, c: np.ndarray) -> tuple[int, float, np.ndarray | None]:
        """Solve for the objective ``c`` (n,).

        Returns
        -------
        status : int
            :data:`LP_OPTIMAL`, :data:`LP_INFEASIBLE` or :data:`LP_UNBOUNDED`.
        value : float
            The optimal value (``-inf`` infeasible, ``+inf`` unbounded).
        x : (n,) ndarray or None
            A maximiser when optimal.
        """
        c = np.asarray(c, dtype=float)
        LP_CALLS[0] += 1
        decided = self._run(c)
        if decided is not None:
            return decided
        # "unbounded or infeasible" from presolve, or a stop short of a status: from scratch
        self._h.clearSolver()
        LP_RETRIES[0] += 1
        keep = self._b < np.inf
        return lp_max_cold(c, self._A[keep], self._b[keep])

    def _run(self, c: np.ndarray) -> tuple[int, float, np.ndarray | None] | None:
        """Solve for ``c``; the decided result, or None."""
        self._h.changeColsCost(self.n, self._cols, c)
        self._h.run()
        status = self._h.getModelStatus()
        if status == _MS.kOptimal:
            x = np.array(self._h.getSolution().col_value)
            return LP_OPTIMAL, float(self._h.getInfo().objective_function_value), x
        if status == _MS.kInfeasible:
            return LP_INFEASIBLE, -np.inf, None
        if status == _MS.kUnbounded:
            return LP_UNBOUNDED, np.inf, None
        return None


def lp_max_cold(
    c: np.ndarray, A: np.ndarray, b: np.ndarray
) -> tuple[int, float, np.ndarray | None]:
    """:meth:`LinearProgram.maximize` on a new model for each attempt of a ladder of methods and
    tolerances, the first that decides.

    Tight tolerances first. The RPI iteration produces nearly parallel rows (F A^k turns
    towards the slowest left eigenvector; cosines 1 - 3e-12) and leaves lineality directions,
    on which HiGHS at 1e-10 feasibility tolerances can stop with model status "Not Set" in both
    simplex and IPM; its default tolerances solve the same LP. The zero-order-hold outer
    model's RPI iteration has LPs on which every one of those stops too; without presolve the
    simplex solves them (the result is still certified by the set's own LP certificate).
    """
    c = np.asarray(c, dtype=float)
    for solver in ("simplex", "ipm"):
        for options in (_TIGHT, {}, {"presolve": "off"}):
            lp = LinearProgram(A, b, {**options, "solver": solver})
            decided = lp._run(c)
            if decided is not None:
                return decided
    status = lp._h.getModelStatus()
    raise SetComputationError(f"LP failed (HiGHS model status {status})")


def lp_max(c: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[int, float, np.ndarray | None]:
    """``max c'x s.t. A x <= b`` once (:class:`LinearProgram` for one objective)."""
    return LinearProgram(A, b).maximize(c)
