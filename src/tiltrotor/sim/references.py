"""Smooth references with the derivatives the loops need.

``smooth_step`` is the degree-9 polynomial transition whose first four derivatives vanish at both
ends, so a step reference has continuous derivatives up to the 4th (the inner loop's feed-forward).

Flight references (built from a scenario's ``[trajectory]`` by :func:`make_reference`) give
``planar(t)`` -> (2, 3): [x, dx, d2x], [y, dy, d2y] (inertial, for the outer loop) and
``inner(t)`` -> (2, 5): z and psi with four derivatives (for the inner loop).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["smooth_step", "StepReference", "SquareReference", "HoverReference", "make_reference"]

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


class SquareReference:
    """The paper's square: corners (0,0), (s,0), (s,s), (0,s), rest to rest on each leg with a C4
    smooth step, a climb on the first leg and a head-on 90 deg yaw turn at each corner."""

    def __init__(self, cfg):
        self.cfg = cfg
        s = cfg.side
        self.corners = np.array([[0, 0], [s, 0], [s, s], [0, s], [0, 0]], dtype=float)
        self.t_legs = []
        t = cfg.hover_time
        for k in range(4):
            self.t_legs.append(t)
            t += cfg.leg_time
            if k < 3:
                t += cfg.turn_time
        self.t_end = t

    def planar(self, t: float) -> np.ndarray:
        out = np.zeros((2, 3))
        out[:, 0] = self.corners[0]
        for k, t0 in enumerate(self.t_legs):
            if t <= t0:
                break  # later legs have not started
            delta = self.corners[k + 1] - self.corners[k]
            if t >= t0 + self.cfg.leg_time:
                out[:, 0] += delta  # completed leg
                continue
            out += np.outer(delta, smooth_step(t, t0, self.cfg.leg_time, 3))
        return out

    def inner(self, t: float) -> np.ndarray:
        c = self.cfg
        out = np.zeros((2, 5))
        t0 = self.t_legs[0]
        if t >= t0 + c.leg_time:
            out[0, 0] = c.climb
        elif t > t0:
            out[0] = c.climb * smooth_step(t, t0, c.leg_time)
        out[0, 0] += c.altitude
        for k in range(3):
            t_turn = self.t_legs[k] + c.leg_time
            if t <= t_turn:
                break
            if t >= t_turn + c.turn_time:
                out[1, 0] += math.pi / 2
            else:
                out[1] += (math.pi / 2) * smooth_step(t, t_turn, c.turn_time)
        return out


class HoverReference:
    """Hold a position [m] and a yaw [rad]: the reference of recovery and gust studies."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.t_end = 0.0
        self._planar = np.zeros((2, 3))
        self._planar[:, 0] = cfg.position[:2]
        self._inner = np.zeros((2, 5))
        self._inner[0, 0] = cfg.position[2]
        self._inner[1, 0] = cfg.yaw

    def planar(self, t: float) -> np.ndarray:
        return self._planar.copy()

    def inner(self, t: float) -> np.ndarray:
        return self._inner.copy()


_REFERENCES = {"square": SquareReference, "hover": HoverReference}


def make_reference(cfg):
    """The reference object of a scenario's ``[trajectory]`` table (by its ``type``)."""
    return _REFERENCES[cfg.type](cfg)
