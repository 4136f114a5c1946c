"""Attitude-reference shaping: turns the outer loop's piecewise-constant attitude commands into
references with the four derivatives the inner loop's feed-forward needs.

:class:`SmoothStepShaper` (the default) starts a C4 smooth step (:func:`smooth_step`, the
degree-9 transition whose first four derivatives vanish at both ends) at every command change;
:class:`ReferenceFilter` is the critically damped 5th-order low-pass omega^5 / (s + omega)^5 in
controllable canonical form (its state is exactly the value and four derivatives, advanced
exactly over one inner step).
"""

from __future__ import annotations

import fractions
import math

import numpy as np
import scipy.linalg

__all__ = [
    "ReferenceFilter",
    "SmoothStepShaper",
    "step_polynomial",
    "jet_table",
    "peak_derivatives",
    "jets_at",
    "smooth_step_jets",
    "smooth_step",
    "SMOOTH_STEP",
    "SHAPER_POLYNOMIAL",
    "SMOOTH_STEP_PEAKS",
]


def step_polynomial(r: int) -> np.polynomial.Polynomial:
    """The smooth step 0 -> 1 on tau in [0, 1] whose derivatives 1..r vanish at both ends
    (degree 2 r + 1): tau^(r+1) sum_k C(r+k, k) (1 - tau)^k (integer coefficients, exact)."""
    P = np.polynomial.Polynomial
    one_minus = P([1.0, -1.0])
    return P.basis(r + 1) * sum(math.comb(r + k, k) * one_minus**k for k in range(r + 1))


def jet_table(poly: np.polynomial.Polynomial, n: int = 5) -> np.ndarray:
    """Row k (k = 0..n-1): the coefficients of d^k poly / d tau^k on the powers tau^0..tau^deg,
    shape (n, deg + 1)."""
    table = np.zeros((n, poly.degree() + 1))
    for k in range(n):
        c = poly.deriv(k).coef
        table[k, : c.size] = c
    return table


def peak_derivatives(poly: np.polynomial.Polynomial, n: int = 5) -> np.ndarray:
    """max |d^k poly / d tau^k| over tau in [0, 1], k = 0..n-1, shape (n,).

    Each maximum lies at an end or at a root of the next derivative: the candidates are the
    ends and the real parts of those roots (clipped to [0, 1]: a candidate that is no critical
    point only adds a value below the maximum), each evaluated exactly in rational arithmetic
    from the (integer) coefficients.
    """
    peaks = np.zeros(n)
    for k in range(n):
        d = poly.deriv(k)
        coef = [fractions.Fraction(c) for c in d.coef]
        candidates = np.concatenate([[0.0, 1.0], np.clip(d.deriv().roots().real, 0.0, 1.0)])
        peaks[k] = max(
            abs(float(sum(c * fractions.Fraction(x) ** j for j, c in enumerate(coef))))
            for x in candidates
        )
    return peaks


#: The C4 smooth step s(tau) = tau^5 (126 - 420 tau + 540 tau^2 - 315 tau^3 + 70 tau^4).
SMOOTH_STEP = step_polynomial(4)
#: Its jet table (:func:`jet_table`, (5, 10)): what every evaluation of it (and the C shaper)
#: multiplies.
SHAPER_POLYNOMIAL = jet_table(SMOOTH_STEP)
#: max |d^k s / d tau^k| on [0, 1], k = 0..4: 1, 2.4609375, 9.372, 78.75, 622.53 (a step of
#: duration T peaks at SMOOTH_STEP_PEAKS[k] / T^k in its k-th time derivative).
SMOOTH_STEP_PEAKS = peak_derivatives(SMOOTH_STEP)


def jets_at(tau: np.ndarray, table: np.ndarray = SHAPER_POLYNOMIAL, per_time: bool = False):
    """The smooth step of ``table`` (:func:`jet_table`) and its tau-derivatives at tau (m,)
    (inside the transition), shape (m, table rows): the one evaluation of every smooth step.

    ``per_time`` sums elementwise, giving the same bits for one time as for many; the default
    is BLAS's matrix product, whose rounding depends on the batch, and which the square
    reference and the shaper keep: the paper flight's bits are those (the elementwise sum
    moves its states by 1e-11).
    """
    powers = tau[:, None] ** np.arange(table.shape[1])
    if per_time:
        return (powers[:, None, :] * table).sum(axis=-1)
    return powers @ table.T


def smooth_step_jets(
    t, t0: float, duration: float, table: np.ndarray = SHAPER_POLYNOMIAL, per_time: bool = False
) -> np.ndarray:
    """The transition 0 -> 1 starting at t0 over ``duration`` seconds and its time derivatives
    at the times t (m,) (before and after the transition too), shape (m, table rows):
    [s, ds/dt, d2s/dt2, ...] (:func:`jets_at` with ``per_time``)."""
    t = np.asarray(t, dtype=float).ravel()
    with np.errstate(invalid="ignore"):
        tau = (t - t0) / duration
    inside = (tau > 0) & (tau < 1)
    out = np.zeros((t.size, table.shape[0]))
    out[tau >= 1, 0] = 1.0
    if inside.any():
        out[inside] = jets_at(tau[inside], table, per_time) / duration ** np.arange(table.shape[0])
    return out


