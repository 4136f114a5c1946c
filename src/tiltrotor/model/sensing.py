"""The measurement groups of the state and the sensor filter, one CasADi source for both loops.

A sensor chain (``[[measurement]]`` of a scenario, :mod:`tiltrotor.sim.sensor_chain`) low-passes
each measured group at the plant step, samples it at its own rate and delivers it late. The
filter is the per-step computation: a Butterworth low-pass of order 0 (none), 1 or 2 per state
entry, as a biquad in transposed direct form II at the plant step h, generated once
(:func:`sensor_filter_function`) for the Python loop and the compiled one (``tr_sensor_filter``).
"""

from __future__ import annotations

import math
from functools import cache

import casadi as ca
import numpy as np

from .dynamics import NQ, NX

__all__ = [
    "GROUPS",
    "group_indices",
    "N_BIQUAD",
    "biquad",
    "filter_rest_state",
    "sensor_filter_function",
    "group_delay_ms",
]

#: Measurement groups: name -> the entries of the state x = [q, dq] (20,) they hold.
GROUPS: dict[str, tuple[int, ...]] = {
    "position": (0, 1, 2),
    "attitude": (3, 4, 5),
    "tilt": (6, 7),
    "load": (8, 9),
    "velocity": (NQ + 0, NQ + 1, NQ + 2),
    "body_rates": (NQ + 3, NQ + 4, NQ + 5),
    "tilt_rates": (NQ + 6, NQ + 7),
    "load_rates": (NQ + 8, NQ + 9),
}
#: Coefficients per state entry: b0, b1, b2, a1, a2 (a0 = 1).
N_BIQUAD = 5


def group_indices(name: str) -> tuple[int, ...]:
    """The state entries of a group, or of every group for ``"all"``."""
    if name == "all":
        return tuple(range(NX))
    return GROUPS[name]


def biquad(order: int, cutoff_hz: float, h: float) -> np.ndarray:
    """Butterworth low-pass of ``order`` (0: none, 1 or 2) at cutoff [Hz], discretised by the
    bilinear transform with the cutoff prewarped, at the step h [s]: (b0, b1, b2, a1, a2) with
    unit gain at DC."""
    if order == 0:
        return np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    nyquist = 0.5 / h
    if not 0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff {cutoff_hz:g} Hz must lie in (0, {nyquist:g}) Hz at h = {h:g} s")
    import scipy.signal  # here: a second of imports for a filter few flights have

    b, a = scipy.signal.butter(order, cutoff_hz, btype="low", fs=1.0 / h)
    b, a = np.pad(b, (0, 3 - b.size)), np.pad(a, (0, 3 - a.size))
    return np.array([b[0], b[1], b[2], a[1], a[2]]) / a[0]


def filter_rest_state(coeffs: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The filter state (2, 20) at rest at the input x (20,): every output equals its input
    (unit DC gain). ``coeffs`` (20, 5) as :func:`biquad` gives them per entry."""
    b0, b1, b2, a1, a2 = coeffs.T
    z2 = (b2 - a2) * x
    z1 = (b1 - a1) * x + z2
    return np.stack([z1, z2])


@cache
def sensor_filter_function() -> ca.Function:
    """``tr_sensor_filter(z (2, 20), x (20,), c (5, 20)) -> (z' (2, 20), y (20,))``: one plant
    step of every entry's biquad (transposed direct form II) on the true state x."""
    z = ca.SX.sym("z", 2, NX)
    x = ca.SX.sym("x", NX)
    c = ca.SX.sym("c", N_BIQUAD, NX)
    b0, b1, b2, a1, a2 = (c[i, :].T for i in range(N_BIQUAD))
    y = b0 * x + z[0, :].T
    z1 = b1 * x - a1 * y + z[1, :].T
    z2 = b2 * x - a2 * y
    return ca.Function(
        "tr_sensor_filter",
        [z, x, c],
        [ca.horzcat(z1, z2).T, y],
        ["z", "x", "c"],
        ["zf", "y"],
    )


def group_delay_ms(order: int, cutoff_hz: float) -> float:
    """Low-frequency group delay [ms] of a continuous Butterworth low-pass (order 1: 1/w_c,
    order 2: sqrt(2)/w_c): what the filter adds to a chain's transport delay."""
    if order == 0:
        return 0.0
    wc = 2 * math.pi * cutoff_hz
    return 1e3 * (1.0 if order == 1 else math.sqrt(2.0)) / wc
