"""Smooth references with the derivatives the loops need.

Flight references follow :class:`tiltrotor.interfaces.Reference`: ``ref(t)`` -> (4, 5), rows x, y,
z [m] and psi [rad], columns the value and its four time derivatives, and ``ref.duration`` [s].
The built-ins (chosen by ``[trajectory] type`` through :func:`make_reference`) are the paper's
``square``, ``hover``, paths flown rest to rest with a C4 speed profile (``circle``, ``helix``
and ``lemniscate``), minimum-snap ``waypoints`` and a ``csv`` file. Their yaw is ``head-on``,
``fixed`` or ``look-at`` a point, with exact derivatives from :mod:`tiltrotor.scenario.jets`.

Every built-in has a vectorised :meth:`ReferenceBase.sample` (many times at once, what the
compiled loop asks for) and ``ref(t)`` is ``sample([t])[0]``, so the two agree exactly.
:func:`reference_peaks` measures speed, acceleration, jerk and yaw rate, which
:func:`check_limits` holds against the trajectory's own settings when a scenario loads.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .._config import ConfigError
from ..control.shaping import POWERS, SHAPER_POLYNOMIAL, SMOOTH_STEP, smooth_step
from ..interfaces import reference_value
from . import jets

__all__ = [
    "smooth_step",
    "StepReference",
    "ReferenceBase",
    "SquareReference",
    "HoverReference",
    "PathReference",
    "SpeedProfile",
    "Circle",
    "Lemniscate",
    "WaypointsReference",
    "CsvReference",
    "make_reference",
    "reference_peaks",
    "check_limits",
    "MAX_DURATION",
]

#: Longest run [s] (and longest reference that is built): one hour.
MAX_DURATION = 3600.0
#: Largest |d^k S / d tau^k| of the smooth step S on [0, 1], k = 0..4 (2.46, 9.37, 78.75, 622.5).
_KAPPA = np.array(
    [1.0]
    + [float(np.abs(SMOOTH_STEP.deriv(k)(np.linspace(0, 1, 20001))).max()) for k in range(1, 5)]
)
#: Sampling step of the unwrapping tables and of the limit checks [s].
_DT_TABLE = 0.01
#: A look-at point closer than this to the path is refused [m].
LOOK_AT_CLEARANCE = 0.05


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


def _step_polynomial(r: int) -> np.polynomial.Polynomial:
    """The smooth step whose derivatives 1..r vanish at both ends (degree 2 r + 1):
    tau^(r+1) sum_k C(r+k, k) (1 - tau)^k. r = 4 is :func:`smooth_step`."""
    P = np.polynomial.Polynomial
    one_minus = P([1.0, -1.0])
    return P.basis(r + 1) * sum(math.comb(r + k, k) * one_minus**k for k in range(r + 1))


#: The yaw's holds and blends use the C6 step: the 5th derivative of the reference stays
#: continuous there too, so finite differences of the 4th (``check_reference``) see no jump.
_S6 = _step_polynomial(6)
_C6 = np.zeros((5, 14))
for _k in range(5):
    _c6 = _S6.deriv(_k).coef
    _C6[_k, : _c6.size] = _c6
_KAPPA6 = np.array(
    [1.0] + [float(np.abs(_S6.deriv(k)(np.linspace(0, 1, 20001))).max()) for k in range(1, 5)]
)


#: (-1)^k, k = 0..4: the derivatives of f(-t) from those of f
_ALTERNATE = (-1.0) ** np.arange(5)


def _steps(t: np.ndarray, t0: float, duration: float, smooth: int = 4) -> np.ndarray:
    """:func:`smooth_step` (``smooth = 4``, or the C6 step with ``smooth = 6``) at many times
    ``t`` (m,) (any times, also before and after the transition), shape (m, 5)."""
    t = np.asarray(t, dtype=float)
    with np.errstate(invalid="ignore"):
        tau = (t - t0) / duration
    inside = (tau > 0) & (tau < 1)
    out = np.zeros((t.size, 5))
    out[tau >= 1, 0] = 1.0
    if inside.any():
        C = SHAPER_POLYNOMIAL if smooth == 4 else _C6
        powers = tau[inside, None] ** np.arange(C.shape[1])
        # not a matrix product (BLAS sums in an order that depends on the batch): the same bits
        # for one time as for many
        out[inside] = (powers[:, None, :] * C).sum(axis=-1) / duration ** np.arange(5)
    return out


class ReferenceBase:
    """Helpers shared by the built-in references (a user's reference needs only ``__call__`` and
    ``duration``). A subclass defines :meth:`sample` (vectorised) and ``__call__`` follows."""

    duration: float = 0.0

    def sample(self, times) -> np.ndarray:
        """The reference at many times at once, shape (m, 4, 5) (what the compiled loop needs
        per chunk); a loop over ``__call__`` unless a subclass has a vectorised form."""
        return np.array([self(float(t)) for t in np.asarray(times, dtype=float)])

    def __call__(self, t: float) -> np.ndarray:
        return self.sample(np.array([float(t)]))[0]


class SquareReference(ReferenceBase):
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
        self.duration = t

    def __call__(self, t: float) -> np.ndarray:
        c = self.cfg
        out = np.zeros((4, 5))
        out[0:2, 0] = self.corners[0]
        for k, t0 in enumerate(self.t_legs):
            if t <= t0:
                break  # later legs have not started
            delta = self.corners[k + 1] - self.corners[k]
            if t >= t0 + c.leg_time:
                out[0:2, 0] += delta  # completed leg
                continue
            out[0:2] += np.outer(delta, smooth_step(t, t0, c.leg_time))
        t0 = self.t_legs[0]
        if t >= t0 + c.leg_time:
            out[2, 0] = c.climb
        elif t > t0:
            out[2] = c.climb * smooth_step(t, t0, c.leg_time)
        out[2, 0] += c.altitude
        for k in range(3):
            t_turn = self.t_legs[k] + c.leg_time
            if t <= t_turn:
                break
            if t >= t_turn + c.turn_time:
                out[3, 0] += math.pi / 2
            else:
                out[3] += (math.pi / 2) * smooth_step(t, t_turn, c.turn_time)
        return out

    def sample(self, times) -> np.ndarray:
        """``__call__`` at every time at once (same terms, added in the same order)."""
        c = self.cfg
        t = np.asarray(times, dtype=float)
        out = np.zeros((t.size, 4, 5))
        out[:, 0:2, 0] = self.corners[0]
        started_all = np.ones(t.size, dtype=bool)
        for k, t0 in enumerate(self.t_legs):
            started_all &= t > t0  # a leg counts only if every earlier one has started
            delta = self.corners[k + 1] - self.corners[k]
            done = started_all & (t >= t0 + c.leg_time)
            running = started_all & ~done
            out[done, 0:2, 0] += delta
            if running.any():
                out[running, 0:2] += (
                    delta[None, :, None] * _smooth_steps(t[running], t0, c.leg_time)[:, None, :]
                )
        t0 = self.t_legs[0]
        done = t >= t0 + c.leg_time
        running = ~done & (t > t0)
        out[done, 2, 0] = c.climb
        if running.any():
            out[running, 2] = c.climb * _smooth_steps(t[running], t0, c.leg_time)
        out[:, 2, 0] += c.altitude
        turning = np.ones(t.size, dtype=bool)
        for k in range(3):
            t_turn = self.t_legs[k] + c.leg_time
            turning &= t > t_turn
            done = turning & (t >= t_turn + c.turn_time)
            running = turning & ~done
            out[done, 3, 0] += math.pi / 2
            if running.any():
                out[running, 3] += (math.pi / 2) * _smooth_steps(t[running], t_turn, c.turn_time)
        return out


def _smooth_steps(t: np.ndarray, t0: float, duration: float) -> np.ndarray:
    """:func:`smooth_step` at many times (all strictly inside the transition), shape (m, 5)."""
    tau = (t - t0) / duration
    return ((tau[:, None] ** POWERS) @ SHAPER_POLYNOMIAL.T) / duration ** np.arange(5)


class HoverReference(ReferenceBase):
    """Hold a position [m] and a yaw [rad]: the reference of recovery and gust studies."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.duration = 0.0
        self._ref = np.zeros((4, 5))
        self._ref[0:3, 0] = cfg.position
        self._ref[3, 0] = cfg.yaw

    def __call__(self, t: float) -> np.ndarray:
        return self._ref.copy()

    def sample(self, times) -> np.ndarray:
        return np.repeat(self._ref[None], np.size(times), axis=0)


# the smooth step integrated: 21 tau^6 - 60 tau^7 + 67.5 tau^8 - 35 tau^9 + 7 tau^10
_I = SMOOTH_STEP.integ()
_I_END = float(_I(1.0))  # = 0.5


