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

import functools
import math

import numpy as np

from .._config import ConfigError
from ..control.shaping import (
    SMOOTH_STEP,
    jet_table,
    peak_derivatives,
    smooth_step,
    smooth_step_jets,
    step_polynomial,
)
from . import jets

#: Longest run [s] (and longest reference that is built): one hour.
MAX_DURATION = 3600.0
#: Sampling step of the unwrapping tables and of the limit checks [s].
DT_TABLE = 0.01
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


#: The yaw's holds and blends use the C6 step: the 5th derivative of the reference stays
#: continuous there too, so finite differences of the 4th (``check_reference``) see no jump.
#: Its jet table and its peaks max |d^k S6 / d tau^k|, k = 0..4.
C6_TABLE = jet_table(step_polynomial(6))
KAPPA6 = peak_derivatives(step_polynomial(6))


#: (-1)^k, k = 0..4: the derivatives of f(-t) from those of f
ALTERNATE = (-1.0) ** np.arange(5)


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
        """``__call__`` at every time at once (same terms, added in the same order); a new
        array each call, computed once per process for the same configuration and times
        (:func:`_square_samples`)."""
        t = np.asarray(times, dtype=float)
        return _square_samples(self.cfg, t.shape, t.tobytes()).copy()

    def _computed(self, t: np.ndarray) -> np.ndarray:
        """The reference at the times ``t`` [s], computed: (t.size, 4, 5)."""
        c = self.cfg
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
                    delta[None, :, None] * smooth_step_jets(t[running], t0, c.leg_time)[:, None, :]
                )
        t0 = self.t_legs[0]
        done = t >= t0 + c.leg_time
        running = ~done & (t > t0)
        out[done, 2, 0] = c.climb
        if running.any():
            out[running, 2] = c.climb * smooth_step_jets(t[running], t0, c.leg_time)
        out[:, 2, 0] += c.altitude
        turning = np.ones(t.size, dtype=bool)
        for k in range(3):
            t_turn = self.t_legs[k] + c.leg_time
            turning &= t > t_turn
            done = turning & (t >= t_turn + c.turn_time)
            running = turning & ~done
            out[done, 3, 0] += math.pi / 2
            if running.any():
                out[running, 3] += (math.pi / 2) * smooth_step_jets(t[running], t_turn, c.turn_time)
        return out


#: Reference blocks kept per process by :func:`_square_samples`: a 50 s flight's compiled
#: loop asks for three (up to 2048 steps, 330 kB each), the scenario's checks for a few more.
SQUARE_CACHE = 16


@functools.lru_cache(maxsize=SQUARE_CACHE)
def _square_samples(cfg, shape: tuple, times: bytes) -> np.ndarray:
    """The square of ``cfg`` at the times ``times`` (float64 bytes of that shape), a read-only
    array: every flight of a campaign on the paper's square asks for the same blocks (4 ms
    each). Keyed by the configuration (a frozen dataclass) and the exact times."""
    t = np.frombuffer(times, dtype=float).reshape(shape)
    out = SquareReference(cfg)._computed(t)
    out.flags.writeable = False
    return out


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
        up, down = (
            smooth_step_jets(t, t0, T, per_time=True)[:, :4] for t0 in (self.start, self.t_down)
        )
        out[:, 1:] = v * (up - down)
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


class Unwrap:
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


def time_grid(t0: float, t1: float) -> np.ndarray:
    n = max(2, int(math.ceil((t1 - t0) / DT_TABLE)) + 1)
    return np.linspace(t0, t1, n)


def look_at_yaw(position: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Jets (m, 5) of the yaw facing ``point`` (2,) from positions (m, 3, 5)."""
    dx, dy = -position[:, 0], -position[:, 1]
    dx[:, 0] += point[0]
    dy[:, 0] += point[1]
    return jets.atan2(dy, dx)


def refuse_look_at_on_path(times, position, point) -> None:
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
            grid = time_grid(0.0, self.duration)
            raw = self._raw(grid)
            if yaw == "look-at":
                refuse_look_at_on_path(grid, raw, self.look_at)
            self._unwrap = Unwrap(grid, raw[:, 3, 0])

    def _raw(self, t: np.ndarray) -> np.ndarray:
        """Position jets and the yaw on atan2's principal branch, shape (m, 4, 5)."""
        s = self.profile.jets(t)
        out = np.zeros((t.size, 4, 5))
        out[:, 0:3] = jets.compose(self.path.jets(s[:, 0], 4), s[:, None, :])
        if self.yaw == "head-on":
            tangent = self.path.jets(s[:, 0], 5)[:, :, 1:]  # dp/ds and four s-derivatives
            out[:, 3] = jets.compose(jets.atan2(tangent[:, 1], tangent[:, 0]), s)
        elif self.yaw == "look-at":
            out[:, 3] = look_at_yaw(out[:, 0:3], self.look_at)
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


def circle_reference(cfg):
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


def lemniscate_reference(cfg):
    path = Lemniscate((cfg.center[0], cfg.center[1], cfg.altitude), cfg.width, cfg.height)
    prof = SpeedProfile(cfg.laps * 2 * math.pi, lemniscate_rate(cfg), cfg.ramp, cfg.start)
    return PathReference(path, prof, cfg.yaw, cfg.yaw_value, cfg.look_at, cfg.hold)
