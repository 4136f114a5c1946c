"""The lifted loop's numerics: frequency sweeps at all frequencies at once (issue 33) and the
augmented state that inserts delays (the buffers of :class:`DelayBuffers`), used by
:class:`~tiltrotor.analysis.margins.LinearCascade`.

:meth:`~tiltrotor.analysis.margins.LinearCascade.disk_margin` needs the lifted open loop's
transfer matrix G(z) = Psi (z I - Phi)^-1 Gam + D at some hundred points of the unit circle. One
complex Schur decomposition Phi = Q T Q^H (T upper triangular) turns every resolvent into a
back substitution whose only frequency-dependent part is the diagonal, so the substitution runs
once for all frequencies: O(N^2 m F) flops in N vectorised steps instead of F dense LU
factorizations of O(N^3) each, with the same backward stability (the Schur form is unitary).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..model import layout

#: Points of the disk margins' frequency grid (:func:`disk_thetas`).
DISK_FREQUENCIES = 600

__all__ = [
    "DISK_FREQUENCIES",
    "disk_thetas",
    "disk_frequencies",
    "frequency_response",
    "sensitivity_peak",
    "sensitivity_curve",
    "zoh",
    "DelayBuffers",
    "apply_delayed_input",
    "shift_measurement_buffers",
    "split_delay",
]


def frequency_response(
    Phi: np.ndarray, Gam: np.ndarray, Psi: np.ndarray, D: np.ndarray, z: np.ndarray
) -> np.ndarray:
    """G(z_f) = Psi (z_f I - Phi)^-1 Gam + D at every point z_f.

    Parameters
    ----------
    Phi, Gam, Psi, D : ndarray
        The discrete state space: (N, N), (N, m), (p, N), (p, m).
    z : ndarray
        The points (F,), none an eigenvalue of Phi.

    Returns
    -------
    ndarray
        (F, p, m), complex.
    """
    T, Q = scipy.linalg.schur(Phi, output="complex")
    Gt = Q.conj().T @ Gam  # (N, m): the inputs in the Schur basis
    Pt = Psi @ Q  # (p, N)
    N, m = Gt.shape
    F = z.size
    # (z I - T) X = Gt row by row from the bottom: X_i = (Gt_i + T_i,>i X_>i) / (z - T_ii)
    X = np.empty((N, m * F), dtype=complex)
    inv = 1.0 / (np.tile(z, m)[None, :] - np.diag(T)[:, None])  # (N, m F): m blocks of F
    for i in range(N - 1, -1, -1):
        rhs = np.repeat(Gt[i], F) + T[i, i + 1 :] @ X[i + 1 :]
        X[i] = rhs * inv[i]
    G = (Pt @ X).reshape(Pt.shape[0], m, F)
    return np.moveaxis(G, 2, 0) + D


def sensitivity_peak(
    Phi: np.ndarray,
    Gam: np.ndarray,
    Psi: np.ndarray,
    D: np.ndarray,
    thetas: np.ndarray,
) -> tuple[float, int]:
    """The peak of :func:`sensitivity_curve` over ``thetas`` and the index of the first theta
    where it occurs."""
    vals = sensitivity_curve(Phi, Gam, Psi, D, thetas)
    i = int(np.argmax(vals))
    return float(vals[i]), i


def sensitivity_curve(
    Phi: np.ndarray,
    Gam: np.ndarray,
    Psi: np.ndarray,
    D: np.ndarray,
    thetas: np.ndarray,
) -> np.ndarray:
    """At each of ``thetas`` [rad per sample] the balanced-disk measure of the loop
    w = G w (positive feedback, S = (I - G)^-1) under a repeated scalar perturbation: the
    structured singular value rho(S - I/2), (F,); its inverse is the disk size alpha there.

    S is evaluated from the closed loop's own realization, S = E + E Psi (z I - Phi_cl)^-1 Gam E
    with E = (I - D)^-1 and Phi_cl = Phi + Gam E Psi (push-through identity), never as the
    inverse of I - G: with several inputs opened, Phi has free integrators (Jordan blocks at
    z = 1) and G is then ~1e20 at the lowest frequencies, where I - G is singular to working
    precision; Phi_cl is the stable loop, whose resolvent is well conditioned on the circle.
    D is strictly block lower triangular in the lift (an input acts from the step after), so
    I - D is invertible.
    """
    E = np.linalg.inv(np.eye(D.shape[0]) - D)
    z = np.exp(1j * np.asarray(thetas, dtype=float))
    S = frequency_response(Phi + Gam @ E @ Psi, Gam @ E, E @ Psi, E, z)
    M = S - 0.5 * np.eye(D.shape[0])
    return np.abs(np.linalg.eigvals(M)).max(axis=1)


def disk_thetas(n_freq: int) -> np.ndarray:
    """The disk margins' frequencies [rad per outer period]: half log-spaced from 1e-4 pi,
    half linear from 1e-3 pi, both up to the outer loop's Nyquist frequency pi."""
    return np.concatenate(
        [
            np.logspace(-4, 0, n_freq // 2) * math.pi,
            np.linspace(1e-3, 1.0, n_freq // 2) * math.pi,
        ]
    )


def disk_frequencies(T_so: float, n_freq: int = DISK_FREQUENCIES) -> np.ndarray:
    """The frequencies [rad/s] of
    :meth:`~tiltrotor.analysis.margins.LinearCascade.disk_margin`'s ``curve``, ascending,
    for an outer period ``T_so`` [s]."""
    return np.sort(disk_thetas(n_freq)) / T_so


# ------------------------------------------------ the augmented state of delays and holds


def zoh(Ac: np.ndarray, Bc: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization over T (T = 0 gives I, 0)."""
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac * T, Bc * T
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class DelayBuffers:
    """Where the delay buffers sit in the loop state of
    :meth:`~tiltrotor.analysis.margins.LinearCascade.periodic_system`, augmented to N: the loop
    state (n), then ``n_xb`` past plant states (``nx`` each: the rigid body's 20, then any
    actuator states) for the sensor delay, ``n_ub_s`` past inputs (4 each) for its fractional
    part and ``n_ub_d`` past values of the delayed input channel."""

    n: int  # the loop state
    meas_delay: float  # sensor delay [s] = m_s T + fr_s
    m_s: int
    fr_s: float
    n_xb: int
    n_ub_s: int
    ch_d: int | None  # the delayed plant input (None: none), by tau_d [s] = m_d T + fr_d
    tau_d: float
    m_d: int
    fr_d: float
    n_ub_d: int
    nx: int = layout.NX  # the plant state's size

    @classmethod
    def of(
        cls, n: int, T: float, meas_delay: float, input_delay, nx: int = layout.NX
    ) -> DelayBuffers:
        """The buffers a sensor delay ``meas_delay`` [s] and an ``input_delay`` (channel,
        seconds) or None need, at the inner period ``T`` [s], for a plant of ``nx`` states."""
        # ---- measurement delay: y_k = x(t_k - tau), tau = m T + frac
        m_s, fr_s = split_delay(meas_delay, T)
        n_xb = (m_s + (1 if fr_s > 0 else 0)) if meas_delay > 0 else 0  # buffered past x
        n_ub_s = n_xb if fr_s > 0 else 0  # buffered past u (all 4) for the fractional part
        # ---- input delay on one channel: u_i(t - tau)
        ch_d, tau_d = input_delay if input_delay is not None else (None, 0.0)
        m_d, fr_d = split_delay(tau_d, T)
        n_ub_d = (m_d + (1 if fr_d > 0 else 0)) if ch_d is not None and tau_d > 0 else 0
        return cls(n, meas_delay, m_s, fr_s, n_xb, n_ub_s, ch_d, tau_d, m_d, fr_d, n_ub_d, nx)

    @property
    def input_delayed(self) -> bool:
        """Whether a plant input is delayed."""
        return self.ch_d is not None and self.tau_d > 0

    @property
    def N(self) -> int:
        """Size of the augmented state."""
        return self.oud + self.n_ub_d

    @property
    def ox(self) -> int:
        """Offset of the past plant states."""
        return self.n

    @property
    def ous(self) -> int:
        """Offset of the past inputs (sensor delay)."""
        return self.n + self.nx * self.n_xb

    @property
    def oud(self) -> int:
        """Offset of the delayed channel's past values."""
        return self.ous + layout.NU * self.n_ub_s


def apply_delayed_input(A, U, Upl, Bd, buf: DelayBuffers, b_cols) -> None:
    """Add to the plant rows of ``A`` (N, N) the applied inputs ``Upl`` (4, N) with the delayed
    channel taken from its buffer (u_i(k - m) for the last T - fr_d of the step, u_i(k - m - 1)
    for the first fr_d: ``b_cols`` = (b_old, b_new)), and shift that buffer (slot 0 <- u_i(k)
    of ``U``)."""
    N, ch_d, m_d, fr_d, oud = buf.N, buf.ch_d, buf.m_d, buf.fr_d, buf.oud
    Upl_d = Upl.copy()
    Upl_d[ch_d] = 0.0
    nx = buf.nx
    A[:nx] += Bd @ Upl_d
    # u_i(k - m) held for the last T - fr, u_i(k - m - 1) for the first fr
    src_new = U[ch_d] if m_d == 0 else unit_vector(N, oud + m_d - 1)
    src_old = unit_vector(N, oud + m_d) if fr_d > 0 else np.zeros(N)
    if fr_d == 0:
        A[:nx] += np.outer(Bd[:, ch_d], src_new)
    else:
        b_old, b_new = b_cols
        A[:nx] += np.outer(b_new, src_new) + np.outer(b_old, src_old)
    # shift the channel's buffer: slot 0 <- u_i(k)
    if buf.n_ub_d:
        A[oud] = U[ch_d]
        for i in range(1, buf.n_ub_d):
            A[oud + i, oud + i - 1] = 1.0


def shift_measurement_buffers(A, B, Upl, buf: DelayBuffers, breaks) -> None:
    """Shift the sensor delay's buffers in ``A`` (N, N) and ``B`` (N, len(breaks)): x_k and
    the applied u_k (``Upl`` (4, N), plus the opened inputs w) enter slot 0."""
    ox, ous, nx, nu = buf.ox, buf.ous, buf.nx, layout.NU
    if buf.n_xb:
        A[ox : ox + nx, 0:nx] = np.eye(nx)
        for i in range(1, buf.n_xb):
            A[ox + nx * i : ox + nx * (i + 1), ox + nx * (i - 1) : ox + nx * i] = np.eye(nx)
    if buf.n_ub_s:
        A[ous : ous + nu] = Upl
        for j, ch in enumerate(breaks):
            B[ous + ch, j] = 1.0
        for i in range(1, buf.n_ub_s):
            A[ous + nu * i : ous + nu * (i + 1), ous + nu * (i - 1) : ous + nu * i] = np.eye(nu)


def unit_vector(n: int, i: int) -> np.ndarray:
    e = np.zeros(n)
    e[i] = 1.0
    return e


def split_delay(tau: float, T: float) -> tuple[int, float]:
    """tau = m T + frac with 0 <= frac < T (frac rounded to 0 within 1e-12 T)."""
    m = int(math.floor(tau / T + 1e-12))
    fr = tau - m * T
    if fr < 1e-12 * T:
        fr = 0.0
    return m, fr
