"""Reference filter: turns the outer loop's piecewise-constant attitude commands into references
with the four derivatives the inner loop's feed-forward needs.

Per channel a critically damped 5th-order low-pass omega^5 / (s + omega)^5 in controllable
canonical form: its state is exactly [r, r', r'', r''', r''''], so the derivatives are consistent
by construction. It is advanced exactly over one inner step (matrix exponential, input held).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

__all__ = ["ReferenceFilter", "SmoothStepShaper"]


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
    :func:`tiltrotor.sim.references.smooth_step`) of ``duration`` seconds, optionally spread over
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
        from .references import smooth_step

        self._smooth_step = smooth_step
        self.duration, self.Ts, self.box, self.n = float(duration), float(Ts), int(box), n
        self.reset(np.zeros(n))

    def reset(self, value) -> None:
        """Settle at ``value`` (n,) with zero derivatives."""
        self._base = np.array(value, dtype=float).reshape(self.n)
        self.target = self._base.copy()
        self._active: list[tuple[float, np.ndarray]] = []
        self._t = 0.0
        self.state = np.zeros((self.n, 5))
        self.state[:, 0] = self._base

    def step(self, u) -> np.ndarray:
        """Advance one Ts towards the command u (n,); returns the new (n, 5) state."""
        u = np.asarray(u, dtype=float)
        if np.any(u != self.target):
            d = (u - self.target) / self.box
            self._active += [(self._t + i * self.Ts, d) for i in range(self.box)]
            self.target = u.copy()
        self._t += self.Ts
        st = np.zeros((self.n, 5))
        keep = []
        for t0, d in self._active:
            if self._t >= t0 + self.duration:
                self._base = self._base + d  # finished: fold into the base value
            else:
                st += np.outer(d, self._smooth_step(self._t, t0, self.duration, 5))
                keep.append((t0, d))
        self._active = keep
        st[:, 0] += self._base
        self.state = st
        return st.copy()