def smooth_step(t: float, t0: float, duration: float, n_deriv: int = 5) -> np.ndarray:
    """:func:`smooth_step_jets` at one time t [s]: [s, ds/dt, d2s/dt2, ...], shape (n_deriv,)."""
    return smooth_step_jets(np.array([float(t)]), t0, duration)[0, :n_deriv]


class ReferenceFilter:
    """Parameters: omega [rad/s], Ts [s], n channels; ``step(u)`` -> (n, 5) after one Ts."""

    def __init__(self, omega: float, Ts: float, n: int = 2):
        if not (omega > 0 and Ts > 0):
            raise ValueError("omega and Ts must be positive")
        coeff = [math.comb(5, k) * omega ** (5 - k) for k in range(5)]  # (s+w)^5 = sum c_k s^k
        A = np.diag(np.ones(4), 1)
        A[4, :] = -np.array(coeff)
        B = np.zeros((5, 1))
        B[4, 0] = omega**5
        M = np.zeros((6, 6))
        M[:5, :5] = A * Ts
        M[:5, 5:] = B * Ts
        E = scipy.linalg.expm(M)
        self.Ad, self.Bd = E[:5, :5], E[:5, 5]
        self.omega, self.Ts = omega, Ts
        self.state = np.zeros((n, 5))

    def reset(self, value) -> None:
        """Settle at ``value`` (n,) with zero derivatives."""
        self.state[:] = 0.0
        self.state[:, 0] = value

    def step(self, u) -> np.ndarray:
        """Advance one Ts with the command u (n,) held; returns the new (n, 5) state."""
        self.state = self.state @ self.Ad.T + np.outer(u, self.Bd)
        return self.state.copy()


class SmoothStepShaper:
    """FIR reference shaper: every change of the command starts a C4 smooth step (degree 9,
    :func:`smooth_step`) of ``duration`` seconds, optionally spread over
    ``box`` consecutive inner steps; the reference is the superposition of them all.

    The state [r, r', r'', r''', r''''] is exact and every component is continuous, so the inner
    loop's feed-forward (hence the servo torque) never jumps, and a change lands a known time
    later (centre at (duration + (box - 1) Ts) / 2): with duration = 2 T_so that is one outer
    step, which the outer loop can predict (``outer.delay_steps``). Unlike the 5th-order filter
    it has no tail. ``box`` = T_so / T_si puts zeros of its spectrum at multiples of the outer
    rate (no ripple from the command staircase) at the price of faster single transitions.
    Same interface as :class:`ReferenceFilter`.
    """

    def __init__(self, duration: float, Ts: float, n: int = 2, box: int = 1):
        if not (duration > 0 and Ts > 0 and box >= 1):
            raise ValueError("duration and Ts must be positive, box >= 1")
        self.duration, self.Ts, self.box, self.n = float(duration), float(Ts), int(box), n
        self.reset(np.zeros(n))

    def reset(self, value) -> None:
        """Settle at ``value`` (n,) with zero derivatives."""
        self._base = np.array(value, dtype=float).reshape(self.n)
        self.target = self._base.copy()
        # the steps under way: start times (k,) and sizes (k, n), oldest first
        self._t0 = np.zeros(0)
        self._d = np.zeros((0, self.n))
        self._t = 0.0
        self._scale = self.duration ** np.arange(5)
        self.state = np.zeros((self.n, 5))
        self.state[:, 0] = self._base

    def step(self, u) -> np.ndarray:
        """Advance one Ts towards the command u (n,); returns the new (n, 5) state."""
        u = np.asarray(u, dtype=float)
        if np.any(u != self.target):
            d = (u - self.target) / self.box
            self._t0 = np.concatenate([self._t0, self._t + np.arange(self.box) * self.Ts])
            self._d = np.vstack([self._d, np.tile(d, (self.box, 1))])
            self.target = u.copy()
        self._t += self.Ts
        done = self._t >= self._t0 + self.duration
        if done.any():
            for d in self._d[done]:  # finished: fold into the base value, oldest first
                self._base = self._base + d
            self._t0, self._d = self._t0[~done], self._d[~done]
        st = np.zeros((self.n, 5))
        tau = (self._t - self._t0) / self.duration
        running = tau > 0  # the later steps of a box have not started yet
        if running.any():
            S = jets_at(tau[running]) / self._scale  # every running smooth step at once
            st = self._d[running].T @ S
        st[:, 0] += self._base
        self.state = st
        return st.copy()
