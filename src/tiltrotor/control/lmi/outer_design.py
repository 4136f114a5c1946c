"""Outer-loop LMI design (Sec. 4.2-4.4, eqs. 21-26): the common Lyapunov matrix P of the
polytopic model, its certificate, and the mismatch gain K(zeta) of (26)."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

if TYPE_CHECKING:  # cvxpy's types in annotations; cvxpy is imported where an SDP is built
    import cvxpy as cp

from ._common import (
    Certificate,
    Certified,
    LMIDesignError,
    as2d,
    frozen_array,
    positive_scaling,
    psd_margin,
    raise_if_certificate_failed,
    solve_problem,
    symmetric_part,
)


def mismatch_gain(A: np.ndarray, B: np.ndarray, P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Adaptive mismatch gain (26): ``K = -(R + B' P B)^-1 B' P A``, for one model or a stack.

    The online step computes the same formula on CasADi expressions
    (:func:`tiltrotor.control.outer_step.mismatch_gain_expr`); a test pins the two together.

    Parameters
    ----------
    A : (..., n, n) array
    B : (..., n, m) array
    P : (n, n) array
    R : (m, m) array

    Returns
    -------
    K : (..., m, n) array, the control is ``v = K e``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    PB = P @ B
    return -np.linalg.solve(R + np.swapaxes(B, -1, -2) @ PB, np.swapaxes(PB, -1, -2) @ A)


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
class OuterLyapunovDesign(Certified):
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
    A_vertices, B_vertices : (nv, n, n), (nv, n, m) arrays
        The vertex models, for (26) at interior points (:meth:`gain`).
    R : (m, m) array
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
    A_vertices: np.ndarray
    B_vertices: np.ndarray
    R: np.ndarray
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

    def gain(self, iota: np.ndarray) -> np.ndarray:
        """K(iota) of (26) at the convex combination with vertex weights ``iota``."""
        w = np.asarray(iota, dtype=float)
        A = np.tensordot(w, self.A_vertices, axes=1)
        B = np.tensordot(w, self.B_vertices, axes=1)
        return mismatch_gain(A, B, self.P, self.R)


def _decrease_matrix(A, B, P, Q, R, K):
    """Left-hand side of (23): ``A_f' P A_f + K' R K + Q - P`` with ``A_f = A + B K``."""
    Af = A + B @ K
    return symmetric_part(Af.T @ P @ Af + K.T @ R @ K + Q - P)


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
    Q = as2d(Q, "Q")
    R = as2d(R, "R")
    P = symmetric_part(as2d(P, "P"))
    cm = float(certificate_margin)
    cert: Certificate = {}
    pmin = float(np.linalg.eigvalsh(P)[0])
    cert["P_positive"] = (-pmin, -cm, bool(pmin > cm))

    Kv = mismatch_gain(A, B, P, R)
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
    Kg = mismatch_gain(Ag, Bg, P, R)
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
        Pd = symmetric_part(sla.solve_discrete_are(Am, Bm, Q, R))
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
    w, V = np.linalg.eigh(symmetric_part(M))
    return symmetric_part((V * np.sqrt(np.clip(w, 0.0, None))) @ V.T)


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
    :meth:`OuterLyapunovDesign.gain`.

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
    A, B, Q, R, qmin = _checked_vertices(A_list, B_list, Q, R, method)
    n = A.shape[1]
    delta = 1e-2 * qmin if margin is None else float(margin)
    cmargin = 0.5 * delta if certificate_margin is None else float(certificate_margin)
    Qm = Q + delta * np.eye(n)
    e, v, p_ref = _outer_scaling(A, B, Q, R, state_scaling, input_scaling)
    sdp = _outer_sdp(A, B, Qm, R, e, v, p_ref)
    t_lb = float("nan")
    if method == "bisection":
        t_lb = _riccati_trace_lower_bound(A, B, Qm, R)
    if method == "minimize" or not math.isfinite(t_lb):
        run = _minimize_trace(sdp, solver_options)
    else:
        run = _bisect_trace(sdp, t_lb, p_ref, opt_rtol, solver_options)
    P, So, Yo = _original_coordinates(run.solution, e, v)

    cert, vals = certify_outer_lyapunov(
        A, B, Q, R, P, certificate_margin=cmargin, grid_divisions=grid_divisions
    )
    raise_if_certificate_failed("design_outer_lyapunov", cert)
    return OuterLyapunovDesign(
        P=frozen_array(P),
        S=frozen_array(So),
        Y=frozen_array(Yo),
        K_vertices=frozen_array(vals["K_vertices"]),
        A_vertices=frozen_array(np.asarray(A, dtype=float)),
        B_vertices=frozen_array(np.asarray(B, dtype=float)),
        R=frozen_array(np.asarray(R, dtype=float)),
        trace_P=float(np.trace(P)),
        trace_lower_bound=t_lb,
        lmi_certificate_margin=float(vals["lmi23_vertex_eigs"].max()),
        grid_certificate_margin=vals["lmi23_grid_max"],
        spectral_radius_vertices=frozen_array(vals["spectral_radius_vertices"]),
        margin=delta,
        certificate_margin=cmargin,
        method=method,
        trials=tuple(run.trials),
        solver_status=run.status,
        solve_time=run.wall,
        solver_time=run.stime,
        state_scaling=frozen_array(e),
        input_scaling=frozen_array(v),
        certificate=cert,
    )


def _checked_vertices(
    A_list: Sequence[np.ndarray],
    B_list: Sequence[np.ndarray],
    Q: np.ndarray,
    R: np.ndarray,
    method: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The vertices and weights of :func:`design_outer_lyapunov` as arrays, checked.

    Returns
    -------
    A : (nv, n, n) array
    B : (nv, n, m) array
    Q : (n, n) array
        Symmetric part of ``Q``.
    R : (m, m) array
        Symmetric part of ``R``.
    qmin : float
        ``lambda_min(Q)`` (> 0), the scale of the default margin.

    Raises
    ------
    ValueError
        On inconsistent shapes, ``Q`` or ``R`` not positive definite, or an unknown ``method``.
    """
    A = np.asarray(A_list, dtype=float)
    B = np.asarray(B_list, dtype=float)
    if A.ndim != 3 or B.ndim != 3 or A.shape[0] != B.shape[0] or A.shape[0] < 1:
        raise ValueError("A_list and B_list must be equally long sequences of matrices")
    _, n, _ = A.shape
    m = B.shape[2]
    if A.shape[1:] != (n, n) or B.shape[1] != n:
        raise ValueError("inconsistent vertex shapes")
    Q = symmetric_part(as2d(Q, "Q"))
    R = symmetric_part(as2d(R, "R"))
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError("inconsistent shapes of Q, R")
    qmin = float(np.linalg.eigvalsh(Q)[0])
    if qmin <= 0 or np.linalg.eigvalsh(R)[0] <= 0:
        raise ValueError("Q and R must be positive definite")
    if method not in ("bisection", "minimize"):
        raise ValueError("method must be 'bisection' or 'minimize'")
    return A, B, Q, R, qmin


