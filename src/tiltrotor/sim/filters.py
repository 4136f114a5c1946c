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

__all__ = ["ReferenceFilter"]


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
