"""Shared machinery of the LMI designs: Clarabel settings, status checks, certificates and
scalings.

Conventions
-----------
* Discrete time, ``x[k+1] = A x[k] + B u[k]``; state feedback ``u = K x``.
* A *certificate* is a ``dict`` mapping a check name to ``(value, bound, ok)``. Each check states
  its direction in the documentation of the ``certify_*`` function. A design function raises
  :class:`LMIDesignError` if the solver status is not ``"optimal"`` (``"optimal_inaccurate"`` is
  a failure too) or if any certificate check fails; the message names every failed check with
  its value and bound.
* Numerics: the SDPs are solved in diagonally scaled coordinates (a similarity transform of the
  state and a scaling of the input, both of which leave the certified quantities unchanged);
  the results and the certificate are in the original coordinates.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

if TYPE_CHECKING:  # cvxpy's types in annotations; cvxpy is imported where an SDP is built
    import cvxpy as cp

Certificate = dict[str, tuple[float, float, bool]]

#: Clarabel settings used unless overridden through ``solver_options``: Clarabel's own default
#: tolerances (1e-8 on feasibility and duality gap), only ``max_iter`` raised. Tighter feasibility
#: tolerances (1e-9) are not reliably reachable on these SDPs (near-identity discrete models,
#: rank-deficient disturbance inputs, several LMIs active at the optimum): the iteration stalls at
#: a dual residual of ~1e-9 and Clarabel reports "AlmostSolved" (optimal_inaccurate), for some
#: data after perturbations of 1e-22. The strictness margins (>= 1e-5 in the scaled coordinates)
#: are far larger than these residuals, and the certificate is checked independently anyway.
CLARABEL_DEFAULTS: dict[str, float | int | bool] = {
    "tol_gap_abs": 1e-8,
    "tol_gap_rel": 1e-8,
    "tol_feas": 1e-8,
    "max_iter": 400,
}


class LMIDesignError(RuntimeError):
    """An LMI design failed: solver status or a certificate check.

    Attributes
    ----------
    check : str
        Name of the (first) failed check, e.g. ``"solver_status"`` or ``"spectral_radius"``.
    value, bound
        Value and bound of that check (the solver status string for ``"solver_status"``).
    failed : dict
        All failed checks, name -> (value, bound, ok).
    certificate : dict or None
        The complete certificate when the failure happened during certification.
    """

    def __init__(
        self,
        message: str,
        *,
        check: str,
        value: object,
        bound: object,
        failed: Mapping[str, tuple] | None = None,
        certificate: Mapping[str, tuple] | None = None,
    ) -> None:
        super().__init__(message)
        self.check = check
        self.value = value
        self.bound = bound
        self.failed = dict(failed) if failed is not None else {check: (value, bound, False)}
        self.certificate = dict(certificate) if certificate is not None else None


def as2d(M: np.ndarray, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} contains non-finite entries")
    return M


def symmetric_part(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def frozen_array(M: np.ndarray) -> np.ndarray:
    M = np.array(M, dtype=float, copy=True)
    M.setflags(write=False)
    return M


def frozen_complex(M: np.ndarray) -> np.ndarray:
    M = np.array(M, dtype=complex, copy=True)
    M.setflags(write=False)
    return M


def min_eig_normalized(M: np.ndarray) -> float:
    """Smallest eigenvalue of the Jacobi-normalised symmetric matrix ``D^-1/2 M D^-1/2``.

    ``D = diag(M)``. The normalisation is a congruence, so the sign of the smallest eigenvalue is
    that of ``M``; the value is invariant under any diagonal scaling of the coordinates, which
    makes it a meaningful, scale-free margin. Returns the most negative diagonal entry when the
    diagonal is not positive (then ``M`` is certainly not positive definite).
    """
    M = symmetric_part(np.asarray(M, dtype=float))
    d = np.diag(M)
    if np.any(d <= 0.0):
        return float(np.min(d))
    s = 1.0 / np.sqrt(d)
    return float(np.linalg.eigvalsh(M * s[:, None] * s[None, :])[0])


def psd_margin(M: cp.Expression, delta: float) -> cp.Constraint:
    """cvxpy constraint ``sym(M) >= delta * I``."""
    n = M.shape[0]
    return 0.5 * (M + M.T) >> delta * np.eye(n)


def _status_error(what: str, status: str) -> LMIDesignError:
    return LMIDesignError(
        f"{what}: check 'solver_status' failed: value={status!r}, required 'optimal'",
        check="solver_status",
        value=status,
        bound="optimal",
    )


def solve_problem(
    problem: cp.Problem, solver_options: Mapping | None, what: str
) -> tuple[float, float]:
    """Solve with Clarabel; raise unless the status is exactly ``optimal``.

    Returns (wall-clock time of ``problem.solve`` in s, solver time in s).
    """
    import cvxpy as cp

    opts = {**CLARABEL_DEFAULTS, **dict(solver_options or {})}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # cvxpy warns "Solution may be inaccurate"; the status is checked right below
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver=cp.CLARABEL, **opts)
    except cp.error.SolverError as exc:
        # cvxpy raises when Clarabel stops with NumericalError/InsufficientProgress
        raise _status_error(what, "solver_error") from exc
    wall = time.perf_counter() - t0
    if problem.status != cp.OPTIMAL:
        raise _status_error(what, str(problem.status))
    solver_time = problem.solver_stats.solve_time
    return wall, float(solver_time) if solver_time is not None else float("nan")


def raise_if_certificate_failed(what: str, certificate: Mapping[str, tuple]) -> None:
    """Raise :class:`LMIDesignError` naming every failed check (name, value, bound).

    Parameters
    ----------
    what : str
        Prefix of the message (the design name).
    certificate : mapping
        Check name -> (value, bound, ok).
    """
    failed = {k: v for k, v in certificate.items() if not v[2]}
    if not failed:
        return
    parts = [f"{k}: value={v[0]:.6g}, bound={v[1]:.6g}" for k, v in failed.items()]
    first = next(iter(failed))
    raise LMIDesignError(
        f"{what}: certificate check(s) failed: " + "; ".join(parts),
        check=first,
        value=failed[first][0],
        bound=failed[first][1],
        failed=failed,
        certificate=certificate,
    )


def positive_scaling(v: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if v is None:
        return np.ones(n)
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (n,) or np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"{name} must be {n} positive finite numbers")
    return v


def gramian_scaling(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Diagonal state scaling ``d`` with ``d_i = sqrt(W_ii)``, W the controllability Gramian.

    Used to condition norm computations (any diagonal similarity leaves the norms unchanged).
    The Gramian is computed after a ``matrix_balance`` of A when that gives usable factors;
    returns ones where the Gramian is not informative.
    """
    n = A.shape[0]
    with np.errstate(all="ignore"):
        try:
            s, _ = sla.matrix_balance(A, permute=False, separate=True)
            if not (np.all(np.isfinite(s)) and np.all(s > 0)):
                s = np.ones(n)
            Ab = A / s[:, None] * s[None, :]
            Bb = B / s[:, None]
            W = sla.solve_discrete_lyapunov(Ab, Bb @ Bb.T, method="bilinear")
            d = np.sqrt(np.abs(np.diag(W))) * s
        except (np.linalg.LinAlgError, ValueError):
            return np.ones(n)
    if not np.all(np.isfinite(d)) or d.max() <= 0:
        return np.ones(n)
    return np.maximum(d, 1e-12 * d.max())


class Certified:
    """Mixin of the design results: ``certificate_ok`` from their ``certificate`` dict."""

    certificate: Certificate

    @property
    def certificate_ok(self) -> bool:
        """True when every certificate check passed."""
        return all(ok for (_, _, ok) in self.certificate.values())
