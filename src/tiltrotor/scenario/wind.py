"""Wind: a mean wind plus Dryden turbulence (MIL-HDBK-1797, low-altitude form), acting through
quadratic drag on the vehicle and on the load.

The turbulence velocities are white noise through the Dryden shaping filters, discretised exactly
(zero-order hold) on the inner-step grid and generated once, before the run, from the scenario's
seed: the disturbance is then a pure function of time and state, identical on repeat.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from threadpoolctl import ThreadpoolController

from ..build.compiler import compile_native
from ..model.dynamics import load_velocity_function, pack_parameters
from ..model.layout import DQ_SLICE, Q_SLICE, VELOCITY

__all__ = ["W20", "dryden_parameters", "dryden_series", "WindDrag"]

_FT = 0.3048
#: Wind speed at 20 ft [m/s] by turbulence intensity (MIL-HDBK-1797: 15, 30 and 45 knots).
W20 = {"none": 0.0, "light": 15 * 0.514444, "moderate": 30 * 0.514444, "severe": 45 * 0.514444}


def dryden_parameters(intensity: str, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviations sigma_u, sigma_v, sigma_w [m/s] and scale lengths L_u, L_v, L_w [m]
    of the low-altitude Dryden model at ``height`` [m] (clamped to 10 ft ... 1000 ft)."""
    h = min(max(height / _FT, 10.0), 1000.0)  # [ft]
    sigma_w = 0.1 * W20[intensity]
    k = 0.177 + 0.000823 * h
    sigma_uv = sigma_w / k**0.4
    L_uv = h / k**1.2 * _FT
    L_w = h / 2.0 * _FT  # MIL-HDBK-1797: L_w = h / 2 (h in ft)
    return np.array([sigma_uv, sigma_uv, sigma_w]), np.array([L_uv, L_uv, L_w])


@functools.cache
def _blas() -> ThreadpoolController:
    """The process's BLAS thread pools (found once: a few milliseconds)."""
    return ThreadpoolController()