class SpeedProfile:
    """Rest-to-rest progress s(t) along a path of length ``length``.

    The speed rises from 0 to ``speed`` over ``ramp`` seconds (C4 smooth step) from ``start``,
    cruises, and falls back to 0 so that the path ends at rest. ``jet(t)`` returns s and its four
    time derivatives (s in the path's own unit: m for circles, rad for the lemniscate);
    ``jets(times)`` the same at many times, shape (m, 5).
    """

    def __init__(self, length: float, speed: float, ramp: float, start: float = 0.0):
        if not (length > 0 and speed > 0 and ramp > 0):
            raise ValueError("length, speed and ramp must be positive")
        self.length, self.speed, self.ramp, self.start = length, speed, ramp, start
        self.t_down = start + length / speed  # the ramp-down starts here
        self.end = self.t_down + ramp

    def _integrals(self, t: np.ndarray, t0: float) -> np.ndarray:
        tau = (t - t0) / self.ramp
        inner = _I(np.clip(tau, 0.0, 1.0))
        return np.where(tau <= 0, 0.0, np.where(tau >= 1, _I_END + (tau - 1.0), inner))

    def jets(self, times) -> np.ndarray:
        t = np.asarray(times, dtype=float).ravel()
        v, T = self.speed, self.ramp
        out = np.empty((t.size, 5))
        out[:, 0] = v * T * (self._integrals(t, self.start) - self._integrals(t, self.t_down))
        out[:, 1:] = v * (_steps(t, self.start, T)[:, :4] - _steps(t, self.t_down, T)[:, :4])
        return out

    def jet(self, t: float) -> np.ndarray:
        return self.jets(np.array([float(t)]))[0]


class Circle:
    """Circle of ``radius`` [m] about ``center`` (x, y, z) [m], flown counter-clockwise
    (``direction`` = 1) or clockwise (-1) from the angle ``phase`` [rad]; ``climb`` [m] per lap
    makes it a helix. ``jets(s, n)`` -> (m, 3, n+1): position and its derivatives in the
    horizontal arc length s (m,) [m]; ``jet(s, n)`` -> (3, n+1) at one s."""

    def __init__(self, center, radius, phase=0.0, direction=1, climb=0.0):
        self.c = np.asarray(center, dtype=float)
        self.r, self.phase, self.sigma = float(radius), float(phase), float(direction)
        self.climb_per_m = float(climb) / (2 * math.pi * self.r)
        self.peak_ds = 1.0  # largest horizontal |dp/ds|

    def jets(self, s, n: int = 5) -> np.ndarray:
        s = np.asarray(s, dtype=float).ravel()
        a = self.phase + self.sigma * s / self.r
        w = self.sigma / self.r
        out = np.zeros((s.size, 3, n + 1))
        for k in range(n + 1):  # d^k/ds^k of r cos(a), r sin(a) with da/ds = w
            out[:, 0, k] = self.r * w**k * np.cos(a + k * math.pi / 2)
            out[:, 1, k] = self.r * w**k * np.sin(a + k * math.pi / 2)
        out[:, 0, 0] += self.c[0]
        out[:, 1, 0] += self.c[1]
        out[:, 2, 0] = self.c[2] + self.climb_per_m * s
        if n >= 1:
            out[:, 2, 1] = self.climb_per_m
        return out

    def jet(self, s: float, n: int = 5) -> np.ndarray:
        return self.jets(np.array([float(s)]), n)[0]


class Lemniscate:
    """Figure eight (lemniscate of Gerono) of ``width`` x ``height`` [m] about ``center``:
    x = (w/2) sin(s), y = (h/2) sin(2 s), s in rad. ``jets``/``jet`` as :class:`Circle`."""

    def __init__(self, center, width, height):
        self.c = np.asarray(center, dtype=float)
        self.a, self.b = width / 2.0, height / 2.0
        s = np.linspace(0.0, 2 * math.pi, 4001)
        #: largest |dp/ds| [m/rad]: cruise speed = peak_ds x the angular rate
        self.peak_ds = float(np.hypot(self.a * np.cos(s), 2 * self.b * np.cos(2 * s)).max())

    def jets(self, s, n: int = 5) -> np.ndarray:
        s = np.asarray(s, dtype=float).ravel()
        out = np.zeros((s.size, 3, n + 1))
        for k in range(n + 1):
            out[:, 0, k] = self.a * np.sin(s + k * math.pi / 2)
            out[:, 1, k] = self.b * 2.0**k * np.sin(2 * s + k * math.pi / 2)
        out[:, :, 0] += self.c
        return out

    def jet(self, s: float, n: int = 5) -> np.ndarray:
        return self.jets(np.array([float(s)]), n)[0]


