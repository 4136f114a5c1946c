"""Probabilistic reachable sets (PRS) of the tube's error system, for the chance-constrained
(stochastic) tube MPC of ``[outer] guarantee = "stochastic"`` (issue 34).

Hewing, Wabersich & Zeilinger, "Recursively feasible stochastic model predictive control using
indirect feedback", Automatica 119 (2020) 109095: with the nominal state z propagated without
the measured error (z+ = A z + B v) and the applied input u = K (x - z) + v, the error e = x - z
obeys e+ = (A + B K) e + w from e_0 = 0, whatever the plan. A set R with P(e_k in R) >= p at
every k (a PRS at level p) tightens each constraint row h' x <= b to h' z <= b - h_R(h), and
then h' x <= b holds with probability at least p at every step; the constraints on z do not
depend on the measurement, so the QP that was feasible stays feasible (the shifted plan).

Here the error's second moment Sigma_k = E[e_k e_k'] obeys Sigma_{k+1} = A_K Sigma_k A_K' + M_w
(M_w = E[w w'], the residual's second moment, independent of e_k), so Sigma_k <= Sigma for
every k once Sigma >= A_K,i Sigma A_K,i' + M_w at every vertex closed loop A_K,i of the
polytopic model (:func:`stationary_second_moment`; for a convex combination of the vertex
maps by convexity of A -> A Sigma A'). A row h then holds with probability at least p when
tightened by c sqrt(h' Sigma h), with the quantile c of :func:`quantile_factor`:

``"chebyshev"``
    1 / sqrt(1 - p): P(|h'e| > c sigma) <= 1 / c^2 for every distribution with that second
    moment (distribution-free, two-sided).
``"gaussian"``
    the normal quantile at (1 + p) / 2: two-sided, e Gaussian.
``"chi2"``
    sqrt of the chi-square quantile at p with n degrees of freedom: the ellipsoid
    {e' Sigma^-1 e <= c^2} holds all rows at once (the PRS of ampyc's ``compute_prs``).

:func:`monte_carlo_levels` checks a PRS on the linear error model itself (the empirical level of
each row with its Clopper-Pearson interval), the design's certificate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .._stats import clopper_pearson

__all__ = [
    "QUANTILE_FORMS",
    "PRSResult",
    "quantile_factor",
    "error_second_moments",
    "stationary_second_moment",
    "row_tightening",
    "monte_carlo_levels",
    "design_prs",
]

QUANTILE_FORMS = ("chebyshev", "gaussian", "chi2")

#: Monte Carlo check of a PRS: samples, steps from e_0 = 0 (0.92^100 = 2e-4 of the initial
#: transient left at the shipped design's spectral radius) and the seed.
MC_SAMPLES = 20000
MC_STEPS = 100
MC_SEED = 34
#: Degrees of freedom of the Student-t residual a Chebyshev PRS is checked with (a heavy tail,
#: excess kurtosis 6, with the configured second moment): a distribution-free PRS must hold for it.
MC_T_DOF = 5


def quantile_factor(level: float, form: str, n: int) -> float:
    """The factor c of the tightening c sqrt(h' Sigma h) at probability ``level`` (see the
    module docstring); ``n`` is the state dimension (for ``"chi2"``)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: expected a probability in (0, 1), got {level}")
    if form == "chebyshev":
        return float(1.0 / np.sqrt(1.0 - level))
    from scipy import stats  # here: two seconds of imports, for the stochastic tube only

    if form == "gaussian":
        return float(stats.norm.ppf(0.5 * (1.0 + level)))
    if form == "chi2":
        return float(np.sqrt(stats.chi2.ppf(level, n)))
    raise ValueError(f"form: expected one of {QUANTILE_FORMS}, got {form!r}")


def error_second_moments(A_K: np.ndarray, M_w: np.ndarray, steps: int) -> np.ndarray:
    """Sigma_0 = 0, Sigma_{i+1} = A_K Sigma_i A_K' + M_w (steps + 1, n, n): the second moment of
    the error i steps after e_0 = 0 under the one map ``A_K``."""
    n = A_K.shape[0]
    out = np.zeros((steps + 1, n, n))
    for i in range(steps):
        out[i + 1] = A_K @ out[i] @ A_K.T + M_w
    return out


