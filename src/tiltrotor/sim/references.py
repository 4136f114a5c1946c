"""Smooth references with the derivatives the loops need.

``smooth_step`` is the degree-9 polynomial transition whose first four derivatives vanish at both
ends, so a step reference has continuous derivatives up to the 4th (the inner loop's feed-forward).
"""

from __future__ import annotations

import numpy as np

__all__ = ["smooth_step", "StepReference"]

# s(tau) = tau^5 (126 - 420 tau + 540 tau^2 - 315 tau^3 + 70 tau^4), tau in [0, 1]
_S = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
# Row k: coefficients of d^k s / d tau^k on the powers tau^0..tau^9 (one small product per call).
_C = np.zeros((5, 10))
for _k in range(5):
    _c = _S.deriv(_k).coef
    _C[_k, : _c.size] = _c
_POW = np.arange(10)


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
    vals = _C[:n_deriv] @ (tau**_POW)
    return vals / duration ** np.arange(n_deriv)


class StepReference:
    """Sum of smooth steps per channel: ``steps = [(channel, t0, duration, amplitude), ...]``.

    ``__call__(t)`` returns an array (n_channels, 5) of values and four derivatives around ``base``.
    """

    def __init__(self, base, steps):
        self.base = np.asarray(base, dtype=float)
        self.steps = list(steps)

    def __call__(self, t: float) -> np.ndarray:
        out = np.zeros((self.base.size, 5))
        out[:, 0] = self.base
        for ch, t0, dur, amp in self.steps:
            out[ch] += amp * smooth_step(t, t0, dur)
        return out
