"""System norms of discrete-time models, computed without an SDP solver (they certify the
LMI designs): H2 by a Lyapunov equation, H-infinity by Hamiltonian bisection."""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from ._common import (
    as2d,
    gramian_scaling,
    positive_scaling,
    symmetric_part,
)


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
    A = as2d(A, "A")
    B = as2d(B, "B")
    C = as2d(C, "C")
    n = A.shape[0]
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return float("inf")
    d = (
        gramian_scaling(A, B)
        if state_scaling is None
        else positive_scaling(state_scaling, n, "state_scaling")
    )
    As = A / d[:, None] * d[None, :]
    Bs = B / d[:, None]
    Cs = C * d[None, :]
    W = sla.solve_discrete_lyapunov(As, Bs @ Bs.T)
    val = float(np.trace(Cs @ symmetric_part(W) @ Cs.T))
    if D is not None:
        D = as2d(D, "D")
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


def sv_crossings_discrete(A, B, C, D, g: float) -> np.ndarray:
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
    A = as2d(A, "A")
    B = as2d(B, "B")
    C = as2d(C, "C")
    n, m = B.shape
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else as2d(D, "D")
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return float("inf"), float("nan")
    d = (
        gramian_scaling(A, B)
        if state_scaling is None
        else positive_scaling(state_scaling, n, "state_scaling")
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
        from scipy.optimize import minimize_scalar  # here: the designs' import only

        res = minimize_scalar(
            lambda t: -sig(t),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12 * max(hi, 1e-6)},
        )
        if -res.fun > g_lb:
            g_lb, th_pk = float(-res.fun), float(res.x)
    return g_lb, th_pk