@functools.lru_cache(maxsize=64)
def _zoh_filter(num: tuple, den: tuple, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The strictly proper transfer function num / den (nonzero coefficients, highest power
    first, ``len(num) < len(den)``) discretised with a zero-order hold over ``dt`` [s], as
    filter coefficients (b, a) (read-only arrays).

    SciPy's ``cont2discrete(tf2ss(num, den), dt, "zoh")`` then ``ss2tf``, their operations
    alone in their order (the same numbers, a test holds it; 0.2 ms instead of 0.35 ms, the
    rest SciPy's handling of its arguments: a campaign draws its mean wind per run, three
    filters a flight):
    the controllable canonical form of the normalised coefficients, the matrix exponential of
    ``dt [[A, B], [0, 0]]``, and the characteristic polynomials of A_d and A_d - B_d C.

    Cached by its exact inputs (a campaign's flights share their airspeeds, steps and scale
    lengths often: two controllers fly every run). The ``expm`` inside runs on one BLAS
    thread: on a loaded machine a pool's threads take ~20 ms to wake for these 2 x 2 and
    3 x 3 matrices, and one thread gives the same numbers in microseconds."""
    import scipy.linalg  # here: for the turbulent scenarios only

    d = np.asarray(den, dtype=float)
    c = np.asarray(num, dtype=float) / d[0]
    d = d / d[0]
    n = d.size - 1  # states
    em = np.zeros((n + 1, n + 1))  # [[A, B], [0, 0]]
    em[0, :n] = -d[1:]
    em[1:n, : n - 1] = np.eye(n - 1)
    em[0, n] = 1.0
    C = np.zeros((1, n))
    C[0, n - c.size :] = c
    with _blas().limit(limits=1, user_api="blas"):
        ms = scipy.linalg.expm(dt * em)
        A, B = ms[:n, :n], ms[:n, n:]
        a = np.poly(A)
        b = np.poly(A - B @ C) - a
    b.flags.writeable = a.flags.writeable = False
    return b, a


def dryden_series(n: int, dt: float, airspeed: float, intensity: str, height: float, rng):
    """Turbulence velocities (n, 3) [m/s] along the mean wind, across it and vertical."""
    import scipy.signal

    sigma, L = dryden_parameters(intensity, height)
    V = max(airspeed, 1.0)
    out = np.zeros((n, 3))
    if sigma[2] == 0.0:
        return out
    for axis in range(3):
        tau = L[axis] / V
        if axis == 0:  # H_u = sigma sqrt(2 L / (pi V)) / (1 + tau s)
            num, den = (sigma[0] * math.sqrt(2 * L[0] / (math.pi * V)),), (tau, 1.0)
        else:  # H_v, H_w = sigma sqrt(L / (pi V)) (1 + sqrt(3) tau s) / (1 + tau s)^2
            g = sigma[axis] * math.sqrt(L[axis] / (math.pi * V))
            num, den = (g * math.sqrt(3) * tau, g), (tau * tau, 2 * tau, 1.0)
        b, a = _zoh_filter(tuple(map(float, num)), tuple(map(float, den)), float(dt))
        # The Dryden spectra are one-sided in omega (their integral over [0, inf) is sigma^2):
        # the white noise held over dt then has variance pi / dt.
        w = rng.standard_normal(n) * math.sqrt(math.pi / dt)
        out[:, axis] = scipy.signal.lfilter(b, a, w)
    return out


class WindDrag:
    """Mean wind plus turbulence, as drag forces: ``force(t, x)`` on the vehicle and
    ``load_force(t, x)`` on the load [N], F = 0.5 rho C_d A |v_w - v| (v_w - v).

    Parameters
    ----------
    config : scenario ``[[disturbance]] type = "wind"`` table
    params : PlantParameters
        The flown vehicle (drag areas, air density, geometry for the load velocity).
    duration, dt : float
        Length of the run and inner step [s] (the turbulence grid).
    rng : numpy.random.Generator
    """

    def __init__(self, config, params, duration: float, dt: float, rng):
        c = config
        self.dt = dt
        d = math.radians(c.direction)
        self._axes = np.array(  # columns: along the wind, across it, vertical (inertial)
            [[math.cos(d), -math.sin(d), 0.0], [math.sin(d), math.cos(d), 0.0], [0.0, 0.0, 1.0]]
        )
        n = int(math.ceil(duration / dt)) + 2
        turb = dryden_series(n, dt, c.mean_speed, c.intensity, c.height, rng)
        self._wind = c.mean_speed * self._axes[:, 0] + turb @ self._axes.T  # (n, 3) inertial
        self.k_body = 0.5 * params.air_density * params.drag_area_body
        self.k_load = 0.5 * params.air_density * params.drag_area_load
        self.packed_parameters = pack_parameters(params)  # the flown vehicle
        self._v_load = None  # compiled at the first load_force (the Python loop's only)

    def velocity(self, t: float) -> np.ndarray:
        """Wind velocity at time t (inertial) [m/s]."""
        k = min(max(int(t / self.dt), 0), self._wind.shape[0] - 1)
        return self._wind[k]

    def velocity_series(self, ts: np.ndarray) -> np.ndarray:
        """:meth:`velocity` at every time of ts (n,) [s] at once: (n, 3) [m/s]."""
        k = np.clip(np.trunc(np.asarray(ts, dtype=float) / self.dt), 0, self._wind.shape[0] - 1)
        return self._wind[k.astype(np.intp)]

    def force(self, t: float, x: np.ndarray) -> np.ndarray:
        rel = self.velocity(t) - x[VELOCITY]
        return self.k_body * np.linalg.norm(rel) * rel

    def load_force(self, t: float, x: np.ndarray) -> np.ndarray:
        if self._v_load is None:
            self._v_load = compile_native(load_velocity_function())
        rel = self.velocity(t) - self._v_load(x[Q_SLICE], x[DQ_SLICE], self.packed_parameters)
        return self.k_load * np.linalg.norm(rel) * rel
