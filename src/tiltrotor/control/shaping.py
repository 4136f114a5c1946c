"""Attitude-reference shaping: turns the outer loop's piecewise-constant attitude commands into
references with the four derivatives the inner loop's feed-forward needs.

:class:`SmoothStepShaper` (the default) starts a C4 smooth step (:func:`smooth_step`, the
degree-9 transition whose first four derivatives vanish at both ends) at every command change;
:class:`ReferenceFilter` is the critically damped 5th-order low-pass omega^5 / (s + omega)^5 in
controllable canonical form (its state is exactly the value and four derivatives, advanced
exactly over one inner step).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

__all__ = [
    "ReferenceFilter",
    "SmoothStepShaper",
    "smooth_step",
    "SMOOTH_STEP",
    "SHAPER_POLYNOMIAL",
    "POWERS",
]

# s(tau) = tau^5 (126 - 420 tau + 540 tau^2 - 315 tau^3 + 70 tau^4), tau in [0, 1]
SMOOTH_STEP = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
#: Row k: coefficients of d^k s / d tau^k on the powers tau^0..tau^9 (one small product per call).
SHAPER_POLYNOMIAL = np.zeros((5, 10))
for _k in range(5):
    _c = SMOOTH_STEP.deriv(_k).coef
    SHAPER_POLYNOMIAL[_k, : _c.size] = _c
del _k, _c
#: The powers of tau the rows of :data:`SHAPER_POLYNOMIAL` multiply.
POWERS = np.arange(10)


def smooth_step(t: float, t0: float, duration: float, n_deriv: int = 5) -> np.ndarray:
    """Transition 0 -> 1 starting at t0 over ``duration`` seconds and its derivatives.

    Returns
    -------
    ndarray, shape (n_deriv,)
        [s, ds/dt, d2s/dt2, ...] at time t.
    """
    out = np.zeros(n_deriv)
    tau = (t - t0) / duration
    if tau <= 0:
        return out
    if tau >= 1:
        out[0] = 1.0
        return out
    vals = SHAPER_POLYNOMIAL[:n_deriv] @ (tau**POWERS)
    return vals / duration ** np.arange(n_deriv)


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
    :func:`tiltrotor.scenario.references.smooth_step`) of ``duration`` seconds, optionally spread over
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
            # every running smooth step and its derivatives at once (smooth_step, vectorised)
            S = (tau[running, None] ** POWERS) @ SHAPER_POLYNOMIAL.T / self._scale
            st = self._d[running].T @ S
        st[:, 0] += self._base
        self.state = st
        return st.copy()
