"""Minimum-snap ``waypoints``: the piecewise degree-9 polynomials through the points, their
times refined against speed, acceleration and jerk limits, and the yaw held head-on."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .._config import ConfigError
from ..control.shaping import SMOOTH_STEP_PEAKS, smooth_step_jets
from ..model.layout import REF_PLANAR, REF_POSITION, REF_PSI, REF_SHAPE
from . import jets
from .references import (
    ALTERNATE,
    C6_TABLE,
    KAPPA6,
    MAX_DURATION,
    ReferenceBase,
    Unwrap,
    look_at_yaw,
    refuse_look_at_on_path,
    time_grid,
)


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
        grid = time_grid(t0, t1)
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
                        KAPPA6[1] * delta / rate, math.sqrt(KAPPA6[2] * delta / accel)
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
            out += delta * smooth_step_jets(t, a, b - a, C6_TABLE, per_time=True)
        length = b - a
        blend = min(1.0, length / 3) if math.isfinite(length) else 1.0
        for jet, edge, sign in ((ja, a, 1.0), (jb, b, -1.0)):
            if jet is None:
                continue
            # weight 1 at the edge, 0 at blend seconds inside, C6. At the start edge it is the
            # step run backwards, S((a + blend - t) / blend), not 1 - S((t - a) / blend): that
            # rounds to 0 near the inner end, where its derivatives do not
            if sign > 0:
                w = smooth_step_jets(-t, -(edge + blend), blend, C6_TABLE, True) * ALTERNATE
            else:
                w = smooth_step_jets(t, edge - blend, blend, C6_TABLE, True)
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


def _checked_waypoints(points) -> np.ndarray:
    """The waypoints (n, 3) [m] as floats; a ConfigError unless there are at least two, each
    [x, y, z] and finite."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ConfigError("trajectory.points: expected at least two waypoints [x, y, z]")
    if not np.all(np.isfinite(pts)):
        raise ConfigError("trajectory.points: every coordinate must be finite")
    return pts


def _merged_stops(pts: np.ndarray, stop, straight) -> tuple[np.ndarray, np.ndarray]:
    """The waypoints with consecutive repeats merged into one stop, and where the path comes
    to rest: at the ends, at each ``stop``, at a repeat and at both ends of a ``straight``
    leg (``stop``, ``straight``: (n,) bools or None).

    Returns
    -------
    (m, 3) ndarray, (m,) bool ndarray
    """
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
    stops = stops[keep]
    stops[0] = stops[-1] = True
    return pts[keep], stops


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
        pts = _checked_waypoints(points)
        if yaw not in ("head-on", "fixed", "look-at"):
            raise ValueError(f"yaw: expected head-on, fixed or look-at, got {yaw!r}")
        self.points, stops = _merged_stops(pts, stop, straight)
        self.speed, self.accel, self.jerk = float(speed), float(accel), float(jerk)
        self.corridor = None if corridor is None else float(corridor)
        self.yaw, self.yaw_value, self.look_at = yaw, float(yaw_value), np.asarray(look_at, float)
        self.start, self.hold = float(start), float(hold)
        self._set_path_bounds()
        self.stops = self._plan_within_bounds(stops)
        self.t_knots = self.start + np.concatenate([[0.0], np.cumsum(self.durations)])
        self.waypoint_times = self.t_knots[np.concatenate([[0], np.flatnonzero(self._ends) + 1])]
        self.duration = float(self.t_knots[-1] + self.hold)
        if self.duration > MAX_DURATION:
            raise ConfigError(
                f"trajectory.points: the flight takes {self.duration:.4g} s, longer than the "
                f"longest run ({MAX_DURATION:g} s)"
            )
        self._set_yaw(hold_speed, yaw_rate, yaw_accel)

    def _set_path_bounds(self) -> None:
        """Set how far the fitted path may stray (the waypoints' box, the overshoot beyond it
        per axis and the deviation from each leg [m]); refuse legs that no timing flies
        within :data:`MAX_DURATION` at ``speed``."""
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

    def _plan_within_bounds(self, stops: np.ndarray) -> np.ndarray:
        """Plan the path (:meth:`_plan`), flying straight (at rest at both ends) each leg that
        leaves its bounds, until none does; returns the stops (n,) of the final plan."""
        for _ in range(len(self.points)):  # one round per leg, and a last one
            bad = self._plan(stops)
            if not bad:
                return stops
            for leg in bad:  # fly these legs straight: at rest at both ends
                stops[leg] = stops[leg + 1] = True
        raise ConfigError("trajectory.corridor: internal: the plan did not converge")

    def _set_yaw(self, hold_speed, yaw_rate: float, yaw_accel: float) -> None:
        """Set the yaw of the path: head-on (held below ``hold_speed`` [m/s], turns timed for
        ``yaw_rate`` [rad/s] and ``yaw_accel`` [rad/s^2]), look-at (refused where the path
        passes over the point) or fixed."""
        self._yaw = None
        self._unwrap = None
        if self.yaw == "head-on":
            v_hold = max(0.05, 0.2 * self.speed) if hold_speed is None else float(hold_speed)
            self._yaw = _HeadOnHold(
                self._velocity, 0.0, self.duration, v_hold, yaw_rate, yaw_accel, self.yaw_value
            )
        elif self.yaw == "look-at":
            grid = time_grid(0.0, self.duration)
            pos = self._position(grid)
            refuse_look_at_on_path(grid, pos, self.look_at)
            self._unwrap = Unwrap(grid, look_at_yaw(pos, self.look_at)[:, 0])

    # --- planning -----------------------------------------------------------------------------
    def _leg_time(self, length: np.ndarray) -> np.ndarray:
        """Rest-to-rest time [s] of legs of these lengths [m] under the limits (smooth step)."""
        return np.maximum.reduce(
            [
                SMOOTH_STEP_PEAKS[1] * length / self.speed,
                np.sqrt(SMOOTH_STEP_PEAKS[2] * length / self.accel),
                np.cbrt(SMOOTH_STEP_PEAKS[3] * length / self.jerk),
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
        return self._position(t, n + 2)[:, REF_PLANAR, 1:]

    @property
    def yaw_pieces(self) -> list[tuple]:
        """The head-on yaw's holds and turns (start [s], end [s], start heading, turn, ...);
        empty for another yaw (the times where the reference joins pieces)."""
        return list(self._yaw.pieces) if self._yaw is not None else []

    def sample(self, times) -> np.ndarray:
        """The reference at many times (m,), shape (m, 4, 5)."""
        t = np.clip(np.asarray(times, dtype=float).ravel(), 0.0, self.duration)
        out = np.zeros((t.size, *REF_SHAPE))
        out[:, REF_POSITION] = self._position(t)
        if self.yaw == "head-on":
            out[:, REF_PSI] = self._yaw(t)
        elif self.yaw == "look-at":
            out[:, REF_PSI] = self._unwrap(t, look_at_yaw(out[:, REF_POSITION], self.look_at))
        else:
            out[:, REF_PSI, 0] = self.yaw_value
        return out


def waypoints_reference(cfg):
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
