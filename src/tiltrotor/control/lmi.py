"""Generic LMI designs of the cascade controller (paper Sec. 4.4 and Sec. 5.2).

Everything here is numpy in / numpy out and independent of any plant model. The semidefinite
programmes are written with cvxpy and solved with Clarabel. Every design is followed by an
independent numerical certificate computed from the returned matrices only (eigenvalues, a
Lyapunov equation, a Hamiltonian-based H-infinity norm), so a solver that reports success on a
wrong answer cannot slip through.

Contents
--------
Inner loop (Sec. 5.2, eqs. 38-42)
    :func:`pid_chain_error_model`, :func:`default_inner_weights`, :func:`inner_weights`,
    :func:`design_mixed_h2_hinf`, :func:`certify_mixed_h2_hinf`.
Outer loop (Sec. 4.2-4.4, eqs. 16-17 and 21-26)
    :func:`euler_discretize_with_integrators`, :func:`design_outer_lyapunov`,
    :func:`certify_outer_lyapunov`, :func:`mismatch_gain`, :func:`mismatch_gain_batch`,
    :class:`MismatchGainSchedule`, :func:`box_vertices`, :func:`box_vertex_weights`,
    :func:`simplex_grid`.
System norms
    :func:`h2_norm_discrete`, :func:`hinf_norm_discrete`.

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

import itertools
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize_scalar
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

__all__ = [
    "LMIDesignError",
    "MixedH2HinfDesign",
    "OuterLyapunovDesign",
    "MismatchGainSchedule",
    "pid_chain_error_model",
    "inner_weights",
    "default_inner_weights",
    "design_mixed_h2_hinf",
    "certify_mixed_h2_hinf",
    "euler_discretize_with_integrators",
    "design_outer_lyapunov",
    "certify_outer_lyapunov",
    "mismatch_gain",
    "mismatch_gain_batch",
    "box_vertices",
    "box_vertex_weights",
    "simplex_grid",
    "raise_if_certificate_failed",
    "CLARABEL_DEFAULTS",
    "h2_norm_discrete",
    "hinf_norm_discrete",
]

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


# ----------------------------------------------------------------------------------------------
# small numerical helpers
# ----------------------------------------------------------------------------------------------


def _as2d(M: np.ndarray, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} contains non-finite entries")
    return M


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _frozen(M: np.ndarray) -> np.ndarray:
    M = np.array(M, dtype=float, copy=True)
    M.setflags(write=False)
    return M


def _frozen_complex(M: np.ndarray) -> np.ndarray:
    M = np.array(M, dtype=complex, copy=True)
    M.setflags(write=False)
    return M


def _min_eig_normalized(M: np.ndarray) -> float:
    """Smallest eigenvalue of the Jacobi-normalised symmetric matrix ``D^-1/2 M D^-1/2``.

    ``D = diag(M)``. The normalisation is a congruence, so the sign of the smallest eigenvalue is
    that of ``M``; the value is invariant under any diagonal scaling of the coordinates, which
    makes it a meaningful, scale-free margin. Returns the most negative diagonal entry when the
    diagonal is not positive (then ``M`` is certainly not positive definite).
    """
    M = _sym(np.asarray(M, dtype=float))
    d = np.diag(M)
    if np.any(d <= 0.0):
        return float(np.min(d))
    s = 1.0 / np.sqrt(d)
    return float(np.linalg.eigvalsh(M * s[:, None] * s[None, :])[0])


def _psd_margin(M: cp.Expression, delta: float) -> cp.Constraint:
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


def _solve(problem: cp.Problem, solver_options: Mapping | None, what: str) -> tuple[float, float]:
    """Solve with Clarabel; raise unless the status is exactly ``optimal``.

    Returns (wall-clock time of ``problem.solve`` in s, solver time in s).
    """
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


def _positive_scaling(v: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if v is None:
        return np.ones(n)
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (n,) or np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"{name} must be {n} positive finite numbers")
    return v


# ----------------------------------------------------------------------------------------------
# system norms
# ----------------------------------------------------------------------------------------------


def _gramian_scaling(A: np.ndarray, B: np.ndarray) -> np.ndarray:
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


def h2_norm_discrete(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    D: np.ndarray | None = None,
    *,
    state_scaling: np.ndarray | None = None,
) -> float:
    """H2 norm of ``x+ = A x + B w, z = C x + D w`` from the discrete Lyapunov equation.

    ``||G||_2^2 = trace(C W C') + trace(D D')`` with ``W = A W A' + B B'``
    (``scipy.linalg.solve_discrete_lyapunov``); equivalently the sum over k of the squared
    Frobenius norms of the impulse response ``D, C B, C A B, ...``.

    Parameters
    ----------
    A : (n, n) array, must be Schur stable (otherwise ``inf`` is returned).
    B : (n, m) array
    C : (p, n) array
    D : (p, m) array, optional (zero).
    state_scaling : (n,) array, optional
        Positive diagonal similarity ``x = diag(d) x~`` used for the computation only (the norm
        is invariant); by default a Gramian-based scaling. Matters for badly scaled models such
        as the 20-state integrator chains.

    Returns
    -------
    float
    """
    A = _as2d(A, "A")
    B = _as2d(B, "B")
    C = _as2d(C, "C")
    n = A.shape[0]
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return float("inf")
    d = (
        _gramian_scaling(A, B)
        if state_scaling is None
        else _positive_scaling(state_scaling, n, "state_scaling")
    )
    As = A / d[:, None] * d[None, :]
    Bs = B / d[:, None]
    Cs = C * d[None, :]
    W = sla.solve_discrete_lyapunov(As, Bs @ Bs.T)
    val = float(np.trace(Cs @ _sym(W) @ Cs.T))
    if D is not None:
        D = _as2d(D, "D")
        val += float(np.sum(D * D))
    return math.sqrt(max(val, 0.0))


def _sigma_max_discrete(A, B, C, D, theta: float) -> float:
    n = A.shape[0]
    G = C @ np.linalg.solve(np.exp(1j * theta) * np.eye(n) - A, B) + D
    return float(np.linalg.svd(G, compute_uv=False)[0])


def _cayley(A, B, C, D):
    """Bilinear map ``z = (1 + s) / (1 - s)`` of a discrete system (requires -1 not in eig A).

    ``G_c(s) = G_d((1 + s) / (1 - s))``; the unit circle ``e^{j theta}`` maps to ``s = j w`` with
    ``w = tan(theta / 2)``.
    """
    n = A.shape[0]
    Fi = np.linalg.solve(np.eye(n) + A, np.eye(n))
    Ac = Fi @ (A - np.eye(n))
    Bc = math.sqrt(2.0) * Fi @ B
    Cc = math.sqrt(2.0) * C @ Fi
    Dc = D - C @ Fi @ B
    return Ac, Bc, Cc, Dc


def _hamiltonian_crossings(Ac, Bc, Cc, Dc, g: float) -> np.ndarray:
    """Frequencies ``w >= 0`` where a singular value of the continuous ``G_c(jw)`` equals ``g``.

    They are the imaginary-axis eigenvalues ``j w`` of the Hamiltonian (g > sigma_max(Dc))::

        [[F, g Bc R^-1 Bc'], [-g Cc' S^-1 Cc, -F']],   F = Ac + Bc R^-1 Dc' Cc,
        R = g^2 I - Dc' Dc,  S = g^2 I - Dc Dc'.
    """
    m = Bc.shape[1]
    p = Cc.shape[0]
    R = g * g * np.eye(m) - Dc.T @ Dc
    S = g * g * np.eye(p) - Dc @ Dc.T
    Ri = np.linalg.solve(R, np.eye(m))
    Si = np.linalg.solve(S, np.eye(p))
    F = Ac + Bc @ Ri @ Dc.T @ Cc
    Hm = np.block([[F, g * Bc @ Ri @ Bc.T], [-g * Cc.T @ Si @ Cc, -F.T]])
    ev = np.linalg.eigvals(Hm)
    scale = max(np.linalg.norm(Hm, 1), 1e-300)
    return np.sort(ev[(np.abs(ev.real) <= 1e-9 * scale) & (ev.imag >= 0.0)].imag)


def _sv_crossings_discrete(A, B, C, D, g: float) -> np.ndarray:
    """Frequencies theta in [0, pi] (rad/sample) where a singular value of G(e^{j theta}) = g."""
    return 2.0 * np.arctan(_hamiltonian_crossings(*_cayley(A, B, C, D), g))


def hinf_norm_discrete(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    D: np.ndarray | None = None,
    *,
    state_scaling: np.ndarray | None = None,
    rtol: float = 1e-10,
    max_iter: int = 60,
) -> tuple[float, float]:
    """H-infinity norm of a stable discrete system by Hamiltonian bisection (BBBS two-step).

    The discrete system is mapped to continuous time with the bilinear (Cayley) transform
    ``z = (1 + s) / (1 - s)``, which maps the unit circle onto the imaginary axis and leaves the
    peak gain unchanged; then the Boyd-Balakrishnan-Bruinsma-Steinbuch iteration is run: for a
    lower bound ``g`` the Hamiltonian ``H((1 + 2 rtol) g)`` has an eigenvalue ``j w`` exactly when
    the largest singular value reaches ``(1 + 2 rtol) g`` at ``w``; the midpoints between such
    crossings raise the lower bound until no crossing is left. A final bounded scalar
    maximisation around the peak polishes the value. Independent of any LMI.

    Parameters
    ----------
    A : (n, n) array, Schur stable (``inf`` is returned otherwise).
    B : (n, m) array
    C : (p, n) array
    D : (p, m) array, optional (zero)
    state_scaling : (n,) array, optional
        Diagonal similarity used for conditioning only (default: Gramian-based).
    rtol : float
        Relative accuracy; the true norm lies in ``[value, value * (1 + 2 rtol)]`` when the
        imaginary-axis eigenvalue test is exact.
    max_iter : int

    Returns
    -------
    value : float
        Peak of the largest singular value of ``G(e^{j theta})`` (attained, so a lower bound).
    theta : float
        Frequency of the peak in rad/sample, in ``[0, pi]`` (divide by ``Ts`` for rad/s).
    """
    A = _as2d(A, "A")
    B = _as2d(B, "B")
    C = _as2d(C, "C")
    n, m = B.shape
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else _as2d(D, "D")
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return float("inf"), float("nan")
    d = (
        _gramian_scaling(A, B)
        if state_scaling is None
        else _positive_scaling(state_scaling, n, "state_scaling")
    )
    A = A / d[:, None] * d[None, :]
    B = B / d[:, None]
    C = C * d[None, :]

    def sig(theta: float) -> float:
        return _sigma_max_discrete(A, B, C, D, theta)

    # coarse sweep for the initial lower bound (log spaced: the peaks of sampled-data designs
    # sit at very low normalised frequencies)
    thetas = np.concatenate([[0.0], np.logspace(-7, 0, 120) * np.pi])
    poles = np.linalg.eigvals(A)
    thetas = np.concatenate([thetas, np.abs(np.angle(poles))])
    vals = np.array([sig(t) for t in thetas])
    k = int(np.argmax(vals))
    g_lb, th_pk = float(vals[k]), float(thetas[k])

    Ac, Bc, Cc, Dc = _cayley(A, B, C, D)
    g_lb = max(g_lb, float(np.linalg.svd(Dc, compute_uv=False)[0]) if Dc.size else 0.0)

    for _ in range(max_iter):
        g = (1.0 + 2.0 * rtol) * g_lb
        if g <= 0.0:
            break
        w = _hamiltonian_crossings(Ac, Bc, Cc, Dc, g)
        if w.size == 0:
            break
        cand = w if w.size == 1 else np.concatenate([0.5 * (w[:-1] + w[1:]), w])
        cth = 2.0 * np.arctan(cand)
        cv = np.array([sig(t) for t in cth])
        j = int(np.argmax(cv))
        if cv[j] <= g_lb * (1.0 + 1e-14):
            break
        g_lb, th_pk = float(cv[j]), float(cth[j])

    # local polish of the peak
    lo, hi = max(th_pk * 0.8 - 1e-9, 0.0), min(th_pk * 1.25 + 1e-9, np.pi)
    if hi > lo:
        res = minimize_scalar(
            lambda t: -sig(t),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12 * max(hi, 1e-6)},
        )
        if -res.fun > g_lb:
            g_lb, th_pk = float(-res.fun), float(res.x)
    return g_lb, th_pk


# ----------------------------------------------------------------------------------------------
# inner loop: error model, weights, mixed H2/Hinf design
# ----------------------------------------------------------------------------------------------


def pid_chain_error_model(
    n_outputs: int = 4, order: int = 4, Ts: float = 0.012
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete error model of the IOFL loop (paper Sec. 5.1, eqs. 37-38), exact ZOH.

    Per output ``i`` the linearised error obeys ``e_i^(order) = v_i + pi_i`` (``order`` = relative
    degree, 4 for z, phi, theta, psi after the dynamic extension). The error state of one output
    is the chain ``[int e_i, e_i, e_i', ..., e_i^(order-1)]`` (``order + 1`` states) so that the
    state feedback ``v = K e`` is the paper's PID-like law with integral action.

    State ordering is output-major: for the default 4 outputs (z, phi, theta, psi)
    ``[int e_z, e_z, de_z, d2e_z, d3e_z, int e_phi, e_phi, ..., d3e_psi]`` (20 states); the input
    ordering is ``[v_z, v_phi, v_theta, v_psi]`` and ``pi`` has the same ordering as ``v``.

    The continuous model ``(A_c, [B_c, B_c])`` is discretised exactly with a zero-order hold on
    both ``v`` and ``pi``: ``expm([[A_c, B_c, B_c], [0, 0, 0]] * Ts)``. Hence ``Bpi_d == Bu_d``.

    Parameters
    ----------
    n_outputs : int
    order : int
        Relative degree of each output (>= 1).
    Ts : float
        Sampling time in s (paper: T_si = 0.012).

    Returns
    -------
    A_d : (n_outputs * (order + 1), n_outputs * (order + 1)) array
    Bu_d : (n_outputs * (order + 1), n_outputs) array
    Bpi_d : (n_outputs * (order + 1), n_outputs) array
    """
    if n_outputs < 1 or order < 1 or not Ts > 0:
        raise ValueError("need n_outputs >= 1, order >= 1 and Ts > 0")
    nc = order + 1
    a = np.diag(np.ones(nc - 1), 1)
    b = np.zeros((nc, 1))
    b[-1, 0] = 1.0
    Ac = np.kron(np.eye(n_outputs), a)
    Bc = np.kron(np.eye(n_outputs), b)
    n, m = Ac.shape[0], Bc.shape[1]
    Maug = np.zeros((n + 2 * m, n + 2 * m))
    Maug[:n, :n] = Ac
    Maug[:n, n : n + m] = Bc
    Maug[:n, n + m :] = Bc
    E = sla.expm(Maug * Ts)
    return E[:n, :n].copy(), E[:n, n : n + m].copy(), E[:n, n + m :].copy()


#: Per-output state weights of :func:`inner_weights` (on the chain normalised by the bandwidth).
#: ``diag(1, 4, 8, 8, 4)`` with unit input weight is the continuous LQR weighting whose optimal
#: closed loop has poles ``w * {-1, -1.19 +- 0.55j, -0.69 +- 0.32j}``: damping ratio >= 0.91,
#: slowest real part 0.69 w, all poles distinct (non-defective).
INNER_STATE_WEIGHTS = (1.0, 4.0, 8.0, 8.0, 4.0)


def inner_weights(
    bandwidths: Sequence[float],
    state_weights: Sequence[float] = INNER_STATE_WEIGHTS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Performance weights ``(H, Du, Dpi)`` for the chain model of :func:`pid_chain_error_model`.

    For output ``i`` with bandwidth ``w_i`` and ``q = state_weights`` (length ``order + 1``) the
    performance output has one row per chain state and one row per input::

        z = [H e; Du v] ,  H_i = diag(sqrt(q_k) * w_i^(order + 1 - k)), k = 0..order,
                            Du = I, Dpi = 0.

    This is Bryson-type weighting of the chain written in time normalised by ``1 / w_i`` and then
    multiplied by ``w_i^order``: every output's loop is the same normalised problem, the H2 cost
    is an LQR cost ``sum e'H'He + v'v`` whose optimum is close to the continuous LQR with poles
    at ``w_i`` times the normalised pattern, and the H-infinity norm from ``pi`` to ``z`` is
    dimensionless and comparable between outputs (one ``rho`` constrains all loops alike).

    Parameters
    ----------
    bandwidths : sequence of float, length n_outputs, rad/s
    state_weights : sequence of float, length order + 1

    Returns
    -------
    H : (n_states + n_outputs, n_states) array with ``n_states = n_outputs * (order + 1)``
    Du : (n_states + n_outputs, n_outputs) array
    Dpi : (n_states + n_outputs, n_outputs) array (zeros)
    """
    w = np.asarray(bandwidths, dtype=float).reshape(-1)
    q = np.asarray(state_weights, dtype=float).reshape(-1)
    if np.any(w <= 0) or np.any(q < 0):
        raise ValueError("bandwidths must be > 0 and state weights >= 0")
    no, nc = w.size, q.size
    order = nc - 1
    blocks = [np.diag(np.sqrt(q) * wi ** (order + 1 - np.arange(nc))) for wi in w]
    He = sla.block_diag(*blocks)
    n = no * nc
    H = np.vstack([He, np.zeros((no, n))])
    Du = np.vstack([np.zeros((n, no)), np.eye(no)])
    Dpi = np.zeros((n + no, no))
    return H, Du, Dpi


#: Default bandwidths (rad/s) of the inner loops z, phi, theta, psi.
INNER_BANDWIDTHS = (3.0, 5.0, 5.0, 3.0)


def default_inner_weights(Ts: float = 0.012) -> dict:
    """Default data of the mixed H2/Hinf inner-loop design for the 20-state chain model.

    Returns a dict with the compact parameters (for a configuration file) and the matrices::

        {"bandwidths": [3, 5, 5, 3], "state_weights": [1, 4, 8, 8, 4],
         "H": (24, 20), "Du": (24, 4), "Dpi": (24, 4),
         "rho": 9.0, "epsilon": 0.5, "varpi": exp(-1.0 * Ts)}

    ``H, Du, Dpi`` are rebuilt from the compact parameters by
    ``inner_weights(bandwidths, state_weights)``.

    Why these values
    ----------------
    bandwidths, state_weights -> H, Du
        See :func:`inner_weights`. 3 rad/s on z and psi, 5 rad/s on phi and theta (the attitude
        loops serve the 120 ms outer loop and should be faster than the load pendulum,
        sqrt(g/l) = 3.1 rad/s). With the weights (1, 4, 8, 8, 4) the pure H2 (LQR) optimum has
        damping >= 0.9 and continuous-equivalent poles between 0.69 w and 1.31 w. All this is far
        below the sampling rate (Nyquist 262 rad/s at 12 ms).
    Dpi = 0
        The performance output measures error and control effort, not the disturbance itself
        (a nonzero Dpi only adds a constant floor to the H-infinity norm).
    rho = 9.0, i.e. ||pi -> z||_inf <= 3
        With integral action the DC gain from pi to v is exactly -1 for every stabilising gain,
        so ||pi -> z||_inf >= 1 and rho <= 1 is infeasible. Because (39)-(42) share X (and (40)
        shares P with the H2 bound) the H-infinity constraint moves the design even when the
        H2-optimal gain already meets it: rho = 4 drives the damping down to ~0.65 and the
        fastest poles up to ~20 rad/s (high gains); rho = 9 keeps a damping >= 0.72 and poles
        within 2.6 ... 13.5 rad/s while still guaranteeing a bound of 3 (achieved: ~1.7).
    epsilon = 0.5
        (41) keeps every discrete pole right of Re(z) = 0.5: no pole near the negative real
        axis (ringing at the sampling rate), real poles slower than ln(2)/Ts = 58 rad/s. It is
        inactive for these weights (closed-loop Re z >= 0.85) and only excludes aggressive gains.
    varpi = exp(-1.0 * Ts) (= 0.988 at 12 ms)
        (42) puts the poles in the disc |z| < varpi: every mode decays at least like exp(-t)
        (time constant <= 1 s). This constraint is active through the shared X: it pulls the
        slowest poles from ~2.1 to ~2.6 rad/s on z/psi.

    Achieved at Ts = 0.012 (for the lead's record): see the test suite, which prints the
    certificate; roughly h2 = 1.067 <= sqrt(tr N) = 1.158, hinf = 1.706 <= 3, spectral radius
    0.970 < 0.988, min Re(z) = 0.85 > 0.5.

    Parameters
    ----------
    Ts : float
        Inner-loop sampling time in s.

    Returns
    -------
    dict
    """
    H, Du, Dpi = inner_weights(INNER_BANDWIDTHS, INNER_STATE_WEIGHTS)
    return {
        "bandwidths": list(INNER_BANDWIDTHS),
        "state_weights": list(INNER_STATE_WEIGHTS),
        "H": H,
        "Du": Du,
        "Dpi": Dpi,
        "rho": 9.0,
        "epsilon": 0.5,
        "varpi": float(math.exp(-1.0 * Ts)),
    }


@dataclass(frozen=True)
class MixedH2HinfDesign:
    """Result of :func:`design_mixed_h2_hinf` (original coordinates).

    Attributes
    ----------
    K : (m, n) array
        State feedback ``u = K e`` (``K = Y X^-1``).
    X, P : (n, n) arrays
        LMI variables (``X = X' = T``).
    Y : (m, n) array
    N : (nz, nz) array
    rho, epsilon, varpi : float
        The data of the design.
    h2_bound : float
        ``sqrt(trace(N))``, upper bound of the H2 norm from pi to ``H e + Du u``.
    hinf_bound : float
        ``sqrt(rho)``.
    h2 : float
        H2 norm from pi to ``H e + Du u`` (Lyapunov equation).
    hinf : float
        H-infinity norm from pi to ``z = H e + Du u + Dpi pi`` (Hamiltonian bisection).
    hinf_frequency : float
        Frequency of the H-infinity peak, rad/sample.
    poles : (n,) complex array
        Closed-loop poles, eigenvalues of ``A + Bu K``.
    spectral_radius, min_real_part : float
    solver_status : str
        ``"optimal"`` (anything else raises).
    n_blocks : int
        Number of independent SDPs solved (see ``decompose`` of :func:`design_mixed_h2_hinf`).
    solve_time : float
        Wall-clock time of ``problem.solve`` (cvxpy compilation + Clarabel), summed over the
        blocks, s.
    solver_time : float
        Clarabel's own solve time, s.
    state_scaling, input_scaling : arrays
        Diagonal scalings used for the SDP (``e = diag(d) e~``, ``u = diag(s) u~``).
    certificate : dict
        Check name -> (value, bound, ok); see :func:`certify_mixed_h2_hinf`.
    """

    K: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    P: np.ndarray
    N: np.ndarray
    rho: float
    epsilon: float
    varpi: float
    h2_bound: float
    hinf_bound: float
    h2: float
    hinf: float
    hinf_frequency: float
    poles: np.ndarray
    spectral_radius: float
    min_real_part: float
    solver_status: str
    n_blocks: int
    solve_time: float
    solver_time: float
    state_scaling: np.ndarray
    input_scaling: np.ndarray
    certificate: Certificate

    @property
    def certificate_ok(self) -> bool:
        """True when every certificate check passed."""
        return all(ok for (_, _, ok) in self.certificate.values())


def _inner_lmi_matrices(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi, X, Y, P, N):
    """Numerical LMI matrices (39)-(42), each oriented so that it must be positive definite."""
    n = A.shape[0]
    mp = Bpi.shape[1]
    nz = H.shape[0]
    Cz = H @ X + Du @ Y
    AXBY = A @ X + Bu @ Y
    G = 2.0 * X - P
    L39 = np.block([[N, Cz], [Cz.T, G]])
    L40 = np.block(
        [
            [P, AXBY, Bpi, np.zeros((n, nz))],
            [AXBY.T, G, np.zeros((n, mp)), Cz.T],
            [Bpi.T, np.zeros((mp, n)), np.eye(mp), Dpi.T],
            [np.zeros((nz, n)), Cz, Dpi, rho * np.eye(nz)],
        ]
    )
    L41 = AXBY + AXBY.T - 2.0 * epsilon * X
    L42 = np.block([[varpi * X, -AXBY], [-AXBY.T, varpi * X]])  # = -(42) matrix
    return {
        "lmi39_h2": L39,
        "lmi40_hinf": L40,
        "lmi41_real_part": L41,
        "lmi42_disc": L42,
        "X_positive": X,
    }


def certify_mixed_h2_hinf(
    A: np.ndarray,
    Bu: np.ndarray,
    Bpi: np.ndarray,
    H: np.ndarray,
    Du: np.ndarray,
    Dpi: np.ndarray,
    rho: float,
    epsilon: float,
    varpi: float,
    K: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    P: np.ndarray,
    N: np.ndarray,
    *,
    lmi_margin: float = 1e-8,
    hinf_rtol: float = 1e-9,
    state_scaling: np.ndarray | None = None,
) -> tuple[Certificate, dict]:
    """Independent numerical certificate of a mixed H2/Hinf design (original coordinates).

    Checks (name: value vs bound):

    ``X_positive``, ``lmi39_h2``, ``lmi40_hinf``, ``lmi41_real_part``, ``lmi42_disc``
        Smallest eigenvalue of the Jacobi-normalised LMI matrix evaluated at the returned
        matrices (sign oriented so that it must be positive definite) ``> lmi_margin``. The
        normalisation ``diag(M)^-1/2 M diag(M)^-1/2`` is a congruence (it keeps the sign of
        the eigenvalues) and is invariant under diagonal scaling of the state, so the margin is
        scale free; rounding errors of the check itself are ~1e-14.
    ``K_equals_YXinv``
        ``||K X - Y|| / ||Y||`` ``<= 1e-8`` (the gain is the one the LMIs certify).
    ``spectral_radius``
        max |eig(A + Bu K)| ``< varpi``.
    ``min_real_part``
        ``-min Re eig(A + Bu K) < -epsilon`` (stored negated so every bound is an upper bound:
        value ``-min Re``, bound ``-epsilon``).
    ``hinf_norm``
        H-infinity norm from pi to ``z = (H + Du K) e + Dpi pi`` by :func:`hinf_norm_discrete`
        (not derived from the LMI), ``<= sqrt(rho) * (1 + hinf_rtol)``.
    ``h2_norm``
        H2 norm from pi to ``(H + Du K) e`` by :func:`h2_norm_discrete` ``<= sqrt(trace N)``.

    The ``ok`` flag is ``value < bound`` for the strict checks and ``value <= bound`` for the
    norm checks; for the LMI checks the stored value is ``-min_eig`` and the bound
    ``-lmi_margin`` so that ``ok`` reads the same way for all checks.

    Parameters
    ----------
    A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi
        Data of :func:`design_mixed_h2_hinf`.
    K : (m, n), X : (n, n), Y : (m, n), P : (n, n), N : (nz, nz)
        The design to certify.
    lmi_margin : float
    hinf_rtol : float
    state_scaling : (n,) array, optional
        Diagonal scaling used to condition the norm computations (default ``sqrt(diag X)``).

    Returns
    -------
    certificate : dict
    values : dict
        ``h2, h2_bound, hinf, hinf_bound, hinf_frequency, poles, spectral_radius,
        min_real_part`` and the LMI minimum eigenvalues.
    """
    A, Bu, Bpi = _as2d(A, "A"), _as2d(Bu, "Bu"), _as2d(Bpi, "Bpi")
    H, Du, Dpi = _as2d(H, "H"), _as2d(Du, "Du"), _as2d(Dpi, "Dpi")
    K, X, Y, P, N = (_as2d(M, nm) for M, nm in ((K, "K"), (X, "X"), (Y, "Y"), (P, "P"), (N, "N")))
    cert: Certificate = {}
    values: dict = {}
    lmis = _inner_lmi_matrices(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi, X, Y, P, N)
    for name in ("X_positive", "lmi39_h2", "lmi40_hinf", "lmi41_real_part", "lmi42_disc"):
        lam = _min_eig_normalized(lmis[name])
        values[name] = lam
        cert[name] = (-lam, -lmi_margin, bool(-lam < -lmi_margin))
    ny = max(np.linalg.norm(Y), 1e-300)
    res = float(np.linalg.norm(K @ X - Y) / ny)
    cert["K_equals_YXinv"] = (res, 1e-8, bool(res <= 1e-8))

    Acl = A + Bu @ K
    poles = np.linalg.eigvals(Acl)
    srad = float(np.max(np.abs(poles)))
    minre = float(np.min(poles.real))
    cert["spectral_radius"] = (srad, float(varpi), bool(srad < varpi))
    cert["min_real_part"] = (-minre, -float(epsilon), bool(minre > epsilon))

    if state_scaling is None:
        dx = np.diag(X)
        state_scaling = np.sqrt(dx) if np.all(dx > 0) else None
    Cz = H + Du @ K
    if srad < 1.0:
        hinf, th = hinf_norm_discrete(Acl, Bpi, Cz, Dpi, state_scaling=state_scaling)
        h2 = h2_norm_discrete(Acl, Bpi, Cz, state_scaling=state_scaling)
    else:
        hinf, th, h2 = float("inf"), float("nan"), float("inf")
    hb = math.sqrt(rho)
    trn = float(np.trace(N))
    h2b = math.sqrt(trn) if trn > 0 else 0.0
    cert["hinf_norm"] = (hinf, hb * (1.0 + hinf_rtol), bool(hinf <= hb * (1.0 + hinf_rtol)))
    cert["h2_norm"] = (h2, h2b, bool(h2 <= h2b))
    values.update(
        h2=h2,
        h2_bound=h2b,
        hinf=hinf,
        hinf_bound=hb,
        hinf_frequency=th,
        poles=poles,
        spectral_radius=srad,
        min_real_part=minre,
    )
    return cert, values


def _inner_auto_scaling(A, Bu, Bpi, H, Du) -> tuple[np.ndarray, np.ndarray]:
    """State/input scaling from the H2-optimal (LQR) closed loop: sqrt of Gramian diagonals."""
    n, m = Bu.shape
    try:
        Qw = H.T @ H
        Rw = Du.T @ Du
        Sw = H.T @ Du
        reg = 1e-9 * max(np.trace(Rw) / m, 1e-12)
        Pd = sla.solve_discrete_are(
            A, Bu, Qw + 1e-12 * np.trace(Qw) / n * np.eye(n), Rw + reg * np.eye(m), s=Sw
        )
        K0 = -np.linalg.solve(Rw + reg * np.eye(m) + Bu.T @ Pd @ Bu, Bu.T @ Pd @ A + Sw.T)
        Acl = A + Bu @ K0
        if not np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0:
            raise np.linalg.LinAlgError("unstable LQR")
        Bn = np.hstack([Bpi, Bu])  # excite through both channels
        d = _gramian_scaling(Acl, Bn)
        # one refinement in the scaled coordinates
        As = Acl / d[:, None] * d[None, :]
        W = sla.solve_discrete_lyapunov(As, (Bn / d[:, None]) @ (Bn / d[:, None]).T)
        d = d * np.sqrt(np.abs(np.diag(W)))
        d = np.maximum(d, 1e-12 * d.max())
        Ks = K0 * d[None, :]
        Ws = sla.solve_discrete_lyapunov(
            Acl / d[:, None] * d[None, :], (Bn / d[:, None]) @ (Bn / d[:, None]).T
        )
        s = np.sqrt(np.abs(np.diag(Ks @ Ws @ Ks.T)))
        s = np.maximum(s, 1e-12 * max(s.max(), 1e-300))
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(s)) and s.max() > 0):
            raise np.linalg.LinAlgError("bad scaling")
        return d, s
    except (np.linalg.LinAlgError, ValueError):
        return _gramian_scaling(A, np.hstack([Bpi, Bu])), np.ones(m)


def _decouple(A, Bu, Bpi, H, Du, Dpi) -> list[tuple[np.ndarray, ...]] | None:
    """Split the mixed problem into independent blocks (connected components of the data).

    Nodes are the states, the inputs u, the disturbances pi and the outputs z; every nonzero entry
    of A, Bu, Bpi, H, Du, Dpi is an edge. Returns a list of index arrays (states, u, pi, z) per
    component, or None when there is only one component or a component lacks a state, an input,
    a disturbance or an output (then the problem is solved as a whole).
    """
    n, m = Bu.shape
    mp = Bpi.shape[1]
    nz = H.shape[0]
    off_u, off_p, off_z = n, n + m, n + m + mp
    rows, cols = [], []
    for M, ro, co in (
        (A, 0, 0),
        (Bu, 0, off_u),
        (Bpi, 0, off_p),
        (H, off_z, 0),
        (Du, off_z, off_u),
        (Dpi, off_z, off_p),
    ):
        r, c = np.nonzero(M)
        rows.append(r + ro)
        cols.append(c + co)
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    tot = off_z + nz
    G = coo_matrix((np.ones(r.size), (r, c)), shape=(tot, tot))
    ncomp, lab = connected_components(G, directed=False)
    if ncomp <= 1:
        return None
    out = []
    for k in range(ncomp):
        idx = np.flatnonzero(lab == k)
        ix = idx[idx < off_u]
        iu = idx[(idx >= off_u) & (idx < off_p)] - off_u
        ip = idx[(idx >= off_p) & (idx < off_z)] - off_p
        iz = idx[idx >= off_z] - off_z
        if min(ix.size, iu.size, ip.size, iz.size) == 0:
            return None  # degenerate block (no state, input, disturbance or output): no split
        out.append((ix, iu, ip, iz))
    return out


def _solve_mixed_block(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi, d, s, margin, solver_options):
    """Solve (39)-(42) for one block in the scaled coordinates; return original-coordinate data."""
    n, m = Bu.shape
    mp = Bpi.shape[1]
    nz = H.shape[0]
    As = A / d[:, None] * d[None, :]
    Bus = Bu / d[:, None] * s[None, :]
    Bps = Bpi / d[:, None]
    Hs = H * d[None, :]
    Dus = Du * s[None, :]

    X = cp.Variable((n, n), symmetric=True)
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    Cz = Hs @ X + Dus @ Y
    AXBY = As @ X + Bus @ Y
    G = 2 * X - P
    if nz > 0:
        N = cp.Variable((nz, nz), symmetric=True)
        l39 = cp.bmat([[N, Cz], [Cz.T, G]])
        l40 = cp.bmat(
            [
                [P, AXBY, Bps, np.zeros((n, nz))],
                [AXBY.T, G, np.zeros((n, mp)), Cz.T],
                [Bps.T, np.zeros((mp, n)), np.eye(mp), Dpi.T],
                [np.zeros((nz, n)), Cz, Dpi, rho * np.eye(nz)],
            ]
        )
        objective = cp.trace(N)
    else:  # pragma: no cover - degenerate block without performance output
        N = None
        l39 = G
        l40 = cp.bmat(
            [[P, AXBY, Bps], [AXBY.T, G, np.zeros((n, mp))], [Bps.T, np.zeros((mp, n)), np.eye(mp)]]
        )
        objective = cp.Constant(0.0)
    # (42) after the constant congruence T = [[I, 0], [I/sqrt(h), I/sqrt(h)]]:
    # T [[varpi X, -AXBY], [*, varpi X]] T' =
    #   [[varpi X, (varpi X - AXBY)/sqrt(h)], [*, (2 varpi X - AXBY - AXBY')/h]].
    # For A close to I (fast sampling) the original matrix is nearly singular ([[X, -X], [-X, X]]
    # plus O(h)); the congruent form has O(1) blocks. h ~ ||A - I|| (clipped to [1e-6, 1]).
    h = float(np.clip(np.linalg.norm(As - np.eye(n), 2), 1e-6, 1.0))
    dX = varpi * X - AXBY
    l42 = cp.bmat([[varpi * X, dX / math.sqrt(h)], [dX.T / math.sqrt(h), (dX + dX.T) / h]])
    cons = [
        _psd_margin(X, margin),
        _psd_margin(l39, margin),
        _psd_margin(l40, margin),
        _psd_margin(AXBY + AXBY.T - 2 * epsilon * X, margin),
        _psd_margin(l42, margin),
    ]
    prob = cp.Problem(cp.Minimize(objective), cons)
    wall, stime = _solve(prob, solver_options, "design_mixed_h2_hinf")
    Xs, Ys, Ps = _sym(X.value), np.asarray(Y.value), _sym(P.value)
    Ns = _sym(N.value) if N is not None else np.zeros((0, 0))
    Ks = np.linalg.solve(Xs.T, Ys.T).T  # Y X^-1 in scaled coordinates
    Xo = Xs * d[:, None] * d[None, :]
    Po = Ps * d[:, None] * d[None, :]
    Yo = Ys * s[:, None] * d[None, :]
    Ko = Ks * s[:, None] / d[None, :]
    return Xo, Yo, Po, Ns, Ko, wall, stime


def design_mixed_h2_hinf(
    A: np.ndarray,
    Bu: np.ndarray,
    Bpi: np.ndarray,
    H: np.ndarray,
    Du: np.ndarray,
    Dpi: np.ndarray,
    rho: float,
    epsilon: float,
    varpi: float,
    *,
    state_scaling: np.ndarray | None = None,
    input_scaling: np.ndarray | None = None,
    margin: float = 1e-5,
    lmi_margin: float = 1e-8,
    hinf_rtol: float = 1e-9,
    decompose: bool = True,
    solver_options: Mapping | None = None,
) -> MixedH2HinfDesign:
    """Discrete mixed H2/H-infinity state feedback with LMI pole region (paper eqs. 38-42).

    System ``e+ = A e + Bu u + Bpi pi``, ``u = K e``, performance output
    ``z = H e + Du u + Dpi pi``. Solves::

        min  trace(N)  over  X = X' (= T), Y, P = P', N = N'
        (39) [[N, H X + Du Y], [*, 2X - P]] > 0
        (40) [[P, A X + Bu Y, Bpi, 0], [*, 2X - P, 0, X H' + Y' Du'], [*, *, I, Dpi'],
              [*, *, *, rho I]] > 0
        (41) X A' + A X + Y' Bu' + Bu Y - 2 epsilon X > 0
        (42) [[-varpi X, A X + Bu Y], [*, -varpi X]] < 0,      X > 0

    and returns ``K = Y X^-1``. (The paper prints ``K = -Y X^-1``; with the closed loop written as
    ``A X + Bu Y`` the consistent sign is ``+``.) With ``X = X'`` the extended term
    ``X + X' - P`` of the paper becomes ``2X - P``. Meaning of the constraints:

    * (40) => ``||pi -> z||_inf < sqrt(rho)`` and, with (39),
      ``||pi -> H e + Du u||_2 < sqrt(trace N)`` (the H2 part has no feedthrough);
    * (41) => every closed-loop pole has ``Re z > epsilon``; (42) => ``|z| < varpi``.

    Strict inequalities are imposed with the margin ``margin * I`` in the scaled coordinates
    (``>= margin I`` / ``<= -margin I``), so the certificate has real slack.

    Numerics: the 20-state chain model has input matrices from ``Ts^5/120 ~ 2e-12`` to
    ``Ts ~ 1e-2`` and a closed-loop Gramian spanning 3 decades; the SDP is therefore solved in
    the coordinates ``e = diag(d) e~``, ``u = diag(s) u~`` (a similarity transform of the state and
    a scaling of the internal signal ``u``; neither changes any certified quantity). By default
    ``d`` and ``s`` are the square roots of the diagonal of the state and input covariances of
    the H2-optimal (LQR) closed loop, so that the scaled X has an O(1) diagonal. The certificate
    is computed afterwards from the original-coordinate matrices (see
    :func:`certify_mixed_h2_hinf`).

    Parameters
    ----------
    A : (n, n) array
    Bu : (n, m) array
    Bpi : (n, mp) array
    H : (nz, n) array
    Du : (nz, m) array
    Dpi : (nz, mp) array
    rho : float
        Bound on the squared H-infinity norm (the paper's tilde-rho).
    epsilon : float
        Lower bound of the real part of the closed-loop poles, (41).
    varpi : float
        Radius of the pole disc, (42).
    state_scaling : (n,) array, optional
    input_scaling : (m,) array, optional
        Override the automatic scalings.
    margin : float
        Strictness margin of the LMIs in the scaled coordinates (where the matrices are O(1)):
        each LMI is imposed as ``>= margin * I``. 1e-5 changes the optimum by ~4e-4 relative
        and leaves a Jacobi-normalised eigenvalue slack of >= ~1e-7 in the certificate.
    lmi_margin, hinf_rtol : float
        Certificate tolerances, see :func:`certify_mixed_h2_hinf`.
    decompose : bool
        Split the SDP into independent blocks when the data decouple (connected components of
        the nonzero pattern of A, Bu, Bpi, H, Du, Dpi; e.g. the 4 output chains). This is exact:
        the LMIs of block-diagonal data are satisfied by block-diagonal variables iff they are
        satisfied blockwise, and trace(N) is the sum of the blocks' traces. It turns one
        68 x 68 LMI problem (~12 s) into four 17 x 17 ones (~0.2 s).
    solver_options : mapping, optional
        Clarabel settings overriding :data:`CLARABEL_DEFAULTS`.

    Returns
    -------
    MixedH2HinfDesign

    Raises
    ------
    LMIDesignError
        Solver status other than ``optimal`` (infeasible data such as a too small ``rho`` or an
        empty pole region give ``infeasible``), or a failed certificate check.
    """
    A, Bu, Bpi = _as2d(A, "A"), _as2d(Bu, "Bu"), _as2d(Bpi, "Bpi")
    H, Du, Dpi = _as2d(H, "H"), _as2d(Du, "Du"), _as2d(Dpi, "Dpi")
    n, m = Bu.shape
    mp = Bpi.shape[1]
    nz = H.shape[0]
    if A.shape != (n, n) or Bpi.shape[0] != n or H.shape[1] != n:
        raise ValueError("inconsistent shapes of A, Bu, Bpi, H")
    if Du.shape != (nz, m) or Dpi.shape != (nz, mp):
        raise ValueError("inconsistent shapes of Du, Dpi")
    if not (rho > 0 and varpi > 0):
        raise ValueError("rho and varpi must be positive")

    if state_scaling is None or input_scaling is None:
        d_auto, s_auto = _inner_auto_scaling(A, Bu, Bpi, H, Du)
    d = d_auto if state_scaling is None else _positive_scaling(state_scaling, n, "state_scaling")
    s = s_auto if input_scaling is None else _positive_scaling(input_scaling, m, "input_scaling")

    blocks = _decouple(A, Bu, Bpi, H, Du, Dpi) if decompose else None
    if blocks is None:
        blocks = [(np.arange(n), np.arange(m), np.arange(mp), np.arange(nz))]
    Xo = np.zeros((n, n))
    Po = np.zeros((n, n))
    Yo = np.zeros((m, n))
    Ko = np.zeros((m, n))
    Nv = np.zeros((nz, nz))
    wall = 0.0
    stime = 0.0
    status = cp.OPTIMAL
    for ix, iu, ip, iz in blocks:
        sub = _solve_mixed_block(
            A[np.ix_(ix, ix)],
            Bu[np.ix_(ix, iu)],
            Bpi[np.ix_(ix, ip)],
            H[np.ix_(iz, ix)],
            Du[np.ix_(iz, iu)],
            Dpi[np.ix_(iz, ip)],
            rho,
            epsilon,
            varpi,
            d[ix],
            s[iu],
            margin,
            solver_options,
        )
        Xb, Yb, Pb, Nb, Kb, w_b, t_b = sub
        Xo[np.ix_(ix, ix)] = Xb
        Po[np.ix_(ix, ix)] = Pb
        Yo[np.ix_(iu, ix)] = Yb
        Ko[np.ix_(iu, ix)] = Kb
        Nv[np.ix_(iz, iz)] = Nb
        wall += w_b
        stime += t_b

    cert, vals = certify_mixed_h2_hinf(
        A,
        Bu,
        Bpi,
        H,
        Du,
        Dpi,
        rho,
        epsilon,
        varpi,
        Ko,
        Xo,
        Yo,
        Po,
        Nv,
        lmi_margin=lmi_margin,
        hinf_rtol=hinf_rtol,
        state_scaling=d,
    )
    raise_if_certificate_failed("design_mixed_h2_hinf", cert)
    return MixedH2HinfDesign(
        K=_frozen(Ko),
        X=_frozen(Xo),
        Y=_frozen(Yo),
        P=_frozen(Po),
        N=_frozen(Nv),
        rho=float(rho),
        epsilon=float(epsilon),
        varpi=float(varpi),
        h2_bound=vals["h2_bound"],
        hinf_bound=vals["hinf_bound"],
        h2=vals["h2"],
        hinf=vals["hinf"],
        hinf_frequency=vals["hinf_frequency"],
        poles=_frozen_complex(vals["poles"]),
        spectral_radius=vals["spectral_radius"],
        min_real_part=vals["min_real_part"],
        solver_status=str(status),
        n_blocks=len(blocks),
        solve_time=wall,
        solver_time=stime,
        state_scaling=_frozen(d),
        input_scaling=_frozen(s),
        certificate=cert,
    )


# ----------------------------------------------------------------------------------------------
# outer loop: discretisation, polytopic Lyapunov design, adaptive gain
# ----------------------------------------------------------------------------------------------


def euler_discretize_with_integrators(
    Ac: np.ndarray, Bc: np.ndarray, T: float, n_int_rows: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Integral augmentation and Euler discretisation of the outer-loop model, eqs. (16)-(17).

    ``A_hat = [[Ac, 0], [C_int, 0]]`` and ``B_hat = [Bc; 0]`` with ``C_int = [I, 0]``: the
    ``n_int_rows`` new states integrate the first ``n_int_rows`` states (x and y errors). The
    Euler map gives ``A_d = I + T * A_hat`` and ``B_d = T * B_hat``.

    Parameters
    ----------
    Ac : (n, n) array
    Bc : (n, m) array
    T : float
        Sampling time in s (paper: T_so = 0.12).
    n_int_rows : int
        Number of integral states (<= n).

    Returns
    -------
    A_d : (n + n_int_rows, n + n_int_rows) array
    B_d : (n + n_int_rows, m) array
    """
    Ac = _as2d(Ac, "Ac")
    Bc = _as2d(Bc, "Bc")
    n, m = Bc.shape
    if Ac.shape != (n, n) or not 0 <= n_int_rows <= n or not T > 0:
        raise ValueError("inconsistent Ac/Bc/n_int_rows or T <= 0")
    na = n + n_int_rows
    Ah = np.zeros((na, na))
    Ah[:n, :n] = Ac
    Ah[n:, :n_int_rows] = np.eye(n_int_rows)
    Bh = np.zeros((na, m))
    Bh[:n] = Bc
    return np.eye(na) + T * Ah, T * Bh


def mismatch_gain(A: np.ndarray, B: np.ndarray, P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Adaptive mismatch gain (26): ``K = -(R + B' P B)^-1 B' P A``.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    P : (n, n) array
    R : (m, m) array

    Returns
    -------
    K : (m, n) array, the control is ``v = K e``.
    """
    PB = P @ B
    return -np.linalg.solve(R + B.T @ PB, PB.T @ A)


def mismatch_gain_batch(A: np.ndarray, B: np.ndarray, P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Vectorised (26) for a stack of models.

    Parameters
    ----------
    A : (k, n, n) array
    B : (k, n, m) array
    P : (n, n) array
    R : (m, m) array

    Returns
    -------
    K : (k, m, n) array
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    PB = np.einsum("ij,kjm->kim", P, B)
    BtPB = np.einsum("kim,kil->kml", B, PB)
    BtPA = np.einsum("kim,kin->kmn", PB, A)
    return -np.linalg.solve(R[None] + BtPB, BtPA)


@dataclass(frozen=True)
class MismatchGainSchedule:
    """Cheap online evaluation of (26) at ``A(iota) = sum iota_i A_i``, ``B(iota) = sum iota_i B_i``.

    ``B(iota)' P B(iota)`` and ``B(iota)' P A(iota)`` are quadratic forms in the vertex weights, so
    the vertex products ``B_i' P B_j`` and ``B_i' P A_j`` are precomputed once; an online gain then
    costs two small contractions and one ``m x m`` solve (m = 2 for the outer loop).

    Attributes
    ----------
    BPB : (nv, nv, m, m) array
    BPA : (nv, nv, m, n) array
    R : (m, m) array
    """

    BPB: np.ndarray
    BPA: np.ndarray
    R: np.ndarray

    @classmethod
    def from_vertices(cls, A_list, B_list, P, R) -> MismatchGainSchedule:
        """Precompute from vertex models ``A_list`` (nv of (n, n)), ``B_list`` (nv of (n, m))."""
        A = np.asarray(A_list, dtype=float)
        B = np.asarray(B_list, dtype=float)
        P = np.asarray(P, dtype=float)
        PB = np.einsum("ij,vjm->vim", P, B)
        BPB = np.einsum("vim,wil->vwml", B, PB)
        BPA = np.einsum("vim,win->vwmn", PB, A)
        return cls(BPB=_frozen(BPB), BPA=_frozen(BPA), R=_frozen(np.asarray(R, dtype=float)))

    def gain(self, iota: np.ndarray) -> np.ndarray:
        """K(iota), (m, n), for vertex weights iota (nv,) (nonnegative, summing to one)."""
        w = np.asarray(iota, dtype=float)
        W = np.outer(w, w)
        M = self.R + np.einsum("vw,vwml->ml", W, self.BPB)
        F = np.einsum("vw,vwmn->mn", W, self.BPA)
        return -np.linalg.solve(M, F)

    def gains(self, iotas: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`gain`: iotas (k, nv) -> (k, m, n)."""
        w = np.asarray(iotas, dtype=float)
        W = np.einsum("kv,kw->kvw", w, w)
        M = self.R[None] + np.einsum("kvw,vwml->kml", W, self.BPB)
        F = np.einsum("kvw,vwmn->kmn", W, self.BPA)
        return -np.linalg.solve(M, F)


def box_vertices(half_widths: Sequence[float], center: Sequence[float] | None = None) -> np.ndarray:
    """Vertices of the box ``center +- half_widths`` in the order used by :func:`box_vertex_weights`.

    The order is that of ``itertools.product([-1, 1], repeat=d)`` (first coordinate slowest);
    for the paper's polytope Delta = {+-1, +-1}: (-1,-1), (-1,+1), (+1,-1), (+1,+1).

    Returns
    -------
    (2**d, d) array
    """
    h = np.asarray(half_widths, dtype=float).reshape(-1)
    c = np.zeros_like(h) if center is None else np.asarray(center, dtype=float).reshape(-1)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=h.size)))
    return c[None, :] + signs * h[None, :]


def box_vertex_weights(
    zeta: np.ndarray, half_widths: Sequence[float], center: Sequence[float] | None = None
) -> np.ndarray:
    """Multilinear convex weights ``iota`` of a point of a box polytope (clipped into the box).

    ``iota_v = prod_k (1 + s_vk * t_k) / 2`` with ``t = (zeta - center) / half_widths`` and the
    vertex signs ``s_v`` ordered as in :func:`box_vertices`. The weights are >= 0, sum to one and
    reproduce the point: ``sum_v iota_v * vertex_v = zeta``.

    Parameters
    ----------
    zeta : (d,) or (k, d) array
    half_widths : (d,) sequence
    center : (d,) sequence, optional

    Returns
    -------
    (2**d,) or (k, 2**d) array
    """
    h = np.asarray(half_widths, dtype=float).reshape(-1)
    c = np.zeros_like(h) if center is None else np.asarray(center, dtype=float).reshape(-1)
    z = np.asarray(zeta, dtype=float)
    single = z.ndim == 1
    z = np.atleast_2d(z)
    t = np.clip((z - c[None, :]) / h[None, :], -1.0, 1.0)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=h.size)))
    iota = np.prod(0.5 * (1.0 + signs[None, :, :] * t[:, None, :]), axis=2)
    return iota[0] if single else iota


def simplex_grid(n_vertices: int, divisions: int) -> np.ndarray:
    """All convex weights with entries ``k / divisions`` (includes vertices and the centroid).

    Returns
    -------
    (n_points, n_vertices) array
    """
    pts = [
        np.array(c, dtype=float) / divisions
        for c in itertools.product(range(divisions + 1), repeat=n_vertices)
        if sum(c) == divisions
    ]
    pts.append(np.full(n_vertices, 1.0 / n_vertices))
    return np.array(pts)


@dataclass(frozen=True)
class OuterLyapunovDesign:
    """Result of :func:`design_outer_lyapunov` (original coordinates).

    Attributes
    ----------
    P : (n, n) array
        Lyapunov / terminal-cost matrix, ``P = S^-1``.
    S : (n, n) array
    Y : (nv, m, n) array
        Vertex variables of (24), ``Y_i = K_i S``.
    K_vertices : (nv, m, n) array
        Gains (26) at the vertices.
    schedule : MismatchGainSchedule
        Online evaluation of (26) at interior points.
    trace_P : float
        ``trace(P)``, the objective of (25).
    trace_lower_bound : float
        ``max_i trace(P_dare,i)``, a lower bound of the optimal trace(P) (nan for "minimize").
    lmi_certificate_margin : float
        Largest eigenvalue over the vertices of ``A_f' P A_f + K' R K + Q - P`` with K from (26)
        (negative; must be <= -certificate_margin).
    grid_certificate_margin : float
        The same maximum over the grid of convex combinations.
    spectral_radius_vertices : (nv,) array
        Spectral radii of ``A_i + B_i K_i``.
    margin, certificate_margin : float
        Imposed strictness (Q is replaced by Q + margin I in (24)) and required certificate
        margin for (23).
    method : str
    trials : tuple of (t, status)
        The feasibility trials ``trace(P) <= t`` of the bisection and their statuses.
    solver_status : str
    solve_time, solver_time : float
        Wall time of all ``problem.solve`` calls (all trials) and Clarabel's own time of the
        successful ones, s.
    state_scaling, input_scaling : arrays
    certificate : dict
        See :func:`certify_outer_lyapunov`.
    """

    P: np.ndarray
    S: np.ndarray
    Y: np.ndarray
    K_vertices: np.ndarray
    schedule: MismatchGainSchedule
    trace_P: float
    trace_lower_bound: float
    lmi_certificate_margin: float
    grid_certificate_margin: float
    spectral_radius_vertices: np.ndarray
    margin: float
    certificate_margin: float
    method: str
    trials: tuple
    solver_status: str
    solve_time: float
    solver_time: float
    state_scaling: np.ndarray
    input_scaling: np.ndarray
    certificate: Certificate

    @property
    def certificate_ok(self) -> bool:
        """True when every certificate check passed."""
        return all(ok for (_, _, ok) in self.certificate.values())

    def gain(self, iota: np.ndarray) -> np.ndarray:
        """K(iota) of (26) at the convex combination with vertex weights ``iota``."""
        return self.schedule.gain(iota)


def _decrease_matrix(A, B, P, Q, R, K):
    """Left-hand side of (23): ``A_f' P A_f + K' R K + Q - P`` with ``A_f = A + B K``."""
    Af = A + B @ K
    return _sym(Af.T @ P @ Af + K.T @ R @ K + Q - P)


def certify_outer_lyapunov(
    A_list: Sequence[np.ndarray],
    B_list: Sequence[np.ndarray],
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    *,
    certificate_margin: float,
    grid_divisions: int = 4,
) -> tuple[Certificate, dict]:
    """Independent numerical certificate of the outer-loop Lyapunov design.

    With ``K`` from (26) evaluated at each model (vertex or grid point), checks
    (value vs bound, ``ok`` means ``value <= bound`` or ``<`` for strict ones):

    ``P_positive``
        ``-lambda_min(P) < -certificate_margin`` (P > 0 with margin).
    ``lmi23_vertices``
        max over vertices of ``lambda_max(A_f' P A_f + K' R K + Q - P) <= -certificate_margin``.
    ``spectral_radius_vertices``
        max over vertices of ``rho(A_i + B_i K_i) < 1``.
    ``lmi23_grid``, ``spectral_radius_grid``
        The same on all convex combinations ``iota`` of :func:`simplex_grid` (the online gain is
        computed at interior points; the vertex LMIs with vertex-dependent ``Y_i`` guarantee the
        interior only when ``B`` is constant, so this is checked explicitly).

    Parameters
    ----------
    A_list : sequence of (n, n) arrays
    B_list : sequence of (n, m) arrays
    Q : (n, n) array
    R : (m, m) array
    P : (n, n) array
    certificate_margin : float
    grid_divisions : int
        Resolution of the simplex grid (``k / grid_divisions``).

    Returns
    -------
    certificate : dict
    values : dict
        ``K_vertices, lmi23_vertex_eigs, spectral_radius_vertices, lmi23_grid_max,
        spectral_radius_grid_max, P_min_eig``.
    """
    A = np.asarray(A_list, dtype=float)
    B = np.asarray(B_list, dtype=float)
    Q = _as2d(Q, "Q")
    R = _as2d(R, "R")
    P = _sym(_as2d(P, "P"))
    cm = float(certificate_margin)
    cert: Certificate = {}
    pmin = float(np.linalg.eigvalsh(P)[0])
    cert["P_positive"] = (-pmin, -cm, bool(pmin > cm))

    Kv = mismatch_gain_batch(A, B, P, R)
    lam_v = np.array(
        [
            np.linalg.eigvalsh(_decrease_matrix(A[i], B[i], P, Q, R, Kv[i]))[-1]
            for i in range(A.shape[0])
        ]
    )
    rad_v = np.array(
        [np.max(np.abs(np.linalg.eigvals(A[i] + B[i] @ Kv[i]))) for i in range(A.shape[0])]
    )
    cert["lmi23_vertices"] = (float(lam_v.max()), -cm, bool(lam_v.max() <= -cm))
    cert["spectral_radius_vertices"] = (float(rad_v.max()), 1.0, bool(rad_v.max() < 1.0))

    iotas = simplex_grid(A.shape[0], grid_divisions)
    Ag = np.einsum("kv,vij->kij", iotas, A)
    Bg = np.einsum("kv,vij->kij", iotas, B)
    Kg = mismatch_gain_batch(Ag, Bg, P, R)
    lam_g = max(
        np.linalg.eigvalsh(_decrease_matrix(Ag[k], Bg[k], P, Q, R, Kg[k]))[-1]
        for k in range(iotas.shape[0])
    )
    rad_g = max(
        np.max(np.abs(np.linalg.eigvals(Ag[k] + Bg[k] @ Kg[k]))) for k in range(iotas.shape[0])
    )
    cert["lmi23_grid"] = (float(lam_g), -cm, bool(lam_g <= -cm))
    cert["spectral_radius_grid"] = (float(rad_g), 1.0, bool(rad_g < 1.0))
    values = {
        "K_vertices": Kv,
        "lmi23_vertex_eigs": lam_v,
        "spectral_radius_vertices": rad_v,
        "lmi23_grid_max": float(lam_g),
        "spectral_radius_grid_max": float(rad_g),
        "P_min_eig": pmin,
    }
    return cert, values


def _outer_auto_scaling(A, B, Q, R) -> tuple[np.ndarray, np.ndarray, float]:
    """Scaling from the Riccati solution at the mean vertex: ``E = diag(P)^-1/2``,
    ``V = diag(R + B'PB)^-1/2``; reference cost ``trace(P)``. Bryson scaling as fallback."""
    Am = A.mean(axis=0)
    Bm = B.mean(axis=0)
    try:
        Pd = _sym(sla.solve_discrete_are(Am, Bm, Q, R))
        if not (np.all(np.isfinite(Pd)) and np.linalg.eigvalsh(Pd)[0] > 0):
            raise np.linalg.LinAlgError("DARE failed")
        e = 1.0 / np.sqrt(np.diag(Pd))
        v = 1.0 / np.sqrt(np.diag(R + Bm.T @ Pd @ Bm))
        return e, v, float(np.trace(Pd))
    except (np.linalg.LinAlgError, ValueError):
        e = 1.0 / np.sqrt(np.diag(Q))
        v = 1.0 / np.sqrt(np.diag(R))
        return e, v, float(np.sum(1.0 / e**2))


def _sqrtm_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(_sym(M))
    return _sym((V * np.sqrt(np.clip(w, 0.0, None))) @ V.T)


def design_outer_lyapunov(
    A_list: Sequence[np.ndarray],
    B_list: Sequence[np.ndarray],
    Q: np.ndarray,
    R: np.ndarray,
    *,
    state_scaling: np.ndarray | None = None,
    input_scaling: np.ndarray | None = None,
    margin: float | None = None,
    certificate_margin: float | None = None,
    method: str = "bisection",
    opt_rtol: float = 1e-3,
    grid_divisions: int = 4,
    solver_options: Mapping | None = None,
) -> OuterLyapunovDesign:
    """Common Lyapunov matrix of the polytopic outer-loop model, eqs. (22)-(26).

    For the vertices ``(A_i, B_i)`` the problem (25) is::

        min  trace(Z)  over  S = S' > 0, Y_i, Z = Z'
        s.t. [[Z, I], [I, S]] >= 0
             (24) [[S, H_i', S Qm^1/2, Y_i' R^1/2], [H_i, S, 0, 0], [Qm^1/2 S, 0, I, 0],
                   [R^1/2 Y_i, 0, 0, I]] >= 0,   H_i = A_i S + B_i Y_i,   every vertex i,

    with ``P = S^-1``. (24) is (23) with ``K_i = Y_i S^-1`` after two Schur complements and the
    congruence ``diag(P^-1, I, I, I)``. The online gain is (26), see :func:`mismatch_gain` and
    :class:`MismatchGainSchedule`.

    Objective: the paper's ``min trace(P) = trace(S^-1)`` is not linear in S (it is convex, but
    not an SDP objective). It is replaced by the standard epigraph surrogate ``min trace(Z)`` with
    ``[[Z, I], [I, S]] >= 0``, i.e. ``Z >= S^-1``. At the optimum ``Z = S^-1``, so the surrogate
    is in fact exact: its minimum equals the minimum of ``trace(P)``.

    Strictness: ``Qm = Q + margin * I`` is used in (24), which makes (23) hold with
    ``<= -margin * I`` for ``K_i = Y_i S^-1`` and, since (26) minimises the left-hand side of (23)
    over K for the given P, also for the gain (26). The certificate requires
    ``<= -certificate_margin * I`` (default ``margin / 2``), leaving half of the slack for solver
    residuals. Minimising trace(P) drives (23) to its boundary: without a margin the solver's
    residuals (amplified by ``|P|^2`` from the S-form to the P-form, ~1e-5 here) decide the sign.

    Solution method (``method``):

    ``"bisection"`` (default)
        With several (nearly) identical vertices the dual multipliers of (24) are (nearly)
        non-unique and the optimum lies where nearly parallel constraint boundaries meet; a
        direct minimisation then stalls at a ~1e-6 relative gap and Clarabel reports
        ``AlmostSolved`` (``optimal_inaccurate``) or a numerical error, depending on settings and
        vertex order, even for two identical vertices. Instead the optimum is bracketed by
        feasibility problems (zero objective, always well posed) ``trace(P) <= t``: the lower
        bound ``t_lb = max_i trace(P_dare,i)`` is exact a priori (every P feasible for (23) at
        vertex i dominates the Riccati solution of that vertex with ``Qm``, R); ``t`` is raised
        from ``(1 + opt_rtol) t_lb`` by doubling the excess until a feasibility problem is
        solved to ``optimal``, then bisected until ``t_hi / t_lo - 1 <= opt_rtol``. The result
        satisfies ``trace(P) <= (1 + opt_rtol) * t_lb <= (1 + opt_rtol) * min trace(P)`` when
        the first trial succeeds (the 4e-5 spread model: one solve), and is within
        ``opt_rtol`` of the best bracket otherwise. Statuses other than ``optimal`` of a trial
        count as "not certified feasible".
    ``"minimize"``
        The literal direct minimisation (one solve; raises unless ``optimal``).

    Numerics: the SDP is solved for ``x = diag(E) x~``, ``u = diag(V) u~`` (similarity transform
    of the state, scaling of the input): ``A~ = E^-1 A E``, ``B~ = E^-1 B V``, ``Qm~ = E Qm E``,
    ``R~ = V R V``, ``S~ = E^-1 S E^-1``, ``Y~ = V^-1 Y E^-1``; the objective is kept as
    ``trace(P) = trace(E^-1 Z~ E^-1)`` (normalised by the reference value). By default
    ``E = diag(P_ref)^-1/2`` and ``V = diag(R + B'P_ref B)^-1/2`` with ``P_ref`` the Riccati solution
    at the mean vertex, so that ``P~`` has a unit diagonal (eigenvalues 0.05 ... 3.1 for the
    paper's weights, against 0.5 ... 160 unscaled); if that Riccati equation fails, Bryson
    scaling ``E = diag(Q)^-1/2``, ``V = diag(R)^-1/2`` (which for the paper's R is V = (13, 15)).
    Writing the vertices as a mean model plus deviations is not needed: cvxpy adds the
    coefficients back together, and double precision represents the ~1e-5 relative differences
    to ~1e-11. The certificate is computed in the original coordinates.

    Parameters
    ----------
    A_list : sequence of nv (n, n) arrays
    B_list : sequence of nv (n, m) arrays
    Q : (n, n) array, Q > 0
    R : (m, m) array, R > 0
    state_scaling : (n,) array, optional
    input_scaling : (m,) array, optional
    margin : float, optional
        Strictness of (23) in original coordinates; default ``1e-2 * lambda_min(Q)``
        (1.1e-4 for the paper's Q).
    certificate_margin : float, optional
        Default ``margin / 2``.
    method : {"bisection", "minimize"}
    opt_rtol : float
        Relative optimality tolerance of the bisection on trace(P).
    grid_divisions : int
        Resolution of the interior grid of the certificate.
    solver_options : mapping, optional
        Clarabel settings overriding :data:`CLARABEL_DEFAULTS`.

    Returns
    -------
    OuterLyapunovDesign

    Raises
    ------
    LMIDesignError
        No trial solved to ``optimal`` (check ``"solver_status"``), or a failed certificate check.
    """
    A = np.asarray(A_list, dtype=float)
    B = np.asarray(B_list, dtype=float)
    if A.ndim != 3 or B.ndim != 3 or A.shape[0] != B.shape[0] or A.shape[0] < 1:
        raise ValueError("A_list and B_list must be equally long sequences of matrices")
    nv, n, _ = A.shape
    m = B.shape[2]
    if A.shape[1:] != (n, n) or B.shape[1] != n:
        raise ValueError("inconsistent vertex shapes")
    Q = _sym(_as2d(Q, "Q"))
    R = _sym(_as2d(R, "R"))
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError("inconsistent shapes of Q, R")
    qmin = float(np.linalg.eigvalsh(Q)[0])
    if qmin <= 0 or np.linalg.eigvalsh(R)[0] <= 0:
        raise ValueError("Q and R must be positive definite")
    if method not in ("bisection", "minimize"):
        raise ValueError("method must be 'bisection' or 'minimize'")
    delta = 1e-2 * qmin if margin is None else float(margin)
    cmargin = 0.5 * delta if certificate_margin is None else float(certificate_margin)
    Qm = Q + delta * np.eye(n)

    e_auto, v_auto, p_ref = _outer_auto_scaling(A, B, Q, R)
    e = e_auto if state_scaling is None else _positive_scaling(state_scaling, n, "state_scaling")
    v = v_auto if input_scaling is None else _positive_scaling(input_scaling, m, "input_scaling")
    As = A / e[None, :, None] * e[None, None, :]
    Bs = B / e[None, :, None] * v[None, None, :]
    Qh = _sqrtm_psd(Qm * e[:, None] * e[None, :])
    Rh = _sqrtm_psd(R * v[:, None] * v[None, :])

    S = cp.Variable((n, n), symmetric=True)
    Z = cp.Variable((n, n), symmetric=True)
    Ys = [cp.Variable((m, n)) for _ in range(nv)]
    I_n = np.eye(n)
    cons = [_psd_margin(cp.bmat([[Z, I_n], [I_n, S]]), 0.0)]
    for i in range(nv):
        Hi = As[i] @ S + Bs[i] @ Ys[i]
        QS = Qh @ S
        RY = Rh @ Ys[i]
        L = cp.bmat(
            [
                [S, Hi.T, QS.T, RY.T],
                [Hi, S, np.zeros((n, n)), np.zeros((n, m))],
                [QS, np.zeros((n, n)), I_n, np.zeros((n, m))],
                [RY, np.zeros((m, n)), np.zeros((m, n)), np.eye(m)],
            ]
        )
        cons.append(_psd_margin(L, 0.0))
    # trace(P) = trace(E^-1 Z~ E^-1), normalised by the reference value: O(1) for the solver.
    trace_scaled = cp.sum(cp.multiply(1.0 / e**2 / p_ref, cp.diag(Z)))

    wall = 0.0
    stime = 0.0
    trials: list[tuple[float, str]] = []
    t_lb = float("nan")
    if method == "bisection":
        t_lb = _riccati_trace_lower_bound(A, B, Qm, R)
    if method == "minimize" or not math.isfinite(t_lb):
        prob = cp.Problem(cp.Minimize(trace_scaled), cons)
        wall, stime = _solve(prob, solver_options, "design_outer_lyapunov")
        sol = (_sym(S.value), [np.asarray(Y.value) for Y in Ys])
        status = str(prob.status)
        trials.append((float("nan"), status))
    else:
        t_par = cp.Parameter(nonneg=True)
        prob = cp.Problem(cp.Minimize(0), [*cons, trace_scaled <= t_par])
        sol = None
        lo = t_lb
        hi = float("inf")

        def attempt(t: float):
            nonlocal wall, stime
            t_par.value = t / p_ref
            t0 = time.perf_counter()
            try:
                _, s_ = _solve(prob, solver_options, "design_outer_lyapunov")
            except LMIDesignError as exc:
                wall += time.perf_counter() - t0
                trials.append((t, str(exc.value)))
                return None
            wall += time.perf_counter() - t0
            stime += s_
            trials.append((t, str(prob.status)))
            return _sym(S.value), [np.asarray(Y.value) for Y in Ys]

        excess = opt_rtol
        for _ in range(40):
            t = t_lb * (1.0 + excess)
            res = attempt(t)
            if res is not None:
                sol, hi = res, t
                break
            lo = t
            excess *= 2.0
        if sol is None:
            raise LMIDesignError(
                "design_outer_lyapunov: check 'solver_status' failed: no feasibility trial "
                f"solved to 'optimal' (trials: {trials[-3:]})",
                check="solver_status",
                value=trials[-1][1] if trials else "none",
                bound="optimal",
            )
        while hi / lo - 1.0 > opt_rtol:
            t = 0.5 * (lo + hi)
            res = attempt(t)
            if res is None:
                lo = t
            else:
                sol, hi = res, t
        status = cp.OPTIMAL

    Ss, Ys_val = sol
    Ps = _sym(np.linalg.inv(Ss))
    P = Ps / e[:, None] / e[None, :]
    So = Ss * e[:, None] * e[None, :]
    Yo = np.array([Yv * v[:, None] * e[None, :] for Yv in Ys_val])

    cert, vals = certify_outer_lyapunov(
        A, B, Q, R, P, certificate_margin=cmargin, grid_divisions=grid_divisions
    )
    raise_if_certificate_failed("design_outer_lyapunov", cert)
    return OuterLyapunovDesign(
        P=_frozen(P),
        S=_frozen(So),
        Y=_frozen(Yo),
        K_vertices=_frozen(vals["K_vertices"]),
        schedule=MismatchGainSchedule.from_vertices(A, B, P, R),
        trace_P=float(np.trace(P)),
        trace_lower_bound=t_lb,
        lmi_certificate_margin=float(vals["lmi23_vertex_eigs"].max()),
        grid_certificate_margin=vals["lmi23_grid_max"],
        spectral_radius_vertices=_frozen(vals["spectral_radius_vertices"]),
        margin=delta,
        certificate_margin=cmargin,
        method=method,
        trials=tuple(trials),
        solver_status=status,
        solve_time=wall,
        solver_time=stime,
        state_scaling=_frozen(e),
        input_scaling=_frozen(v),
        certificate=cert,
    )


def _riccati_trace_lower_bound(A, B, Qm, R) -> float:
    """``max_i trace(P_dare,i)``: lower bound of trace(P) over P feasible for (23) at all vertices.

    nan if a Riccati equation cannot be solved.
    """
    best = -float("inf")
    for Ai, Bi in zip(A, B, strict=True):
        try:
            Pi = sla.solve_discrete_are(Ai, Bi, Qm, R)
        except (np.linalg.LinAlgError, ValueError):
            return float("nan")
        if not np.all(np.isfinite(Pi)):
            return float("nan")
        best = max(best, float(np.trace(Pi)))
    return best
