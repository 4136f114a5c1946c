"""Smooth references with the derivatives the loops need.

Flight references follow :class:`tiltrotor.interfaces.Reference`: ``ref(t)`` -> (4, 5), rows x, y,
z [m] and psi [rad], columns the value and its four time derivatives, and ``ref.duration`` [s].
The built-ins (chosen by ``[trajectory] type`` through :func:`make_reference`) are the paper's
``square``, ``hover``, and paths flown rest to rest with a C4 speed profile: ``circle``,
``helix`` and ``lemniscate``. Their yaw is ``head-on`` (along the path tangent, as the paper),
``fixed`` or ``look-at`` a point, with exact derivatives from :mod:`tiltrotor.sim.jets`.
"""

from __future__ import annotations

import math

import numpy as np

from ..control.shaping import _S, smooth_step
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
    "make_reference",
]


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


class ReferenceBase:
    """Helpers shared by the built-in references (a user's reference needs only ``__call__`` and
    ``duration``)."""

    duration: float = 0.0

    def sample(self, times) -> np.ndarray:
        """The reference at many times at once, shape (m, 4, 5) (what the compiled loop needs
        per chunk); a loop over ``__call__`` unless a subclass has a vectorised form."""
        return np.array([self(float(t)) for t in np.asarray(times, dtype=float)])

    def planar(self, t: float) -> np.ndarray:
        """[x, dx, d2x], [y, dy, d2y] at t, shape (2, 3)."""
        return self(t)[0:2, 0:3]

    # yaw helpers of the references that have yaw, yaw_value, look_at, _position_jet, _yaw_jet
    def _fixed_or_look_at(self, t: float) -> np.ndarray:
        if self.yaw == "fixed":
            out = np.zeros(5)
            out[0] = self.yaw_value
            return out
        p = self._position_jet(t)
        dx, dy = -p[0], -p[1]
        dx[0] += self.look_at[0]
        dy[0] += self.look_at[1]
        return jets.atan2(dy, dx)

    def _init_yaw_table(self, dt: float = 0.01) -> None:
        """The yaw must be continuous: a table of the unwrapped yaw picks atan2's branch."""
        self._dt_tab = dt
        n_tab = max(2, int(np.ceil(self.duration / dt)) + 1)
        raw = [self._yaw_jet(min(k * dt, self.duration))[0] for k in range(n_tab)]
        self._yaw_tab = np.unwrap(raw)

    def _unwrapped_yaw(self, t: float) -> np.ndarray:
        yaw = self._yaw_jet(t)
        k = min(int(round(t / self._dt_tab)), self._yaw_tab.size - 1)
        yaw[0] += 2 * math.pi * round((self._yaw_tab[k] - yaw[0]) / (2 * math.pi))
        return yaw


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
    from ..control.shaping import _C, _POW

    tau = (t - t0) / duration
    return ((tau[:, None] ** _POW) @ _C.T) / duration ** np.arange(5)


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
_I = _S.integ()
_I_END = float(_I(1.0))  # = 0.5


class SpeedProfile:
    """Rest-to-rest progress s(t) along a path of length ``length``.

    The speed rises from 0 to ``speed`` over ``ramp`` seconds (C4 smooth step) from ``start``,
    cruises, and falls back to 0 so that the path ends at rest. ``jet(t)`` returns s and its four
    time derivatives (s in the path's own unit: m for circles, rad for the lemniscate).
    """

    def __init__(self, length: float, speed: float, ramp: float, start: float = 0.0):
        if not (length > 0 and speed > 0 and ramp > 0):
            raise ValueError("length, speed and ramp must be positive")
        self.length, self.speed, self.ramp, self.start = length, speed, ramp, start
        self.t_down = start + length / speed  # the ramp-down starts here
        self.end = self.t_down + ramp

    def _integral(self, t: float, t0: float) -> float:
        tau = (t - t0) / self.ramp
        if tau <= 0:
            return 0.0
        if tau >= 1:
            return _I_END + (tau - 1.0)
        return float(_I(tau))

    def jet(self, t: float) -> np.ndarray:
        v, T = self.speed, self.ramp
        out = np.zeros(5)
        out[0] = v * T * (self._integral(t, self.start) - self._integral(t, self.t_down))
        out[1:] = v * (smooth_step(t, self.start, T, 4) - smooth_step(t, self.t_down, T, 4))
        return out