def stationary_second_moment(closed, M_w: np.ndarray) -> tuple[np.ndarray, float]:
    """A Sigma with Sigma >= A_i Sigma A_i' + M_w for every map A_i of ``closed`` (n_maps, n, n),
    and its certificate margin min_i lambda_min(Sigma - A_i Sigma A_i' - M_w) relative to
    ||M_w|| (>= 0: certified).

    Sigma = S_0 + t Y, with S_0 and Y the discrete Lyapunov solutions of the mean map A for
    M_w and for the identity: Sigma - A_i Sigma A_i' - M_w = D_i + t (I + A Y A' - A_i Y A_i')
    with D_i = A S_0 A' - A_i S_0 A_i' (zero for one map), so the least t that makes every one
    positive semidefinite is closed form (a semidefinite program on these badly scaled second
    moments ends "optimal_inaccurate"). Near the least-trace solution when the maps differ
    little (the shipped polytope: 1e-7).

    Raises
    ------
    ValueError
        If the mean map is not Schur stable, or the maps differ too much for this bound.
    """
    maps = np.asarray(closed, dtype=float)
    M = 0.5 * (np.asarray(M_w, dtype=float) + np.asarray(M_w, dtype=float).T)
    n = M.shape[0]
    A = maps.mean(axis=0)
    if np.abs(np.linalg.eigvals(A)).max() >= 1.0:
        raise ValueError("the mean closed loop is not Schur stable: no stationary second moment")
    S0 = sla.solve_discrete_lyapunov(A, M)
    Y = sla.solve_discrete_lyapunov(A, np.eye(n))
    t = 0.0
    for a in maps:
        gap = np.linalg.eigvalsh(A @ S0 @ A.T - a @ S0 @ a.T).min()
        gain = np.linalg.eigvalsh(np.eye(n) + A @ Y @ A.T - a @ Y @ a.T).min()
        if gap < 0.0:
            if gain <= 0.0:
                raise ValueError("the vertex closed loops differ too much for this bound")
            t = max(t, -gap / gain)
    # 1 % above the least t, and a relative 1e-12 of ||M_w||: rounding keeps the certificate
    sigma = S0 + (1.01 * t + 1e-12 * float(np.abs(M).max())) * Y
    sigma = 0.5 * (sigma + sigma.T)
    scale = max(float(np.abs(M).max()), 1e-300)
    margin = min(float(np.linalg.eigvalsh(sigma - a @ sigma @ a.T - M).min()) for a in maps)
    return sigma, margin / scale


def row_tightening(rows: np.ndarray, sigma: np.ndarray, factor: float) -> np.ndarray:
    """c sqrt(h' Sigma h) for each row h of ``rows`` (q, n): the support of the PRS."""
    rows = np.atleast_2d(rows)
    return factor * np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", rows, sigma, rows), 0.0))


def _residual_samples(rng, M_w: np.ndarray, size: int, form: str) -> np.ndarray:
    """``size`` draws of w (size, n) with second moment M_w: Gaussian, or for a
    distribution-free PRS a multivariate Student-t with :data:`MC_T_DOF` degrees of freedom."""
    n = M_w.shape[0]
    vals, vecs = np.linalg.eigh(0.5 * (M_w + M_w.T))
    L = vecs * np.sqrt(np.maximum(vals, 0.0))
    z = rng.standard_normal((size, n))
    if form == "chebyshev":
        nu = MC_T_DOF
        z *= np.sqrt((nu - 2.0) / rng.chisquare(nu, size))[:, None]
    return z @ L.T