class _Unwrap:
    """A continuous branch for a yaw computed with atan2: a table of the unwrapped value at
    ``times`` (every 10 ms), interpolated, picks the multiple of 2 pi at any time (the table
    moves by far less than pi between its nodes while the yaw rate stays below 300 rad/s)."""

    def __init__(self, times: np.ndarray, raw: np.ndarray):
        self.times, self.values = np.asarray(times, float), np.unwrap(np.asarray(raw, float))

    def __call__(self, t: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        ref = np.interp(t, self.times, self.values)
        yaw = yaw.copy()
        yaw[:, 0] += 2 * math.pi * np.round((ref - yaw[:, 0]) / (2 * math.pi))
        return yaw


def _grid(t0: float, t1: float) -> np.ndarray:
    n = max(2, int(math.ceil((t1 - t0) / _DT_TABLE)) + 1)
    return np.linspace(t0, t1, n)


def _look_at_yaw(position: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Jets (m, 5) of the yaw facing ``point`` (2,) from positions (m, 3, 5)."""
    dx, dy = -position[:, 0], -position[:, 1]
    dx[:, 0] += point[0]
    dy[:, 0] += point[1]
    return jets.atan2(dy, dx)


def _refuse_look_at_on_path(times, position, point) -> None:
    d = np.hypot(position[:, 0, 0] - point[0], position[:, 1, 0] - point[1])
    k = int(np.argmin(d))
    if d[k] < LOOK_AT_CLEARANCE:
        raise ConfigError(
            f"trajectory.look_at: the point ({point[0]:g}, {point[1]:g}) is on the path "
            f"({d[k]:.3f} m from it at t = {times[k]:.2f} s), where the yaw facing it is not "
            f"defined; choose a point at least {LOOK_AT_CLEARANCE:g} m from the path"
        )


class PathReference(ReferenceBase):
    """A path p(s) flown with a speed profile s(t), and a yaw mode.

    Parameters
    ----------
    path : object with ``jets(s, n)`` -> (m, 3, n+1)
    profile : SpeedProfile
    yaw : {"head-on", "fixed", "look-at"}
        ``head-on`` faces along the horizontal path tangent dp/ds (defined at rest too, unlike
        the velocity).
    yaw_value : float
        The yaw of ``fixed`` [rad].
    look_at : (2,) array_like
        The point that ``look-at`` faces [m]; refused if the path passes within
        ``LOOK_AT_CLEARANCE`` of it.
    hold : float
        Seconds of hover at the end (the reference's ``duration`` includes them).
    """

    def __init__(
        self,
        path,
        profile: SpeedProfile,
        yaw="head-on",
        yaw_value=0.0,
        look_at=(0.0, 0.0),
        hold=0.0,
    ):
        if yaw not in ("head-on", "fixed", "look-at"):
            raise ValueError(f"yaw: expected head-on, fixed or look-at, got {yaw!r}")
        self.path, self.profile, self.yaw = path, profile, yaw
        self.yaw_value, self.look_at = float(yaw_value), np.asarray(look_at, dtype=float)
        self.duration = profile.end + hold
        self._unwrap = None
        if yaw != "fixed":
            grid = _grid(0.0, self.duration)
            raw = self._raw(grid)
            if yaw == "look-at":
                _refuse_look_at_on_path(grid, raw, self.look_at)
            self._unwrap = _Unwrap(grid, raw[:, 3, 0])

    def _raw(self, t: np.ndarray) -> np.ndarray:
        """Position jets and the yaw on atan2's principal branch, shape (m, 4, 5)."""
        s = self.profile.jets(t)
        out = np.zeros((t.size, 4, 5))
        out[:, 0:3] = jets.compose(self.path.jets(s[:, 0], 4), s[:, None, :])
        if self.yaw == "head-on":
            tangent = self.path.jets(s[:, 0], 5)[:, :, 1:]  # dp/ds and four s-derivatives
            out[:, 3] = jets.compose(jets.atan2(tangent[:, 1], tangent[:, 0]), s)
        elif self.yaw == "look-at":
            out[:, 3] = _look_at_yaw(out[:, 0:3], self.look_at)
        else:
            out[:, 3, 0] = self.yaw_value
        return out

    def sample(self, times) -> np.ndarray:
        """The reference at many times (m,), shape (m, 4, 5) (clamped to [0, duration])."""
        t = np.clip(np.asarray(times, dtype=float).ravel(), 0.0, self.duration)
        out = self._raw(t)
        if self._unwrap is not None:
            out[:, 3] = self._unwrap(t, out[:, 3])
        return out


def _circle(cfg):
    center = (cfg.center[0], cfg.center[1], cfg.altitude)
    path = Circle(center, cfg.radius, cfg.phase, cfg.direction, getattr(cfg, "climb", 0.0))
    prof = SpeedProfile(cfg.laps * 2 * math.pi * cfg.radius, cfg.speed, cfg.ramp, cfg.start)
    return PathReference(path, prof, cfg.yaw, cfg.yaw_value, cfg.look_at, cfg.hold)


def lemniscate_rate(cfg) -> float:
    """Angular rate [rad/s] of the figure eight at cruise: from ``period`` [s per loop], or
    from ``speed`` [m/s], the peak speed along the path."""
    if getattr(cfg, "speed", 0.0) > 0:
        path = Lemniscate((0.0, 0.0, 0.0), cfg.width, cfg.height)
        return cfg.speed / path.peak_ds
    return 2 * math.pi / cfg.period


def _lemniscate(cfg):
    path = Lemniscate((cfg.center[0], cfg.center[1], cfg.altitude), cfg.width, cfg.height)
    prof = SpeedProfile(cfg.laps * 2 * math.pi, lemniscate_rate(cfg), cfg.ramp, cfg.start)
    return PathReference(path, prof, cfg.yaw, cfg.yaw_value, cfg.look_at, cfg.hold)


_REFERENCES = {
    "square": SquareReference,
    "hover": HoverReference,
    "circle": _circle,
    "helix": _circle,
    "lemniscate": _lemniscate,
}


def make_reference(cfg):
    """The reference object of a scenario's ``[trajectory]`` table (by its ``type``)."""
    return _REFERENCES[cfg.type](cfg)


def _deriv_row(order: int, tau: float, T: float) -> np.ndarray:
    """d^order/dt^order of sum_k c_k tau^k at tau, as a row over c_0..c_9 (tau = t / T)."""
    row = np.zeros(10)
    for j in range(order, 10):
        row[j] = math.perm(j, order) * tau ** (j - order) / T**order
    return row


#: _deriv_row(order, tau, 1) for order 0..4 and tau 0, 1 (a row is this / T^order)
_ROWS = np.array([[_deriv_row(o, tau, 1.0) for tau in (0.0, 1.0)] for o in range(7)])
_C4 = np.array([math.perm(j, 4) if j >= 4 else 0.0 for j in range(10)])
_E = np.add.outer(np.arange(10), np.arange(10)) - 7.0
with np.errstate(divide="ignore", invalid="ignore"):
    #: int_0^1 (d4p/dtau4)^2 dtau as a quadratic form on the coefficients of one segment
    _QSNAP = np.where(_E >= 0, np.outer(_C4, _C4) / (_E + 1.0), 0.0)


def _minsnap(points: np.ndarray, durations: np.ndarray, gradient: bool = False):
    """Minimum-snap degree-9 polynomials through ``points`` (m+1, d) with segment
    ``durations`` (m,): C6 at the interior points, at rest (derivatives 1-4 zero) at both ends,
    minimising the integral of the squared 4th derivative (summed over the d axes).

    Returns
    -------
    coef : ndarray, shape (m, d, 10)
        Coefficients in the normalised time tau = (t - t_i) / T_i of each segment (powers 0..9).
    cost : float
        The snap cost.
    grad : ndarray, shape (m,), only with ``gradient``
        d cost / d T_i (envelope theorem on the KKT system: c' dQ/dT c + 2 nu' dA/dT c).
    """
    P = np.asarray(points, dtype=float).reshape(len(points), -1)
    T = np.asarray(durations, dtype=float)
    m, d = T.size, P.shape[1]
    n = 10 * m
    rows, rhs, orders, blocks = [], [], [], []

    def add(entries, order, value):
        row = np.zeros(n)
        for i, tau, sign in entries:
            row[10 * i : 10 * i + 10] += sign * _ROWS[order, int(tau)] / T[i] ** order
        rows.append(row)
        rhs.append(value)
        orders.append(order)
        blocks.append([i for i, _, _ in entries])

    zero = np.zeros(d)
    for i in range(m):
        add([(i, 0.0, 1.0)], 0, P[i])
        add([(i, 1.0, 1.0)], 0, P[i + 1])
    for order in range(1, 7):
        if order <= 4:  # at rest at both ends
            add([(0, 0.0, 1.0)], order, zero)
            add([(m - 1, 1.0, 1.0)], order, zero)
        # continuous at the interior points up to the 6th derivative: the head-on yaw, which
        # takes one more derivative of the velocity, stays C4 (and C5) across them
        for i in range(m - 1):
            add([(i, 1.0, 1.0), (i + 1, 0.0, -1.0)], order, zero)
    A, b = np.array(rows), np.array(rhs)
    Q = np.zeros((n, n))
    for i in range(m):
        Q[10 * i : 10 * i + 10, 10 * i : 10 * i + 10] = _QSNAP / T[i] ** 7
    nc = A.shape[0]
    full = np.concatenate([np.zeros((n, d)), b])
    # sparse LU: the KKT matrix is block-banded, and a dense solve is slowed down by BLAS
    # threads on a busy machine (20x at 200 unknowns)
    Qs, As = scipy.sparse.csc_matrix(Q), scipy.sparse.csc_matrix(A)
    kkt = scipy.sparse.bmat([[Qs, As.T], [As, None]], format="csc")
    try:
        sol = scipy.sparse.linalg.splu(kkt).solve(full)
    except RuntimeError:  # singular: the least-squares solution
        sol = np.linalg.lstsq(kkt.toarray(), full, rcond=None)[0]
    c, nu = sol[:n], sol[n:]
    Qc = Qs @ c
    cost = float(np.sum(c * Qc))
    coef = c.reshape(m, 10, d).transpose(0, 2, 1)
    if not gradient:
        return coef, cost
    grad = np.zeros(m)
    for i in range(m):
        sl = slice(10 * i, 10 * i + 10)
        grad[i] = -7.0 / T[i] * float(np.sum(c[sl] * Qc[sl]))
    for r in range(nc):
        if orders[r] == 0:
            continue
        for i in blocks[r]:
            sl = slice(10 * i, 10 * i + 10)
            dA_c = -orders[r] / T[i] * (A[r, sl] @ c[sl])  # (d,)
            grad[i] += 2.0 * float(nu[r] @ dA_c)
    return coef, cost, grad


def _minsnap_axis(points: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """:func:`_minsnap` of one axis: coefficients (m, 10)."""
    return _minsnap(np.asarray(points, float)[:, None], durations)[0][:, 0, :]


def _refine_times(points: np.ndarray, T0: np.ndarray, iterations: int = 15) -> np.ndarray:
    """Time allocation refined as Richter, Bry and Roy (2016): projected gradient descent of the
    snap cost over the segment times with their sum fixed (backtracking line search), from
    ``T0`` (m,). Times stay above a fifth of their initial value."""
    m = T0.size
    if m < 2:
        return T0
    scale = T0.mean()
    T = T0 / scale  # normalised: the cost's conditioning does not depend on the mission's size
    floor = 0.2 * T
    _, cost, grad = _minsnap(points, T, gradient=True)
    for _ in range(iterations):
        g = grad - grad.mean()
        gmax = np.abs(g).max()
        if not np.isfinite(gmax) or gmax == 0:
            break
        step = 0.3 * T.min() / gmax
        for _ in range(12):
            trial = T - step * g
            if np.all(trial >= floor):
                _, c_new, g_new = _minsnap(points, trial, gradient=True)
                if c_new < cost * (1 - 1e-6):
                    break
            step /= 2
        else:
            break
        converged = c_new > cost * (1 - 1e-4)
        T, cost, grad = trial, c_new, g_new
        if converged:
            break
    return T * scale


def _segment_distance(x: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distance [m] of points x (k, 3) to the segment p0-p1."""
    d = p1 - p0
    u = np.clip((x - p0) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(x - (p0 + u[:, None] * d), axis=1)


class _HeadOnHold:
    """A head-on yaw defined everywhere.

    It faces along the horizontal velocity while the vehicle moves faster than ``v_hold`` [m/s]
    and its heading turns calmly (within a quarter of the limits). Over the other stretches
    (before, after, stops, turn-arounds, steep climbs, sharp turns) it holds the heading the
    vehicle arrived with and turns to the one it leaves with by a C6 smooth step, timed for the
    yaw rate ``rate`` [rad/s] and acceleration ``accel`` [rad/s^2]; at each end of such a
    stretch it blends over up to 1 s (C6 weight) from the Taylor polynomial of the velocity
    direction there, so the yaw is C6 wherever the pieces join. Before the first and after the
    last horizontal motion the heading is held; with none at all it is ``initial`` [rad].

    ``velocity(t, n)`` -> (m, 2, n + 1): the horizontal velocity and its n derivatives.
    """

    ORDER = 6  # derivatives matched at the joins: the 5th stays continuous (finite differences)
    CALM = 0.25  # a followed heading turns within this fraction of the yaw limits

    def __init__(self, velocity, t0, t1, v_hold, rate, accel, initial=0.0):
        self.velocity = velocity
        grid = _grid(t0, t1)
        V = velocity(grid, 4)
        speed = np.hypot(V[:, 0, 0], V[:, 1, 0])
        moving = speed > v_hold
        if moving.any():  # and turning calmly enough to be followed head-on
            th = jets.atan2(V[moving, 1], V[moving, 0])
            calm = (np.abs(th[:, 1]) <= self.CALM * rate) & (np.abs(th[:, 2]) <= self.CALM * accel)
            moving[moving] = calm
        self.constant = float(initial)
        self.pieces: list[tuple] = []
        self._nodes = (np.array([t0, t1]), np.zeros(2))
        if not moving.any():  # never moves horizontally (e.g. a vertical climb): hold
            return
        edges = np.diff(np.concatenate([[0], moving.astype(int), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        iv = [[-math.inf, grid[starts[0]]]]  # slow stretches [a, b]
        iv += [[grid[e], grid[s]] for e, s in zip(ends[:-1], starts[1:], strict=True)]
        iv.append([grid[ends[-1]], math.inf])
        m_lo, m_hi = grid[starts[0]], grid[ends[-1]]  # the first and last motion

        def turn(a, b):
            """The heading change over [a, b] [rad]: followed along the velocity where it never
            vanishes, else the shorter way round."""
            ts = np.concatenate([[a], grid[(grid > a) & (grid < b)], [b]])
            v = velocity(ts, 0)[:, :, 0]
            th = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
            if np.hypot(v[:, 0], v[:, 1]).min() > 1e-3 * v_hold:
                return float(th[-1] - th[0])
            return math.remainder(th[-1] - th[0], 2 * math.pi)

        self._turn = turn
        for _ in range(20):
            merged = [iv[0]]
            for a, b in iv[1:]:
                if a <= merged[-1][1] + 0.05:
                    merged[-1][1] = max(b, merged[-1][1])
                else:
                    merged.append([a, b])
            iv = merged
            if len(iv) == 1:  # the motions are all too short to face: hold the first heading
                v = velocity(np.array([m_lo]), 0)[0, :, 0]
                self.constant, self.pieces = math.atan2(v[1], v[0]), []
                return
            self._build(iv, grid)
            wider = False
            for k, (a, b) in enumerate(iv):
                lo, hi = max(a, m_lo - 2.0), min(b, m_hi + 2.0)
                y = self(np.linspace(lo, hi, 400))
                if np.abs(y[:, 1]).max() > 0.97 * rate or np.abs(y[:, 2]).max() > 0.97 * accel:
                    delta = abs(self.pieces[k][3])
                    need = 1.25 * max(
                        _KAPPA6[1] * delta / rate, math.sqrt(_KAPPA6[2] * delta / accel)
                    )
                    grow = max(0.5, 0.5 * (need - (b - a))) if math.isfinite(b - a) else 0.5
                    iv[k] = [a - grow, b + grow]  # and try again (merged if they meet)
                    wider = True
            if not wider:
                return
        raise ConfigError(
            "trajectory.yaw_rate_max: the head-on yaw cannot turn within the yaw rate and "
            "acceleration limits here (slow down, or stop at the sharp turns)"
        )

    def _theta(self, ts, n=ORDER) -> np.ndarray:
        v = self.velocity(np.asarray(ts, float), n)
        return jets.atan2(v[:, 1], v[:, 0])

    def _build(self, iv, grid) -> None:
        """The pieces of the slow stretches ``iv``: (a, b, start heading, turn, jet at a or None,
        jet at b or None), and the unwrapped headings of the motions between."""
        node_t, node_v, prev = [], [], None
        for k in range(1, len(iv)):  # the motion between iv[k - 1] and iv[k]
            a, b = iv[k - 1][1], iv[k][0]
            ts = np.concatenate([[a], grid[(grid > a) & (grid < b)], [b]])
            th = np.unwrap(self._theta(ts, 0)[:, 0])
            if prev is not None:
                target = prev + self._turn(iv[k - 1][0], iv[k - 1][1])
                th += 2 * math.pi * round((target - th[0]) / (2 * math.pi))
            node_t.append(ts)
            node_v.append(th)
            prev = float(th[-1])
        self._nodes = (np.concatenate(node_t), np.concatenate(node_v))
        self.pieces = []
        for k, (a, b) in enumerate(iv):
            ja = None if k == 0 else self._unwrapped(self._theta([a])[0], a)
            jb = None if k == len(iv) - 1 else self._unwrapped(self._theta([b])[0], b)
            start = jb[0] if ja is None else ja[0]
            end = ja[0] if jb is None else jb[0]
            self.pieces.append((a, b, start, end - start, ja, jb))
        self.constant = self.pieces[0][2]

    def _unwrapped(self, jet: np.ndarray, t: float) -> np.ndarray:
        ref = float(np.interp(t, *self._nodes))
        jet = jet.copy()
        jet[0] += 2 * math.pi * round((ref - jet[0]) / (2 * math.pi))
        return jet

    @staticmethod
    def _taylor(jet: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Value and four derivatives (m, 5) at offsets h (m,) of the Taylor polynomial ``jet``
        (value and n derivatives at h = 0)."""
        n = jet.size - 1
        out = np.zeros((h.size, 5))
        for k in range(5):
            for j in range(k, n + 1):
                out[:, k] += jet[j] * h ** (j - k) / math.factorial(j - k)
        return out

    def _piece(self, piece, t: np.ndarray) -> np.ndarray:
        a, b, start, delta, ja, jb = piece
        out = np.zeros((t.size, 5))
        out[:, 0] = start
        if math.isfinite(a) and math.isfinite(b) and delta != 0.0:
            out += delta * _steps(t, a, b - a, 6)
        length = b - a
        blend = min(1.0, length / 3) if math.isfinite(length) else 1.0
        for jet, edge, sign in ((ja, a, 1.0), (jb, b, -1.0)):
            if jet is None:
                continue
            # weight 1 at the edge, 0 at blend seconds inside, C6. At the start edge it is the
            # step run backwards, S((a + blend - t) / blend), not 1 - S((t - a) / blend): that
            # rounds to 0 near the inner end, where its derivatives do not
            if sign > 0:
                w = _steps(-t, -(edge + blend), blend, 6) * _ALTERNATE
            else:
                w = _steps(t, edge - blend, blend, 6)
            # every time the weight or one of its derivatives is nonzero (a test of the value
            # alone dropped the blend's derivatives where the value had rounded to 0: the
            # yaw's derivatives 2-4 jumped to 0 there)
            near = (w != 0.0).any(axis=1)
            if near.any():
                diff = self._taylor(jet, t[near] - edge) - out[near]
                out[near] += jets.mul(w[near], diff)
        return out

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """The yaw and its four derivatives at times t (m,), shape (m, 5)."""
        t = np.asarray(t, dtype=float).ravel()
        out = np.zeros((t.size, 5))
        out[:, 0] = self.constant
        if not self.pieces:
            return out
        done = np.zeros(t.size, bool)
        for piece in self.pieces:
            inside = (t >= piece[0]) & (t <= piece[1])
            if inside.any():
                out[inside] = self._piece(piece, t[inside])
            done |= inside
        moving = ~done
        if moving.any():
            th = self._theta(t[moving], 4)
            ref = np.interp(t[moving], *self._nodes)
            th[:, 0] += 2 * math.pi * np.round((ref - th[:, 0]) / (2 * math.pi))
            out[moving] = th
        return out


class WaypointsReference(ReferenceBase):
    """Minimum-snap piecewise polynomials through waypoints (degree 9, C6 where flown through),
    at rest at both ends and at every ``stop``, timed from the speed, acceleration and jerk
    limits.

    The time of each leg starts from the rest-to-rest time its length needs under the limits,
    is refined by Richter, Bry and Roy's gradient of the snap cost (total time fixed), and the
    whole section between two stops is then scaled in time so that its peaks meet the limits.
    The path is checked after the fit: it stays within ``corridor`` of the polyline (its leg and
    the adjacent ones) or, without a corridor, within 5 % of the leg's length (at least 0.1 m)
    of it and outside the waypoints' bounding box by at most 10 % of the largest leg component
    along each axis; a leg that
    leaves it is subdivided (midpoints on the leg, up to 6 times) and, if that is not enough,
    flown straight (at rest at both ends).

    Parameters
    ----------
    points : (n, 3) array_like
        Waypoints [m] (consecutive repeats are merged into one stop).
    speed, accel, jerk : float
        Limits on the speed [m/s], on each axis's acceleration [m/s^2] and jerk [m/s^3].
    yaw : {"head-on", "fixed", "look-at"}
        ``head-on`` faces along the horizontal velocity, held below ``hold_speed`` [m/s]
        (see :class:`_HeadOnHold`); with no horizontal motion at all it holds ``yaw_value``.
    yaw_value : float
        [rad]
    look_at : (2,) array_like
        [m]
    start, hold : float
        Seconds of hover before and after [s].
    stop, straight : (n,) array_like of bool, optional
        Come to rest at waypoint k; fly the leg into waypoint k straight (at rest at both ends).
    corridor : float, optional
        Largest distance [m] of the path from its leg.
    yaw_rate, yaw_accel : float
        The head-on turns at slow stretches are timed for these [rad/s, rad/s^2].
    """

    def __init__(
        self,
        points,
        speed=1.0,
        accel=0.6,
        yaw="head-on",
        yaw_value=0.0,
        look_at=(0.0, 0.0),
        start=1.0,
        hold=2.0,
        *,
        jerk=1.0,
        stop=None,
        straight=None,
        corridor=None,
        yaw_rate=1.5,
        yaw_accel=3.0,
        hold_speed=None,
    ):
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise ConfigError("trajectory.points: expected at least two waypoints [x, y, z]")
        if not np.all(np.isfinite(pts)):
            raise ConfigError("trajectory.points: every coordinate must be finite")
        if yaw not in ("head-on", "fixed", "look-at"):
            raise ValueError(f"yaw: expected head-on, fixed or look-at, got {yaw!r}")
        n = len(pts)
        stops = np.zeros(n, bool) if stop is None else np.array(stop, dtype=bool)
        straights = np.zeros(n, bool) if straight is None else np.array(straight, dtype=bool)
        for k in np.flatnonzero(straights):
            stops[max(k - 1, 0)] = stops[k] = True
        keep = [0]
        for k in range(1, n):  # a repeated waypoint is a stop there
            if np.linalg.norm(pts[k] - pts[keep[-1]]) < 1e-9:
                stops[keep[-1]] |= True
            else:
                keep.append(k)
        if len(keep) < 2:
            raise ConfigError(
                'trajectory.points: every waypoint is the same point (a hover is type = "hover")'
            )
        self.points, stops = pts[keep], stops[keep]
        stops[0] = stops[-1] = True
        self.speed, self.accel, self.jerk = float(speed), float(accel), float(jerk)
        self.corridor = None if corridor is None else float(corridor)
        self.yaw, self.yaw_value, self.look_at = yaw, float(yaw_value), np.asarray(look_at, float)
        self.start, self.hold = float(start), float(hold)
        legs = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self._box = (self.points.min(axis=0), self.points.max(axis=0))
        # per axis, 10 % of the largest leg component along it (so at most 10 % of the longest
        # leg; and a climb of 2 m may overshoot by 0.2 m, not by 10 % of a 30 m cruise)
        self._overshoot = 0.1 * np.abs(np.diff(self.points, axis=0)).max(axis=0)
        # and no farther from the polyline than 5 % of the leg (at least 0.1 m)
        self._deviation = np.maximum(0.05 * legs, 0.1)
        lower = float(legs.sum()) / self.speed  # no allocation can be faster than this
        if self.start + lower + self.hold > MAX_DURATION:
            raise ConfigError(
                f"trajectory.points: the {legs.sum():.4g} m of legs take at least "
                f"{lower:.4g} s at trajectory.speed = {self.speed:g} m/s, longer than the "
                f"longest run ({MAX_DURATION:g} s)"
            )
        for _ in range(len(legs) + 1):
            bad = self._plan(stops)
            if not bad:
                break
            for leg in bad:  # fly these legs straight: at rest at both ends
                stops[leg] = stops[leg + 1] = True
        else:
            raise ConfigError("trajectory.corridor: internal: the plan did not converge")
        self.stops = stops
        self.t_knots = self.start + np.concatenate([[0.0], np.cumsum(self.durations)])
        self.waypoint_times = self.t_knots[np.concatenate([[0], np.flatnonzero(self._ends) + 1])]
        self.duration = float(self.t_knots[-1] + self.hold)
        if self.duration > MAX_DURATION:
            raise ConfigError(
                f"trajectory.points: the flight takes {self.duration:.4g} s, longer than the "
                f"longest run ({MAX_DURATION:g} s)"
            )
        self._yaw = None
        self._unwrap = None
        if yaw == "head-on":
            v_hold = max(0.05, 0.2 * self.speed) if hold_speed is None else float(hold_speed)
            self._yaw = _HeadOnHold(
                self._velocity, 0.0, self.duration, v_hold, yaw_rate, yaw_accel, self.yaw_value
            )
        elif yaw == "look-at":
            grid = _grid(0.0, self.duration)
            pos = self._position(grid)
            _refuse_look_at_on_path(grid, pos, self.look_at)
            self._unwrap = _Unwrap(grid, _look_at_yaw(pos, self.look_at)[:, 0])

    # --- planning -----------------------------------------------------------------------------
    def _leg_time(self, length: np.ndarray) -> np.ndarray:
        """Rest-to-rest time [s] of legs of these lengths [m] under the limits (smooth step)."""
        return np.maximum.reduce(
            [
                _KAPPA[1] * length / self.speed,
                np.sqrt(_KAPPA[2] * length / self.accel),
                np.cbrt(_KAPPA[3] * length / self.jerk),
            ]
        )

    @staticmethod
    def _dense(coef: np.ndarray, T: np.ndarray, order: int, k: int = 101) -> np.ndarray:
        """d^order p / dt^order at k points of each segment, shape (m, k, 3)."""
        tau = np.linspace(0.0, 1.0, k)
        P = np.polynomial.polynomial
        out = np.empty((T.size, k, coef.shape[1]))
        for i in range(T.size):
            out[i] = P.polyval(tau, P.polyder(coef[i].T, order)).T / T[i] ** order
        return out

    def _scale(self, coef: np.ndarray, T: np.ndarray) -> float:
        """The time factor that puts the section's peaks on its limits."""
        v = np.linalg.norm(self._dense(coef, T, 1), axis=2).max()
        a = np.abs(self._dense(coef, T, 2)).max()
        j = np.abs(self._dense(coef, T, 3)).max()
        # 0.1 % margin: the peaks between the 101 samples of a segment are a little higher
        return 1.001 * max(v / self.speed, math.sqrt(a / self.accel), math.cbrt(j / self.jerk))

    def _violations(self, coef, T, pts, leg_of) -> np.ndarray:
        """Segments (indices) whose path leaves the corridor (or deviation) or the box."""
        x = self._dense(coef, T, 0)
        bad = []
        P, n_legs = self.points, len(self.points) - 1
        for i in range(T.size):
            k = int(leg_of[i])
            # distance to the polyline near the leg (its own and the adjacent legs: a corner
            # is cut, not bulged)
            dist = np.min(
                [
                    _segment_distance(x[i], P[j], P[j + 1])
                    for j in range(max(0, k - 1), min(n_legs, k + 2))
                ],
                axis=0,
            ).max()
            if self.corridor is not None:
                worst = dist - self.corridor
            else:
                lo, hi = self._box
                box = (np.maximum(lo - x[i], x[i] - hi) - self._overshoot).max()
                worst = max(box, dist - self._deviation[k])
            if worst > 1e-7 * (1.0 + float(np.abs(x[i]).max())):
                bad.append(i)
        return np.array(bad, dtype=int)

    def _plan_section(self, i0: int, i1: int):
        """Waypoints i0..i1 (rest at both): coefficients, times, the leg of each segment, and the
        legs still outside the corridor (or box) after the subdivisions."""
        # a long leg is split evenly (points on the leg) into pieces that can each reach the
        # speed limit within the acceleration limit, so that it cruises instead of flying one
        # slow rest-to-rest smooth step
        cruise = 2.0 * self.speed**2 / self.accel
        pts, leg_of = [self.points[i0]], []
        for k in range(i0, i1):
            n = max(1, int(np.linalg.norm(self.points[k + 1] - self.points[k]) // cruise))
            for j in range(1, n + 1):
                pts.append(self.points[k] + j / n * (self.points[k + 1] - self.points[k]))
                leg_of.append(k)
        pts, leg_of = np.array(pts), np.array(leg_of)
        for attempt in range(7):
            T = self._leg_time(np.linalg.norm(np.diff(pts, axis=0), axis=1))
            T = _refine_times(pts, T)
            coef = _minsnap(pts, T)[0]
            T = T * self._scale(coef, T)
            bad = self._violations(coef, T, pts, leg_of)
            if bad.size == 0 or attempt == 6:
                break
            mids = 0.5 * (pts[bad] + pts[bad + 1])  # on the leg: both ends are
            pts = np.insert(pts, bad + 1, mids, axis=0)
            leg_of = np.insert(leg_of, bad + 1, leg_of[bad])
        return coef, T, leg_of, sorted(set(leg_of[bad].tolist()))

    def _plan(self, stops: np.ndarray) -> list[int]:
        """Plan every section between stops; the legs that still leave their corridor."""
        idx = np.flatnonzero(stops)
        coefs, Ts, legs, ends, bad = [], [], [], [], []
        for i0, i1 in zip(idx[:-1], idx[1:], strict=True):
            coef, T, leg_of, b = self._plan_section(int(i0), int(i1))
            coefs.append(coef)
            Ts.append(T)
            legs.append(leg_of)
            # True where a segment ends at a waypoint (not at an inserted point)
            ends.append(np.append(leg_of[1:] != leg_of[:-1], True))
            bad += b
        self.coef = np.concatenate(coefs)
        self.durations = np.concatenate(Ts)
        self.leg_of = np.concatenate(legs)
        self._ends = np.concatenate(ends)
        P = np.polynomial.polynomial
        self._dcoef = np.zeros((self.durations.size, 8, 3, 10))  # orders 0..7
        for i in range(self.durations.size):
            for order in range(8):
                d = P.polyder(self.coef[i].T, order).T if order else self.coef[i]
                self._dcoef[i, order, :, : d.shape[1]] = d
        return bad

    # --- evaluation ---------------------------------------------------------------------------
    def _position(self, t: np.ndarray, orders: int = 5) -> np.ndarray:
        """Position and ``orders - 1`` derivatives at times t (m,), shape (m, 3, orders);
        at rest before the first and after the last knot."""
        t = np.asarray(t, dtype=float).ravel()
        knots = self.t_knots
        tc = np.clip(t, knots[0], knots[-1])
        i = np.clip(np.searchsorted(knots, tc, side="right") - 1, 0, self.durations.size - 1)
        T = self.durations[i]
        tau = (tc - knots[i]) / T
        powers = tau[:, None] ** np.arange(10)
        # a sum over the last axis: the same bits for one time as for many
        out = (self._dcoef[i, :orders] * powers[:, None, None, :]).sum(axis=-1).transpose(0, 2, 1)
        out /= T[:, None, None] ** np.arange(orders)
        out[(t <= knots[0]) | (t >= knots[-1]), :, 1:] = 0.0
        return out

    def _velocity(self, t: np.ndarray, n: int = 4) -> np.ndarray:
        """Horizontal velocity and its n derivatives at times t (m,), shape (m, 2, n + 1)."""
        return self._position(t, n + 2)[:, 0:2, 1:]

    def sample(self, times) -> np.ndarray:
        """The reference at many times (m,), shape (m, 4, 5)."""
        t = np.clip(np.asarray(times, dtype=float).ravel(), 0.0, self.duration)
        out = np.zeros((t.size, 4, 5))
        out[:, 0:3] = self._position(t)
        if self.yaw == "head-on":
            out[:, 3] = self._yaw(t)
        elif self.yaw == "look-at":
            out[:, 3] = self._unwrap(t, _look_at_yaw(out[:, 0:3], self.look_at))
        else:
            out[:, 3, 0] = self.yaw_value
        return out


def _waypoints(cfg):
    if cfg.waypoint:
        pts = [w.position for w in cfg.waypoint]
        stop = [w.stop for w in cfg.waypoint]
        straight = [w.straight for w in cfg.waypoint]
    else:
        pts, stop, straight = cfg.points, None, None
    pts = np.array(pts, dtype=float).reshape(-1, 3)
    pts[:, 2] += cfg.altitude
    return WaypointsReference(
        pts,
        cfg.speed,
        cfg.accel,
        cfg.yaw,
        cfg.yaw_value,
        cfg.look_at,
        cfg.start,
        cfg.hold,
        jerk=cfg.jerk,
        stop=stop,
        straight=straight,
        corridor=cfg.corridor if cfg.corridor > 0 else None,
        yaw_rate=cfg.yaw_rate_max,
        yaw_accel=cfg.yaw_accel_max,
    )


_REFERENCES["waypoints"] = _waypoints


#: The knots of a CSV fit are never closer than this [s] (unless the samples are): the peaks and
#: limits are checked on a grid this fine, so finer structure could hide between its samples.
CSV_MIN_KNOT_SPACING = _DT_TABLE
#: A refinement round that shrinks the largest deviation by less than this factor has stalled
#: (a well-resolved smooth path gains 2^3 or more per halving of its knot spacing, noise and
#: jumps gain nothing); two stalled rounds in a row end the refinement.
_CSV_STALL_FACTOR = 1.5
#: At most this many refinement rounds (each halves the knot spacing where the fit misses:
#: 1 h down to 10 ms is 19 halvings).
_CSV_MAX_ROUNDS = 40
#: Fitted CSV files by (content hash, tolerance): a scenario builds its reference several times
#: when it loads and flies; the key is the file's bytes, so an edited file is fitted anew.
_CSV_FITS: dict = {}
_CSV_FITS_MAX = 8


def _upper_band(M, width: int) -> np.ndarray:
    """A symmetric sparse matrix in LAPACK upper banded storage, shape (width + 1, n)."""
    M = scipy.sparse.dia_array(M)
    ab = np.zeros((width + 1, M.shape[0]))
    for off, row in zip(M.offsets, M.data, strict=True):
        if 0 <= off <= width:
            ab[width - off, off:] = row[off:]
    return ab


def _rest_lsq(t: np.ndarray, Y: np.ndarray, idx: np.ndarray):
    """The least-squares degree-9 spline through the samples ``(t, Y)`` (n,), (n, c) with knots
    at the sample times ``t[idx]``, at rest at both ends (derivatives 1-4 zero: the first five
    and the last five B-spline coefficients equal). With a knot at every sample it is the
    interpolating spline. Returns the knot vector, the coefficients (m, c) and the residuals
    Y - fit (n, c)."""
    from scipy.interpolate import BSpline
    from scipy.linalg import LinAlgError, cho_solve_banded, cholesky_banded

    s = t[idx]
    n_iv = s.size - 1
    knots = np.concatenate([np.full(9, s[0]), s, np.full(9, s[-1])])
    m = n_iv + 9
    cols = np.arange(m)
    merge = scipy.sparse.csr_array(
        (np.ones(m), (cols, np.minimum(np.maximum(cols - 4, 0), n_iv))), shape=(m, n_iv + 1)
    )
    A = scipy.sparse.csr_array(BSpline.design_matrix(t, knots, 9) @ merge)
    # knots at samples: the interpolation at the knots is well posed (Schoenberg-Whitney), so
    # A has full column rank and its normal matrix is positive definite
    try:
        chol = cholesky_banded(_upper_band(A.T @ A, 9))
    except LinAlgError:
        return None
    coef = cho_solve_banded((chol, False), A.T @ Y)
    # one step of refinement: the normal equations lose half the digits, this wins them back
    coef += cho_solve_banded((chol, False), A.T @ (Y - A @ coef))
    return knots, merge @ coef, Y - A @ coef


def _fit_rest_spline(t, Y, tolerance, columns, units):
    """Degree-9 splines at rest at both ends within ``tolerance`` of every sample, with the
    fewest knots the refinement finds: from one interval, every interval holding a sample the
    fit misses by more than the tolerance is halved (at the sample nearest its midpoint, no
    closer than :data:`CSV_MIN_KNOT_SPACING` to its ends) until every sample is within it.

    Returns the knot vector, the coefficients (m, c) and the residuals (n, c).

    Raises
    ------
    ConfigError
        ``trajectory.tolerance``: the refinement stalled or reached the knot spacing limit with
        samples still missed; names the column, the deviation and the time span.
    """
    n = t.size
    idx = np.array([0, n - 1])
    best, stalled, fit = np.inf, 0, None
    for _ in range(_CSV_MAX_ROUNDS):
        fit = _rest_lsq(t, Y, idx)
        if fit is None:
            break
        resid = np.abs(fit[2])
        worst = resid.max(axis=1)
        if not np.all(np.isfinite(worst)):
            break
        bad = worst > tolerance
        if not bad.any():
            return fit
        dev = float(worst.max())
        stalled = stalled + 1 if dev > best / _CSV_STALL_FACTOR else 0
        best = min(best, dev)
        s = t[idx]
        iv = np.unique(np.clip(np.searchsorted(s, t[bad], side="right") - 1, 0, s.size - 2))
        if stalled >= 2:
            # no fit follows it (a jump, noise above the tolerance): only narrow the knots about
            # the worst sample, so that the message names a short span
            w = int(
                np.clip(np.searchsorted(s, t[np.argmax(worst)], side="right") - 1, 0, s.size - 2)
            )
            iv = iv[np.abs(iv - w) <= 1]
        a, b = idx[iv], idx[iv + 1]
        k = np.clip(np.searchsorted(t, 0.5 * (t[a] + t[b])), a + 1, np.maximum(b - 1, a + 1))
        ok = (
            (b - a >= 2)
            & (t[k] - t[a] >= CSV_MIN_KNOT_SPACING * (1 - 1e-9))
            & (t[b] - t[k] >= CSV_MIN_KNOT_SPACING * (1 - 1e-9))
        )
        if not ok.any():
            break
        idx = np.union1d(idx, k[ok])
    else:
        fit = _rest_lsq(t, Y, idx) if fit is not None else None
    if fit is None or not np.all(np.isfinite(fit[2])):
        raise ConfigError(
            "trajectory.file: the least-squares fit of the path failed (a singular or "
            "non-finite system); resample the path"
        )
    resid = np.abs(fit[2])
    j, col = np.unravel_index(int(np.argmax(resid)), resid.shape)
    # the span: the run of consecutive missed samples around the worst one
    missed = resid.max(axis=1) > tolerance
    lo, hi = j, j
    while lo > 0 and missed[lo - 1]:
        lo -= 1
    while hi < n - 1 and missed[hi + 1]:
        hi += 1
    raise ConfigError(
        f"trajectory.tolerance: the fitted path misses the samples of {columns[col]} by up to "
        f"{resid[j, col]:.3g} {units[col]} at t = {t[lo]:.3f}-{t[hi]:.3f} s, more than the "
        f"tolerance {tolerance:g} (the path changes there faster than a smooth fit follows: a "
        "jump, or noise above the tolerance); raise trajectory.tolerance or resample the path"
    )


class CsvReference(ReferenceBase):
    """Time-stamped positions (and optionally yaw) from a CSV file, fitted to C4.

    Columns ``t`` [s], ``x``, ``y``, ``z`` [m] and optionally ``psi`` [rad] (a header row names
    them; a UTF-8 byte-order mark and ``#`` comment lines are accepted; ``psi`` is unwrapped, a
    step of more than pi between rows taken as a wrap). The columns are fitted, not
    interpolated: least-squares degree-9 splines at rest at both ends (derivatives 1-4 zero, so
    C4 where they join the hover before and after) with knots chosen by the data
    (:func:`_fit_rest_spline`), within ``tolerance`` [m for x, y, z; rad for psi] of every
    sample. Interpolating a densely logged path would turn the rounding of its values into
    huge 4th derivatives (1e-9 m of rounding at 1 kHz is 1e3 m/s^4). The four derivatives the
    loops need are exact for the fitted curve. Without a ``psi`` column the yaw is
    ``yaw_value``.

    Attributes
    ----------
    deviation : dict
        Per fitted column (``x``, ``y``, ``z``, ``psi``): ``{"value", "t", "unit"}``, the largest
        |fit - sample| and the time of that sample [s].
    tolerance : float
    n_samples, n_knots : int
        Rows of the file and distinct knots of the fit.
    """

    def __init__(
        self, path, tolerance: float, yaw_value: float = 0.0, field: str = "trajectory.file"
    ):
        import hashlib

        if not (math.isfinite(tolerance) and tolerance > 0):
            raise ConfigError(f"trajectory.tolerance: must be > 0 (m and rad), got {tolerance}")
        try:
            raw = open(path, "rb").read()
            text = raw.decode("utf-8-sig")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{field}: cannot read {str(path)!r} ({exc})") from None
        key = (hashlib.sha256(raw).hexdigest(), float(tolerance))
        fitted = _CSV_FITS.get(key)
        if fitted is None:
            fitted = self._fit(text, path, float(tolerance), field)
            while len(_CSV_FITS) >= _CSV_FITS_MAX:
                _CSV_FITS.pop(next(iter(_CSV_FITS)))
            _CSV_FITS[key] = fitted
        self.t0, self.duration = fitted["t0"], fitted["duration"]
        self.deviation = {k: dict(v) for k, v in fitted["deviation"].items()}
        self.n_samples, self.n_knots = fitted["n_samples"], fitted["n_knots"]
        self.tolerance = float(tolerance)
        self._splines = fitted["splines"]
        self.yaw_value = float(yaw_value)

    @staticmethod
    def _fit(text: str, path, tolerance: float, field: str) -> dict:
        import io

        from scipy.interpolate import BSpline

        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        if len(lines) < 2:
            raise ConfigError(
                f"{field}: {str(path)!r} has no data rows (expected a header t,x,y,z[,psi] "
                "and at least 6 rows)"
            )
        names = [h.strip().strip('"').strip() for h in lines[0].split(",")]
        if len(names) < 4:
            raise ConfigError(
                f"{field}: {str(path)!r} has {len(names)} column(s) {names}: expected "
                "comma-separated t, x, y, z[, psi]"
            )
        for col in ("t", "x", "y", "z"):
            if col not in names:
                raise ConfigError(f"{field}: needs columns t, x, y, z (found {names})")
        try:  # np.loadtxt: 200,000 rows in a quarter of a second
            data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
        except ValueError as exc:  # a row with another number of columns, or not a number
            detail = " ".join(str(exc).split())
            raise ConfigError(
                f"{field}: {str(path)!r} is not comma-separated rows of numbers ({detail})"
            ) from None
        if data.shape[1] != len(names):
            raise ConfigError(
                f"{field}: {str(path)!r} is not comma-separated rows ({data.shape[1]} values a "
                f"row under a header of {len(names)} columns {names})"
            )
        t = data[:, names.index("t")]
        if t.size < 6 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ConfigError(f"{field}: t must be at least 6 increasing finite times")
        if t[-1] > MAX_DURATION or t[-1] - t[0] > MAX_DURATION:
            raise ConfigError(
                f"{field}: its times run to {t[-1]:.4g} s, longer than the longest run "
                f"({MAX_DURATION:g} s)"
            )
        cols = ["x", "y", "z"] + (["psi"] if "psi" in names else [])
        Y = data[:, [names.index(c) for c in cols]]
        for j, col in enumerate(cols):
            if not np.all(np.isfinite(Y[:, j])):
                raise ConfigError(f"{field}: column {col} has non-finite values")
        if "psi" in cols:
            Y[:, 3] = np.unwrap(Y[:, 3])
        # fitted about the first row: the normal equations then carry the motion, not the offset
        origin = Y[0].copy()
        units = ["m", "m", "m", "rad"]
        knots, coef, resid = _fit_rest_spline(t, Y - origin, tolerance, cols, units)
        splines = []
        for j in range(len(cols)):
            sp = BSpline(knots, coef[:, j] + origin[j], 9)
            splines.append([sp.derivative(k) if k else sp for k in range(5)])
        absr = np.abs(resid)
        worst = np.argmax(absr, axis=0)
        deviation = {
            col: {"value": float(absr[worst[j], j]), "t": float(t[worst[j]]), "unit": units[j]}
            for j, col in enumerate(cols)
        }
        return {
            "t0": float(t[0]),
            "duration": float(t[-1]),
            "splines": splines,
            "deviation": deviation,
            "n_samples": int(t.size),
            "n_knots": int(np.unique(knots).size),
        }

    def sample(self, times) -> np.ndarray:
        t = np.clip(np.asarray(times, dtype=float).ravel(), self.t0, self.duration)
        out = np.zeros((t.size, 4, 5))
        out[:, 3, 0] = self.yaw_value
        moving = (t > self.t0) & (t < self.duration)
        for row, derivs in enumerate(self._splines):
            for k, d in enumerate(derivs):
                out[:, row, k] = d(t) if k == 0 else np.where(moving, d(t), 0.0)
        return out


def _csv(cfg):
    return CsvReference(cfg.file, cfg.tolerance, cfg.yaw_value)


_REFERENCES["csv"] = _csv


def reference_peaks(reference, t_end: float | None = None, dt: float = _DT_TABLE) -> dict:
    """Peaks of a reference sampled every ``dt`` [s] over [0, t_end] (its duration by default).

    Returns
    -------
    dict
        ``speed`` [m/s] (3-D), ``horizontal_speed`` [m/s], ``accel`` [m/s^2] (largest axis),
        ``accel_norm`` [m/s^2], ``jerk`` [m/s^3] (largest axis), ``yaw_rate`` [rad/s],
        ``yaw_accel`` [rad/s^2], each a (value, time [s]) pair, and ``finite`` (bool, with
        ``first_non_finite`` [s] or None).
    """
    t_end = float(reference.duration) if t_end is None else float(t_end)
    ts = np.arange(0.0, t_end + dt / 2, dt) if t_end > 0 else np.array([0.0])
    R = np.concatenate(
        [sample_reference(reference, ts[i : i + 20000]) for i in range(0, ts.size, 20000)]
    )  # in blocks: an hour is 360k samples
    finite = np.isfinite(R).all(axis=(1, 2))

    def peak(values):
        values = np.where(finite, values, 0.0)
        k = int(np.argmax(values))
        return float(values[k]), float(ts[k])

    return {
        "speed": peak(np.linalg.norm(R[:, 0:3, 1], axis=1)),
        "horizontal_speed": peak(np.hypot(R[:, 0, 1], R[:, 1, 1])),
        "accel": peak(np.abs(R[:, 0:3, 2]).max(axis=1)),
        "accel_norm": peak(np.linalg.norm(R[:, 0:3, 2], axis=1)),
        "jerk": peak(np.abs(R[:, 0:3, 3]).max(axis=1)),
        "yaw_rate": peak(np.abs(R[:, 3, 1])),
        "yaw_accel": peak(np.abs(R[:, 3, 2])),
        "finite": bool(finite.all()),
        "first_non_finite": None if finite.all() else float(ts[np.argmin(finite)]),
    }


def sample_reference(reference, ts: np.ndarray) -> np.ndarray:
    if isinstance(reference, ReferenceBase):
        return np.asarray(reference.sample(ts), dtype=float).reshape(-1, 4, 5)
    # a user's reference: each sample a (4, 5) array (named otherwise, with its time)
    return np.array([reference_value(reference, float(t), finite=False) for t in ts]).reshape(
        -1, 4, 5
    )


#: Per trajectory type, the settings that bound each peak: (peak, limit attribute or None,
#: the setting a too-large peak is fixed with).
_LIMITS = {
    "circle": [
        ("horizontal_speed", "speed", "trajectory.speed"),
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
    "lemniscate": [
        ("horizontal_speed", "speed", "trajectory.speed"),
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
    "waypoints": [
        ("speed", "speed", "trajectory.speed"),
        ("accel", "accel", "trajectory.accel"),
        ("jerk", "jerk", "trajectory.jerk"),
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
    "csv": [
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
}
_LIMITS["helix"] = _LIMITS["circle"]
_UNITS = {"speed": "m/s", "accel": "m/s^2", "jerk": "m/s^3"}
#: What slows each type down (named in the messages).
SLOWER = {
    "square": "a longer trajectory.leg_time",
    "hover": "",
    "circle": "a lower trajectory.speed or a larger trajectory.radius",
    "helix": "a lower trajectory.speed or a larger trajectory.radius",
    "lemniscate": "a longer trajectory.period or a lower trajectory.speed",
    "lemniscate-speed": "a lower trajectory.speed or a larger trajectory.width and height",
    "waypoints": "a lower trajectory.accel",
    "csv": "slower motion in trajectory.file",
}


def _breakpoints(reference) -> np.ndarray:
    """Times [s] where a built-in reference joins pieces whose 5th derivatives differ (C4
    there, by construction): the knots of the waypoints, the ends of the speed ramps, the ends
    of a CSV, the legs and turns of the square."""
    pts = [0.0, float(reference.duration)]
    for name in ("t_knots", "t_legs"):
        pts += list(np.ravel(getattr(reference, name, [])))
    prof = getattr(reference, "profile", None)
    if prof is not None:
        pts += [prof.start, prof.start + prof.ramp, prof.t_down, prof.end]
    cfg = getattr(reference, "cfg", None)
    if hasattr(reference, "t_legs") and cfg is not None:
        pts += [t + cfg.leg_time for t in reference.t_legs]
        pts += [t + cfg.leg_time + cfg.turn_time for t in reference.t_legs]
    if hasattr(reference, "t0"):
        pts.append(float(reference.t0))
    yaw = getattr(reference, "_yaw", None)
    for piece in getattr(yaw, "pieces", []):
        pts += [piece[0], piece[1]]
    return np.array([p for p in pts if np.isfinite(p)])


def _check_times(reference, n: int = 41) -> np.ndarray:
    """The times of ``check_reference``: n evenly spaced, each moved at least 5 ms away from a
    breakpoint, where finite differences of a C4 reference see the jump of its 5th derivative
    as an O(h) error (the joins are checked by :func:`_check_joins` instead)."""
    times = np.linspace(0.0, max(float(reference.duration), 1.0), n)
    breaks = _breakpoints(reference)
    if breaks.size:
        for _ in range(4):
            near = np.abs(times[:, None] - breaks[None, :]).min(axis=1) < 5e-3
            if not near.any():
                break
            times[near] += 7e-3
    return times


def _check_joins(reference, cfg) -> None:
    """The value and four derivatives agree on both sides of every breakpoint (C4 across)."""
    breaks = _breakpoints(reference)
    if not breaks.size:
        return

    def jump(eps):
        left, right = (
            sample_reference(reference, breaks - eps),
            sample_reference(reference, breaks + eps),
        )
        return np.abs(right - left), np.abs(np.concatenate([left, right])).max(axis=0)

    near, scale = jump(1e-7)
    wide, _ = jump(1e-6)
    # a continuous derivative changes 10 x less over 2e-7 s than over 2e-6 s; a jump does not
    bad = np.argwhere((near > 1e-7 * (scale + 1.0)) & (near > 0.5 * wide))
    if bad.size:
        k, row, col = bad[0]
        raise ConfigError(
            f"trajectory: the {cfg.type} reference is not C4 at t = {breaks[k]:.3f} s (row "
            f"{'xyz'[row] if row < 3 else 'psi'}, derivative {col} jumps by {near[k, row, col]:.3g}"
            "; a bug: please report this mission)"
        )


def _check_failure(reference, cfg, times: np.ndarray, problems: str) -> str:
    """One line for a reference that fails :func:`tiltrotor.interfaces.check_reference`: the
    span of check times where its derivatives disagree with its differences (measured as the
    check does), the row and the largest disagreement, and what to change."""
    import inspect

    from ..interfaces import _time_derivative, check_reference

    rtol = inspect.signature(check_reference).parameters["rtol"].default
    R = sample_reference(reference, times)
    finite = np.isfinite(R).all(axis=(1, 2))
    err = np.zeros((times.size, 4))
    for i in np.flatnonzero(finite):
        D = np.asarray(_time_derivative(reference, float(times[i])), dtype=float)
        err[i] = np.abs(D[:, :4] - R[i, :, 1:]).max(axis=1)
    err[~np.isfinite(err)] = np.inf
    scale = np.maximum(np.abs(R[finite][:, :, 1:]).max(axis=(0, 2)), 1e-3) if finite.any() else 1
    bad = err > rtol * scale
    if not bad.any():  # not the derivatives (not finite, not repeatable): the check's first problem
        clauses = problems.split("; ")
        more = f" (and {len(clauses) - 1} more)" if len(clauses) > 1 else ""
        return f"trajectory: the {cfg.type} reference fails its check: {clauses[0]}{more}"
    rows = np.flatnonzero(bad.any(axis=1))
    i, row = np.unravel_index(int(np.argmax(np.where(bad, err / scale, 0.0))), err.shape)
    span = f"t = {times[rows[0]]:.3f}-{times[rows[-1]]:.3f} s"
    if rows.size == 1:
        span = f"t = {times[rows[0]]:.3f} s"
    what = (
        f"(row {('x', 'y', 'z', 'psi')[row]}: |d/dt column k - column k+1| up to "
        f"{err[i, row]:.3g}, at {bad.any(axis=1).sum()} of {times.size} check times)"
    )
    if cfg.type == "csv":
        return (
            f"trajectory.tolerance: the fitted path's derivatives are not consistent at {span} "
            f"{what}; raise trajectory.tolerance (a smoother fit) or resample the path"
        )
    slower = SLOWER.get(cfg.type, "")
    return (
        f"trajectory: the {cfg.type} reference's derivatives are not consistent at {span} "
        f"{what}{'; try ' + slower if slower else ''}"
    )


def check_limits(reference, cfg, peaks: dict | None = None) -> dict:
    """Check a built-in reference when its scenario loads: finite everywhere (sampled every
    10 ms), C4-consistent (:func:`tiltrotor.interfaces.check_reference`) and within the limits
    its trajectory table sets (speed, acceleration, jerk, yaw rate and yaw acceleration, by
    type). Returns the peaks (:func:`reference_peaks`).

    Raises
    ------
    ConfigError
        One line naming the setting: the first limit exceeded, or the reference not finite.
    """
    from ..interfaces import ConformanceError, check_reference

    peaks = reference_peaks(reference) if peaks is None else peaks
    if not peaks["finite"]:
        raise ConfigError(
            f"trajectory: the {cfg.type} reference is not finite at "
            f"t = {peaks['first_non_finite']:.3f} s (a bug: please report this mission)"
        )
    times = _check_times(reference)
    try:
        check_reference(reference, times=times)
    except ConformanceError as exc:
        raise ConfigError(_check_failure(reference, cfg, times, str(exc))) from None
    _check_joins(reference, cfg)
    for peak, attr, setting in _LIMITS.get(cfg.type, []):
        limit = getattr(cfg, attr, 0.0)
        if cfg.type == "lemniscate" and attr == "speed" and not limit > 0:
            continue  # timed by its period
        value, when = peaks[peak]
        if limit > 0 and value > limit * (1 + 1e-6) + 1e-9:
            unit = _UNITS.get(attr, "rad/s" if peak == "yaw_rate" else "rad/s^2")
            where = ""
            if peak.startswith("yaw") and getattr(cfg, "yaw", "") == "look-at":
                where = " (the look-at point trajectory.look_at is passed too closely)"
            elif peak.startswith("yaw") and getattr(cfg, "yaw", "") == "head-on":
                remedy = {
                    "waypoints": "slow down (trajectory.speed), or stop at that point",
                    "circle": "a larger trajectory.radius or a lower trajectory.speed",
                    "helix": "a larger trajectory.radius or a lower trajectory.speed",
                    "lemniscate": "a larger trajectory.width and height, or a slower "
                    "trajectory.speed or longer trajectory.period",
                }.get(cfg.type, "a slower reference")
                where = f" (the path turns too sharply there: {remedy})"
            raise ConfigError(
                f"{setting}: the reference reaches {value:.3g} {unit} at t = {when:.2f} s, "
                f"above the limit {limit:g} {unit}{where}"
            )
    return peaks