class Circle:
    """Circle of ``radius`` [m] about ``center`` (x, y, z) [m], flown counter-clockwise
    (``direction`` = 1) or clockwise (-1) from the angle ``phase`` [rad]; ``climb`` [m] per lap
    makes it a helix. ``jet(s, n)`` -> (3, n+1): position and its derivatives in arc length s."""

    def __init__(self, center, radius, phase=0.0, direction=1, climb=0.0):
        self.c = np.asarray(center, dtype=float)
        self.r, self.phase, self.sigma = float(radius), float(phase), float(direction)
        self.climb_per_m = float(climb) / (2 * math.pi * self.r)

    def jet(self, s: float, n: int = 5) -> np.ndarray:
        a = self.phase + self.sigma * s / self.r
        w = self.sigma / self.r
        out = np.zeros((3, n + 1))
        for k in range(n + 1):  # d^k/ds^k of r cos(a), r sin(a) with da/ds = w
            out[0, k] = self.r * w**k * math.cos(a + k * math.pi / 2)
            out[1, k] = self.r * w**k * math.sin(a + k * math.pi / 2)
        out[0, 0] += self.c[0]
        out[1, 0] += self.c[1]
        out[2, 0] = self.c[2] + self.climb_per_m * s
        if n >= 1:
            out[2, 1] = self.climb_per_m
        return out


class Lemniscate:
    """Figure eight (lemniscate of Gerono) of ``width`` x ``height`` [m] about ``center``:
    x = (w/2) sin(s), y = (h/2) sin(2 s), s in rad. ``jet(s, n)`` as :class:`Circle`."""

    def __init__(self, center, width, height):
        self.c = np.asarray(center, dtype=float)
        self.a, self.b = width / 2.0, height / 2.0

    def jet(self, s: float, n: int = 5) -> np.ndarray:
        out = np.zeros((3, n + 1))
        for k in range(n + 1):
            out[0, k] = self.a * math.sin(s + k * math.pi / 2)
            out[1, k] = self.b * 2.0**k * math.sin(2 * s + k * math.pi / 2)
        out[:, 0] += self.c
        return out