def _outer_scaling(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    state_scaling: np.ndarray | None,
    input_scaling: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The state and input scalings ``e`` (n,) and ``v`` (m,) of the SDP (the given ones, else
    those of :func:`_outer_auto_scaling`) and the reference value of ``trace(P)``."""
    n, m = A.shape[1], B.shape[2]
    e_auto, v_auto, p_ref = _outer_auto_scaling(A, B, Q, R)
    e = e_auto if state_scaling is None else positive_scaling(state_scaling, n, "state_scaling")
    v = v_auto if input_scaling is None else positive_scaling(input_scaling, m, "input_scaling")
    return e, v, p_ref


@dataclass(frozen=True)
class _OuterSDP:
    """The SDP (24)-(25) in scaled coordinates: variables, constraints and the objective.

    Attributes
    ----------
    S : cvxpy Variable (n, n)
        ``S~`` (scaled ``P^-1``).
    Ys : list of nv cvxpy Variables (m, n)
        ``Y~_i``.
    constraints : list
        ``[[Z, I], [I, S]] >= 0`` and (24) at every vertex.
    trace_scaled : cvxpy Expression
        ``trace(P) / p_ref`` through the epigraph variable ``Z``.
    """

    S: cp.Variable
    Ys: list
    constraints: list
    trace_scaled: cp.Expression

    def solution(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """The solved ``(S~, [Y~_i])``, shapes (n, n) and nv times (m, n)."""
        return symmetric_part(self.S.value), [np.asarray(Y.value) for Y in self.Ys]


def _outer_sdp(
    A: np.ndarray,
    B: np.ndarray,
    Qm: np.ndarray,
    R: np.ndarray,
    e: np.ndarray,
    v: np.ndarray,
    p_ref: float,
) -> _OuterSDP:
    """Build the SDP (24)-(25) for ``x = diag(e) x~``, ``u = diag(v) u~``.

    Parameters
    ----------
    A : (nv, n, n) array
    B : (nv, n, m) array
    Qm : (n, n) array
        ``Q + margin * I``.
    R : (m, m) array
    e : (n,) array
    v : (m,) array
    p_ref : float
        Reference value of ``trace(P)`` normalising the objective.
    """
    import cvxpy as cp

    nv, n, _ = A.shape
    m = B.shape[2]
    As = A / e[None, :, None] * e[None, None, :]
    Bs = B / e[None, :, None] * v[None, None, :]
    Qh = _sqrtm_psd(Qm * e[:, None] * e[None, :])
    Rh = _sqrtm_psd(R * v[:, None] * v[None, :])

    S = cp.Variable((n, n), symmetric=True)
    Z = cp.Variable((n, n), symmetric=True)
    Ys = [cp.Variable((m, n)) for _ in range(nv)]
    I_n = np.eye(n)
    cons = [psd_margin(cp.bmat([[Z, I_n], [I_n, S]]), 0.0)]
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
        cons.append(psd_margin(L, 0.0))
    # trace(P) = trace(E^-1 Z~ E^-1), normalised by the reference value: O(1) for the solver.
    trace_scaled = cp.sum(cp.multiply(1.0 / e**2 / p_ref, cp.diag(Z)))
    return _OuterSDP(S=S, Ys=Ys, constraints=cons, trace_scaled=trace_scaled)


@dataclass
class _TraceRun:
    """The outcome of the solves of :func:`design_outer_lyapunov`.

    Attributes
    ----------
    solution : tuple of (n, n) array and list of (m, n) arrays
        The scaled ``(S~, [Y~_i])`` (None until a trial succeeds).
    status : str
        Solver status of the result.
    wall, stime : float
        Wall time of all solves and Clarabel's time of the successful ones, s.
    trials : list of (t, status)
        The feasibility trials (one ``(nan, status)`` for the direct minimisation).
    """

    solution: tuple | None = None
    status: str = ""
    wall: float = 0.0
    stime: float = 0.0
    trials: list = field(default_factory=list)


def _minimize_trace(sdp: _OuterSDP, solver_options: Mapping | None) -> _TraceRun:
    """The direct minimisation of ``trace(P)`` (one solve; raises unless ``optimal``)."""
    import cvxpy as cp

    prob = cp.Problem(cp.Minimize(sdp.trace_scaled), sdp.constraints)
    wall, stime = solve_problem(prob, solver_options, "design_outer_lyapunov")
    run = _TraceRun(solution=sdp.solution(), status=str(prob.status), wall=wall, stime=stime)
    run.trials.append((float("nan"), run.status))
    return run


class _FeasibilityTrials:
    """The feasibility problems ``trace(P) <= t`` of the bisection (one parametrised problem),
    each trial timed and logged in ``run``."""

    def __init__(self, sdp: _OuterSDP, p_ref: float, solver_options: Mapping | None):
        import cvxpy as cp

        self.sdp = sdp
        self.p_ref = p_ref
        self.solver_options = solver_options
        self.t_par = cp.Parameter(nonneg=True)
        self.prob = cp.Problem(cp.Minimize(0), [*sdp.constraints, sdp.trace_scaled <= self.t_par])
        self.run = _TraceRun()

    def attempt(self, t: float) -> tuple[np.ndarray, list[np.ndarray]] | None:
        """Solve with ``trace(P) <= t``; the scaled ``(S~, [Y~_i])``, or None unless ``optimal``."""
        run = self.run
        self.t_par.value = t / self.p_ref
        t0 = time.perf_counter()
        try:
            _, s_ = solve_problem(self.prob, self.solver_options, "design_outer_lyapunov")
        except LMIDesignError as exc:
            run.wall += time.perf_counter() - t0
            run.trials.append((t, str(exc.value)))
            return None
        run.wall += time.perf_counter() - t0
        run.stime += s_
        run.trials.append((t, str(self.prob.status)))
        return self.sdp.solution()


def _first_feasible(
    trials: _FeasibilityTrials, t_lb: float, opt_rtol: float
) -> tuple[tuple, float, float]:
    """Raise ``t`` from ``(1 + opt_rtol) t_lb``, doubling the excess, until a trial succeeds.

    Returns the solution and the bracket ``(lo, hi)`` of the optimal ``trace(P)``.

    Raises
    ------
    LMIDesignError
        If none of 40 trials solves to ``optimal`` (check ``"solver_status"``).
    """
    lo = t_lb
    excess = opt_rtol
    for _ in range(40):
        t = t_lb * (1.0 + excess)
        res = trials.attempt(t)
        if res is not None:
            return res, lo, t
        lo = t
        excess *= 2.0
    log = trials.run.trials
    raise LMIDesignError(
        "design_outer_lyapunov: check 'solver_status' failed: no feasibility trial "
        f"solved to 'optimal' (trials: {log[-3:]})",
        check="solver_status",
        value=log[-1][1] if log else "none",
        bound="optimal",
    )


def _bisect_trace(
    sdp: _OuterSDP,
    t_lb: float,
    p_ref: float,
    opt_rtol: float,
    solver_options: Mapping | None,
) -> _TraceRun:
    """The bisection on ``trace(P)`` (see :func:`design_outer_lyapunov`): bracket the optimum
    above the Riccati lower bound ``t_lb``, then halve the bracket until
    ``hi / lo - 1 <= opt_rtol``; the result is the best feasible trial."""
    import cvxpy as cp

    trials = _FeasibilityTrials(sdp, p_ref, solver_options)
    sol, lo, hi = _first_feasible(trials, t_lb, opt_rtol)
    while hi / lo - 1.0 > opt_rtol:
        t = 0.5 * (lo + hi)
        res = trials.attempt(t)
        if res is None:
            lo = t
        else:
            sol, hi = res, t
    run = trials.run
    run.solution, run.status = sol, cp.OPTIMAL
    return run


def _original_coordinates(
    solution: tuple, e: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P`` (n, n), ``S`` (n, n) and ``Y`` (nv, m, n) in the original coordinates from the
    scaled ``(S~, [Y~_i])``."""
    Ss, Ys_val = solution
    Ps = symmetric_part(np.linalg.inv(Ss))
    P = Ps / e[:, None] / e[None, :]
    So = Ss * e[:, None] * e[None, :]
    Yo = np.array([Yv * v[:, None] * e[None, :] for Yv in Ys_val])
    return P, So, Yo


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