def monte_carlo_levels(
    closed,
    K_vertices,
    M_w: np.ndarray,
    rows_E: np.ndarray,
    tight_E: np.ndarray,
    tight_V: np.ndarray,
    form: str,
    samples: int = MC_SAMPLES,
    steps: int = MC_STEPS,
    seed: int = MC_SEED,
) -> tuple[np.ndarray, np.ndarray]:
    """The empirical level of each chance constraint of a PRS on the linear error model.

    ``samples`` errors from e_0 = 0 through ``steps`` steps of e+ = A_K,i e + w, the vertex i
    drawn anew each step, w with second moment ``M_w`` (:func:`_residual_samples`); at the last
    step (the largest second moment) the fraction with |h' e| <= c for each E row h of
    ``rows_E`` (q, n) at its ``tight_E`` (q,), and with |(K_i e)_j| <= ``tight_V[i, j]`` for
    the inputs. Returns (levels (q + m,), Clopper-Pearson intervals (q + m, 2))."""
    maps = np.asarray(closed, dtype=float)
    Ks = np.asarray(K_vertices, dtype=float)
    rng = np.random.default_rng(seed)
    n = maps.shape[1]
    e = np.zeros((samples, n))
    vertex = np.zeros(samples, dtype=int)
    for _ in range(steps):
        vertex = rng.integers(0, maps.shape[0], samples)
        e = np.einsum("sij,sj->si", maps[vertex], e) + _residual_samples(rng, M_w, samples, form)
    inside_E = np.abs(e @ np.atleast_2d(rows_E).T) <= np.asarray(tight_E)[None, :]
    u = np.einsum("sij,sj->si", Ks[vertex], e)
    inside_V = np.abs(u) <= np.asarray(tight_V)[vertex]
    inside = np.hstack([inside_E, inside_V])
    k = inside.sum(axis=0)
    levels = k / samples
    ci = np.array([clopper_pearson(kk, samples) for kk in k])
    return levels, ci


@dataclass(frozen=True, eq=False)
class PRSResult:
    """The PRS of a stochastic tube design, with its certificates.

    Attributes
    ----------
    level : float
        The probability p of each chance constraint.
    form : str
        The quantile form (:data:`QUANTILE_FORMS`).
    factor : float
        Its factor c (:func:`quantile_factor`).
    sigma : ndarray (n, n)
        The stationary second-moment bound of the error (:func:`stationary_second_moment`).
    lyapunov_margin : float
        Its certificate margin (>= 0: Sigma bounds every step's second moment).
    tight_E : ndarray (nE,)
        Tightening of each E half-width [m, m, rad, rad].
    tight_V : ndarray (n_vertices, m)
        Tightening of each V half-width at each vertex gain [N] (online: at K(zeta)).
    mc_levels, mc_intervals : ndarray (nE + m,), (nE + m, 2)
        The Monte Carlo levels of the E and V chance constraints and their Clopper-Pearson
        intervals (:func:`monte_carlo_levels`).
    mc_samples : int
    certified : bool
        The Lyapunov certificate holds and no Monte Carlo level is significantly below p (the
        upper end of every interval reaches p).
    """

    level: float
    form: str
    factor: float
    sigma: np.ndarray
    lyapunov_margin: float
    tight_E: np.ndarray
    tight_V: np.ndarray
    mc_levels: np.ndarray
    mc_intervals: np.ndarray
    mc_samples: int
    certified: bool

    def summary(self) -> dict:
        return {
            "level": self.level,
            "form": self.form,
            "factor": self.factor,
            "lyapunov_margin": self.lyapunov_margin,
            "tight_E": self.tight_E.tolist(),
            "tight_V_max": self.tight_V.max(axis=0).tolist(),
            "mc_levels": self.mc_levels.tolist(),
            "mc_intervals": self.mc_intervals.tolist(),
            "mc_samples": self.mc_samples,
            "certified": self.certified,
        }


def design_prs(closed, K_vertices, M_w, n_E: int, level: float, form: str) -> PRSResult:
    """The PRS of the error system of the vertex closed loops ``closed`` (n_maps, n, n) with the
    vertex gains ``K_vertices`` (n_maps, m, n) and the residual's second moment ``M_w`` (n, n):
    the tightening of the first ``n_E`` states (E) and of the inputs (V), with its Lyapunov and
    Monte Carlo certificates."""
    maps = np.asarray(closed, dtype=float)
    n = maps.shape[1]
    M = np.asarray(M_w, dtype=float)
    sigma, margin = stationary_second_moment(maps, M)
    c = quantile_factor(level, form, n)
    rows_E = np.eye(n)[:n_E]
    tight_E = row_tightening(rows_E, sigma, c)
    tight_V = np.array([row_tightening(K, sigma, c) for K in np.asarray(K_vertices)])
    levels, ci = monte_carlo_levels(maps, K_vertices, M, rows_E, tight_E, tight_V, form)
    certified = bool(margin >= 0.0 and np.all(ci[:, 1] >= level))
    return PRSResult(
        level=float(level),
        form=form,
        factor=c,
        sigma=sigma,
        lyapunov_margin=float(margin),
        tight_E=tight_E,
        tight_V=tight_V,
        mc_levels=levels,
        mc_intervals=ci,
        mc_samples=MC_SAMPLES,
        certified=certified,
    )