class PathReference(ReferenceBase):
    """A path p(s) flown with a speed profile s(t), and a yaw mode.

    Parameters
    ----------
    path : object with ``jet(s, n)`` -> (3, n+1)
    profile : SpeedProfile
    yaw : {"head-on", "fixed", "look-at"}
        ``head-on`` faces along the path tangent (defined at rest too, unlike the velocity).
    yaw_value : float
        The yaw of ``fixed`` [rad].
    look_at : (2,) array_like
        The point that ``look-at`` faces [m].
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
        self._init_yaw_table()

    def _position_jet(self, t: float) -> np.ndarray:
        s = self.profile.jet(t)
        return jets.compose(self.path.jet(s[0], 4), s)

    def _yaw_jet(self, t: float) -> np.ndarray:
        if self.yaw != "head-on":
            return self._fixed_or_look_at(t)
        s = self.profile.jet(t)
        tangent = self.path.jet(s[0], 5)[:, 1:]  # dp/ds and its four s-derivatives
        return jets.compose(jets.atan2(tangent[1], tangent[0]), s)

    def __call__(self, t: float) -> np.ndarray:
        t = min(max(float(t), 0.0), self.duration)
        out = np.zeros((4, 5))
        out[0:3] = self._position_jet(t)
        out[3] = self._unwrapped_yaw(t)
        return out


def _circle(cfg):
    center = (cfg.center[0], cfg.center[1], cfg.altitude)
    path = Circle(center, cfg.radius, cfg.phase, cfg.direction, getattr(cfg, "climb", 0.0))
    prof = SpeedProfile(cfg.laps * 2 * math.pi * cfg.radius, cfg.speed, cfg.ramp, cfg.start)
    return PathReference(path, prof, cfg.yaw, cfg.yaw_value, cfg.look_at, cfg.hold)


def _lemniscate(cfg):
    path = Lemniscate((cfg.center[0], cfg.center[1], cfg.altitude), cfg.width, cfg.height)
    prof = SpeedProfile(cfg.laps * 2 * math.pi, 2 * math.pi / cfg.period, cfg.ramp, cfg.start)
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


def _minsnap_axis(points: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """Minimum-snap degree-9 polynomials through ``points`` (m+1,) with segment ``durations``
    (m,): C4 at the interior waypoints, at rest (derivatives 1-4 zero) at both ends, minimising
    the integral of the squared 4th derivative. Returns the coefficients (m, 10) in the
    normalised time tau = (t - t_i) / T_i of each segment (powers 0..9)."""
    m = durations.size
    n = 10 * m
    k = np.arange(10)

    def deriv_row(order: int, tau: float, T: float) -> np.ndarray:
        # d^order/dt^order of sum c_k tau^k at tau
        row = np.zeros(10)
        for j in range(order, 10):
            row[j] = math.perm(j, order) * tau ** (j - order) / T**order
        return row

    A, b = [], []
    for i, T in enumerate(durations):
        for tau, value in ((0.0, points[i]), (1.0, points[i + 1])):
            row = np.zeros(n)
            row[10 * i : 10 * i + 10] = deriv_row(0, tau, T)
            A.append(row)
            b.append(value)
    for order in range(1, 5):
        for i, tau in ((0, 0.0), (m - 1, 1.0)):  # rest at both ends
            row = np.zeros(n)
            row[10 * i : 10 * i + 10] = deriv_row(order, tau, durations[i])
            A.append(row)
            b.append(0.0)
        for i in range(m - 1):  # C4 at the interior waypoints
            row = np.zeros(n)
            row[10 * i : 10 * i + 10] = deriv_row(order, 1.0, durations[i])
            row[10 * i + 10 : 10 * i + 20] = -deriv_row(order, 0.0, durations[i + 1])
            A.append(row)
            b.append(0.0)
    A, b = np.array(A), np.array(b)
    Q = np.zeros((n, n))
    for i, T in enumerate(durations):
        # integral over the segment of (d4p/dt4)^2 = T^-7 int_0^1 (d4p/dtau4)^2 dtau
        c4 = np.array([math.perm(j, 4) if j >= 4 else 0.0 for j in k])
        e = np.add.outer(k, k) - 7.0
        with np.errstate(divide="ignore", invalid="ignore"):
            block = np.where(e >= 0, np.outer(c4, c4) / (e + 1.0), 0.0)
        Q[10 * i : 10 * i + 10, 10 * i : 10 * i + 10] = block / T**7
    kkt = np.block([[Q, A.T], [A, np.zeros((A.shape[0], A.shape[0]))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([np.zeros(n), b]), rcond=None)[0]
    return sol[:n].reshape(m, 10)


class WaypointsReference(ReferenceBase):
    """Minimum-snap piecewise polynomials through waypoints, at rest at both ends, with a time
    allocation that respects a speed limit and the acceleration polytope (per axis).

    Parameters
    ----------
    points : (m+1, 3) array_like
        Waypoints [m].
    speed, accel : float
        Speed limit [m/s] and acceleration limit per horizontal axis [m/s^2].
    yaw : {"head-on", "fixed", "look-at"}
        ``head-on`` faces along the velocity (also at the rest points: the direction of the
        first motion, as its limit).
    start, hold : float
        Seconds of hover before and after [s].
    """

    def __init__(
        self,
        points,
        speed,
        accel,
        yaw="head-on",
        yaw_value=0.0,
        look_at=(0.0, 0.0),
        start=1.0,
        hold=2.0,
    ):
        self.points = np.asarray(points, dtype=float)
        if self.points.ndim != 2 or self.points.shape[1] != 3 or len(self.points) < 2:
            raise ValueError("points: expected at least two waypoints [x, y, z]")
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        if np.any(seg <= 0):
            raise ValueError("points: consecutive waypoints must differ")
        if yaw not in ("head-on", "fixed", "look-at"):
            raise ValueError(f"yaw: expected head-on, fixed or look-at, got {yaw!r}")
        self.yaw, self.yaw_value, self.look_at = yaw, float(yaw_value), np.asarray(look_at, float)
        self.start, self.hold = float(start), float(hold)
        T = 2.0 * seg / speed  # rest-to-rest average speed about half the peak
        for _ in range(50):  # stretch the time allocation until both limits hold
            self._fit(T)
            v_peak, a_peak = self._peaks()
            factor = max(v_peak / speed, math.sqrt(a_peak / accel))
            if factor <= 1.0 + 1e-6:
                break
            T = T * factor * 1.01
        self.durations = T
        self.t_knots = self.start + np.concatenate([[0.0], np.cumsum(T)])
        self.duration = self.t_knots[-1] + self.hold
        self._init_yaw_table()

    def _fit(self, T: np.ndarray) -> None:
        self.durations = np.asarray(T, dtype=float)
        self.coef = np.stack([_minsnap_axis(self.points[:, j], self.durations) for j in range(3)])
        self.t_knots = np.concatenate([[0.0], np.cumsum(self.durations)])
        P = np.polynomial.polynomial
        # derivative coefficients per segment and order, once (not at every evaluation)
        self._dcoef = [
            [P.polyder(self.coef[:, i].T, k) if k else self.coef[:, i].T for k in range(5)]
            for i in range(self.durations.size)
        ]
        self._tangent_cache: dict[int, list[np.ndarray]] = {}  # of the new fit

    def _peaks(self) -> tuple[float, float]:
        v_peak = a_peak = 0.0
        for i, T in enumerate(self.durations):
            tau = np.linspace(0, 1, 201)
            V = (
                np.polynomial.polynomial.polyval(
                    tau, np.polynomial.polynomial.polyder(self.coef[:, i].T, 1)
                )
                / T
            )
            A_ = (
                np.polynomial.polynomial.polyval(
                    tau, np.polynomial.polynomial.polyder(self.coef[:, i].T, 2)
                )
                / T**2
            )
            v_peak = max(v_peak, float(np.linalg.norm(V, axis=0).max()))
            a_peak = max(a_peak, float(np.abs(A_[:2]).max()))
        return v_peak, a_peak

    def _segment(self, t: float) -> tuple[int, float]:
        s = min(max(t - self.start, 0.0), self.t_knots[-1] - self.start)
        i = int(
            min(
                np.searchsorted(self.t_knots - self.start, s, side="right") - 1,
                self.durations.size - 1,
            )
        )
        return i, (s - (self.t_knots[i] - self.start)) / self.durations[i]

    def _position_jet(self, t: float) -> np.ndarray:
        i, tau = self._segment(t)
        out = np.zeros((3, 5))
        for order, d in enumerate(self._dcoef[i]):
            out[:, order] = np.polynomial.polynomial.polyval(tau, d) / self.durations[i] ** order
        return out

    def _tangent_coefficients(self, i: int) -> list[np.ndarray]:
        """Per derivative order 0-4, the coefficients (in tau) of segment i's deflated velocity
        (computed once per segment)."""
        cache = self._tangent_cache
        if i not in cache:
            v = np.polynomial.polynomial.polyder(self.coef[:2, i].T, 1).T  # (2, 9) in tau
            if i == 0:
                v = v[:, 4:]  # divide by tau^4
            if i == self.durations.size - 1:
                v = np.array([np.polynomial.polynomial.polydiv(r, [1, -4, 6, -4, 1])[0] for r in v])
            cache[i] = [
                np.polynomial.polynomial.polyder(v.T, order) if order else v.T for order in range(5)
            ]
        return cache[i]

    def _yaw_jet(self, t: float) -> np.ndarray:
        if self.yaw != "head-on":
            return self._fixed_or_look_at(t)
        # head-on: the velocity polynomial deflated by its zeros of order 4 at the rest points,
        # so its direction is defined (and smooth) there too
        i, tau = self._segment(t)
        T = self.durations[i]
        tangent = np.zeros((2, 5))
        for order, d in enumerate(self._tangent_coefficients(i)):
            tangent[:, order] = np.polynomial.polynomial.polyval(tau, d) / T**order
        out = jets.atan2(tangent[1], tangent[0])
        if not (self.start < t < self.t_knots[-1]):
            out[1:] = 0.0  # hovering before and after
        return out

    def __call__(self, t: float) -> np.ndarray:
        t = min(max(float(t), 0.0), self.duration)
        out = np.zeros((4, 5))
        out[0:3] = self._position_jet(t)
        if not (self.start < t < self.t_knots[-1]):
            out[0:3, 1:] = 0.0
        out[3] = self._unwrapped_yaw(t)
        return out


def _waypoints(cfg):
    pts = np.array(cfg.points, dtype=float)
    pts[:, 2] += cfg.altitude
    return WaypointsReference(
        pts, cfg.speed, cfg.accel, cfg.yaw, cfg.yaw_value, cfg.look_at, cfg.start, cfg.hold
    )


_REFERENCES["waypoints"] = _waypoints


class CsvReference(ReferenceBase):
    """Time-stamped positions (and optionally yaw) from a CSV file, fitted to C4.

    Columns ``t`` [s], ``x``, ``y``, ``z`` [m] and optionally ``psi`` [rad] (a header row names
    them). Each is interpolated by a quintic spline (C4) at rest at both ends (first and second
    derivatives zero), so the four derivatives the loops need are exact for the fitted curve.
    Without a ``psi`` column the yaw is ``yaw_value``.
    """

    def __init__(self, path, yaw_value: float = 0.0):
        from scipy.interpolate import make_interp_spline

        data = np.genfromtxt(path, delimiter=",", names=True)
        names = data.dtype.names or ()
        for col in ("t", "x", "y", "z"):
            if col not in names:
                raise ValueError(f"{path}: needs columns t, x, y, z (found {list(names)})")
        t = np.asarray(data["t"], dtype=float)
        if t.size < 6 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
            raise ValueError(f"{path}: t must be at least 6 increasing finite times")
        self.t0, self.duration = float(t[0]), float(t[-1])
        rest = ([(1, 0.0), (2, 0.0)], [(1, 0.0), (2, 0.0)])
        cols = ["x", "y", "z"] + (["psi"] if "psi" in names else [])
        self._splines = []
        for col in cols:
            v = np.asarray(data[col], dtype=float)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{path}: column {col} has non-finite values")
            sp = make_interp_spline(t, v, k=5, bc_type=rest)
            self._splines.append([sp.derivative(k) if k else sp for k in range(5)])
        self.yaw_value = float(yaw_value)

    def __call__(self, t: float) -> np.ndarray:
        t = min(max(float(t), self.t0), self.duration)
        out = np.zeros((4, 5))
        out[3, 0] = self.yaw_value
        for row, derivs in enumerate(self._splines):
            out[row] = [float(d(t)) for d in derivs]
        return out


def _csv(cfg):
    return CsvReference(cfg.file, cfg.yaw_value)


_REFERENCES["csv"] = _csv
