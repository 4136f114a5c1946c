"""The vehicle's sensors in flight (``[[sensor]]`` rows, :mod:`tiltrotor.scenario.sensors`):
what each reports at every inner step, from the true state.

Each sampled sensor takes samples at multiples of 1 / rate_hz (from before t = 0, when the
vehicle rests at its start) that arrive ``delay_ms`` later; the Python loop reads them at its
inner steps, the newest sample of each sensor that has arrived by t_k (a sensor faster than the
inner rate is decimated). A sample's value is the true state at its own time, interpolated
between the inner steps around it (cubic Hermite on the coordinates and their rates: exact to
O(Ts^4)). The IMU reports at every inner step: the body rate and the specific force at t_k
(:func:`tiltrotor.model.estimation.imu_function` on the flown vehicle's model, with the input
and the forces of the period before; on a vehicle with actuator dynamics
:func:`~tiltrotor.model.estimation.imu_actuated_function`, its actuated model at its rotor
thrusts of t_k), plus its bias and the white noise of the mean of its
samples over one inner period (std = density / sqrt(Ts)), clipped to its range; it arrives
``delay_ms`` later, at the first inner step at or after that (none of PX4's: its other delays
are relative to the IMU's; a delayed IMU is the envelope's measurement-delay case).

Every random draw (noise, biases, dropouts, glitches) is made when the suite is built, per
sensor from a stream of its own (``SeedSequence.spawn`` of the run's sensor stream, in row
order), so that the draws do not depend on the flight and a sensor added to a scenario leaves
the others' draws as they were.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..build.compiler import compile_native
from ..model.estimation import MEASUREMENTS, imu_actuated_function, imu_function
from ..model.layout import ATTITUDE, LOAD, NQ, NX, POSITION, PSI, TILT
from ..scenario.sensors import Imu, LoadEncoder, PositionFix, TiltEncoder

__all__ = ["Reading", "SensorSuite"]

_NS = 1_000_000_000  # sample times in integer nanoseconds: multiples stay exact


class Reading(NamedTuple):
    """One measurement as the estimator receives it (``y["readings"]``).

    Attributes
    ----------
    kind : str
        Its measurement kind (:data:`tiltrotor.model.estimation.MEASUREMENTS`).
    time : float
        When it was sampled [s] (before the time it is read at, by its delay).
    value : ndarray (m,)
        What it reports, in the kind's units.
    variance : ndarray (m,)
        Its noise variance per component, from the sensor's table (what a datasheet says).
    """

    kind: str
    time: float
    value: np.ndarray
    variance: np.ndarray


def _schedule(row, n: int, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The samples of a sampled sensor that can be read in a run of n inner steps: their
    indices i (sample time i / rate_hz, from before t = 0) and the step each arrives by."""
    period = _NS / row.rate_hz
    delay = round(row.delay_ms * 1e6)
    ts = round(Ts * _NS)
    first = -math.ceil(delay / period) - 1  # the newest sample arrived by t = 0, and one more
    last = math.floor(n * ts / period)
    idx = np.arange(first, last + 1)
    arrive = np.rint(idx * period).astype(np.int64) + delay
    step = np.maximum(-(-arrive // ts), 0)  # ceil: the first inner step at or after arrival
    return idx, step


class _Sampled:
    """A sampled sensor's schedule and draws (module docstring)."""

    def __init__(self, row, n: int, Ts: float, rng, width: int):
        idx, step = _schedule(row, n, Ts)
        self.times = idx / row.rate_hz
        lost = rng.uniform(size=idx.size) < row.dropout
        for start, end in row.outages:
            lost |= (self.times >= start) & (self.times < end)
        self.noise = rng.standard_normal((idx.size, width))
        self.glitch = rng.uniform(size=idx.size)
        direction = rng.standard_normal((idx.size, 3))
        self.direction = direction / np.linalg.norm(direction, axis=1, keepdims=True)
        # the newest surviving sample arrived by each step: one per step at most
        self.due: dict[int, int] = {}
        for i in np.flatnonzero(~lost):
            if step[i] <= n:
                self.due[int(step[i])] = int(i)
        self.row = row
        self.dropped = int(lost.sum())


class SensorSuite:
    """The run's sensors, read once per inner step in order.

    Parameters
    ----------
    rows : tuple
        The scenario's sensors (:meth:`tiltrotor.scenario.scenario.Scenario.sensors`).
    n : int
        Inner steps of the run.
    Ts : float
        The inner period [s].
    seed : numpy.random.SeedSequence
        The run's sensor stream.
    p : ndarray
        The flown vehicle's packed parameters (the IMU's model of its acceleration).
    actuators : ndarray, optional
        The flown vehicle's packed actuators (:func:`~tiltrotor.model.actuators.pack_actuators`)
        when it has actuator dynamics: the IMU's acceleration is then its actuated model's.
    """

    def __init__(self, rows, n: int, Ts: float, seed, p: np.ndarray, actuators=None):
        self.Ts, self.p, self.n = Ts, np.asarray(p, dtype=float), n
        self.actuators = None if actuators is None else np.asarray(actuators, dtype=float)
        self._imu: tuple | None = None
        self.imu_delay = 0  # inner steps from an IMU reading's sample to its arrival
        self._pending: dict[int, Reading] = {}  # IMU readings by the step they arrive at
        self._sampled: list[_Sampled] = []
        for row, child in zip(rows, seed.spawn(len(rows)), strict=True):
            rng = np.random.default_rng(child)
            if isinstance(row, Imu):
                self._imu = (row, *self._imu_draws(row, n, rng))
                self.imu_delay = math.ceil(round(row.delay_ms * 1e6) / round(Ts * _NS))
            else:
                self._sampled.append(
                    _Sampled(row, n, Ts, rng, 6 if isinstance(row, PositionFix) else 3)
                )
        imu_fn = imu_function() if actuators is None else imu_actuated_function()
        self._imu_fn = compile_native(imu_fn) if self._imu is not None else None
        self._thrust = np.zeros(2)  # the rotor thrusts of the step read (an actuated IMU)
        self._history: dict[int, np.ndarray] = {}
        self._x0 = np.zeros(NX)
        self.saturated = 0
        depth = [math.ceil(s.row.delay_ms * 1e-3 / Ts) + 2 for s in self._sampled]
        self._depth = max(depth, default=2)

    def _imu_draws(self, row: Imu, n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The IMU's bias (n + 1, 6), its reading noise (n + 1, 6) and noise std (6,)."""
        initial = np.repeat([row.gyro_bias_initial, row.accel_bias_initial], 3)
        walk = np.repeat([row.gyro_bias_walk, row.accel_bias_walk], 3) * math.sqrt(self.Ts)
        bias = initial * rng.standard_normal(6) + np.vstack(
            [np.zeros(6), np.cumsum(walk * rng.standard_normal((n, 6)), axis=0)]
        )
        std = np.repeat([row.gyro_noise_density, row.accel_noise_density], 3) / math.sqrt(self.Ts)
        return bias, std * rng.standard_normal((n + 1, 6)), std

    def reset(self, x0: np.ndarray) -> None:
        """At rest at x0 (20,) before t = 0."""
        self._x0 = np.asarray(x0, dtype=float)[:NX].copy()
        self._history = {}
        self._pending = {}
        self.saturated = 0

    def imu_bias(self) -> np.ndarray:
        """The IMU's true biases at every inner step, (n + 1, 6): gyro [rad/s], accelerometer
        [m/s^2] (what an estimate of them is judged against)."""
        return self._imu[1].copy()

    def counters(self) -> dict:
        """What the sensors did: clipped IMU readings, dropped samples per sensor."""
        out = {"imu_saturated_readings": int(self.saturated)}
        for s in self._sampled:
            out[f"{s.row.type}_samples_dropped"] = s.dropped
        return out

    def _state_at(self, t: float, k: int) -> np.ndarray:
        """The true state (20,) at time t <= t_k [s], Hermite-interpolated between steps."""
        if t <= 0.0:
            return self._x0
        j = min(int(math.floor(t / self.Ts + 1e-9)), k)
        a = self._history[j]
        if j == k:
            return a
        b = self._history[j + 1]
        s, h = t / self.Ts - j, self.Ts
        q0, d0, q1, d1 = a[:NQ], a[NQ:], b[:NQ], b[NQ:]
        h00, h10, h01, h11 = (
            2 * s**3 - 3 * s**2 + 1,
            s**3 - 2 * s**2 + s,
            -2 * s**3 + 3 * s**2,
            s**3 - s**2,
        )
        g00, g10, g01, g11 = (
            6 * s**2 - 6 * s,
            3 * s**2 - 4 * s + 1,
            -6 * s**2 + 6 * s,
            3 * s**2 - 2 * s,
        )
        q = h00 * q0 + h10 * h * d0 + h01 * q1 + h11 * h * d1
        dq = (g00 * q0 + g10 * h * d0 + g01 * q1 + g11 * h * d1) / h
        return np.concatenate([q, dq])

    def read(self, k: int, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[Reading, ...]:
        """The readings that arrive at inner step k (t_k = k Ts), given the true state x (20,)
        at t_k, the input u (4,) and the forces d (6,) on the vehicle and the load [N] of the
        period before. x may carry the rotor thrusts after (22,: a rotor lag); without them
        an actuated IMU takes u's thrust commands (the thrusts without a lag)."""
        x = np.asarray(x, dtype=float)
        self._history[k] = x[:NX].copy()
        if self.actuators is not None:
            self._thrust = (x[NX:] if x.size > NX else np.asarray(u, dtype=float)[:2]).copy()
        self._history.pop(k - self._depth, None)
        out = []
        for s in self._sampled:
            i = s.due.get(k)
            if i is not None:
                out += self._sample(s, i, k)
        if self._imu is not None:
            if k + self.imu_delay < self.n:  # it arrives within the run
                self._pending[k + self.imu_delay] = self._imu_reading(k, u, d)
            if k in self._pending:
                out.append(self._pending.pop(k))
        return tuple(out)

    def schedule(self, n: int) -> dict:
        """Every reading of steps 0 .. n - 1 in the order :meth:`read` returns them, for a loop
        that evaluates them itself from the true state (the compiled one, ``tr_ekf.c``): a
        sampled reading's value is ``(s[source] + offset) + glitch`` with s the interpolated
        state at its time, then quantised to ``resolution`` (> 0); an IMU reading's is
        :meth:`_imu_reading`'s.

        Returns
        -------
        dict
            ``step`` (R,) int: the step it arrives at; ``kind`` (R,) int: its index in
            :data:`~tiltrotor.model.estimation.MEASUREMENTS`; ``time`` (R,) [s]; ``offset``,
            ``glitch``, ``variance`` (R, 6) (the first m entries used); ``resolution`` (R,);
            ``history``: the steps of true state back that a reading may interpolate in; and
            for the IMU (None without one) ``imu_bias``, ``imu_noise`` (n + 1, 6),
            ``imu_limit`` (6,), ``imu_variance`` (6,) and ``imu_delay`` (steps).
        """
        kinds = list(MEASUREMENTS)
        rows: list[tuple] = []
        imu = self._imu is not None
        for k in range(n):
            for s in self._sampled:
                i = s.due.get(k)
                if i is not None:
                    rows += [(k, *r) for r in self._sample_parts(s, i)]
            if imu and k >= self.imu_delay:  # the reading sampled imu_delay steps before
                t = (k - self.imu_delay) * self.Ts
                rows.append((k, "imu", t, 0.0, 0.0, self._imu[3] ** 2, 0.0))
        out = {
            "step": np.array([r[0] for r in rows], dtype=np.int32),
            "kind": np.array([kinds.index(r[1]) for r in rows], dtype=np.int32),
            "time": np.array([r[2] for r in rows], dtype=float),
            "resolution": np.array([r[6] for r in rows], dtype=float),
            "history": self._depth,
        }
        for j, name in ((3, "offset"), (4, "glitch"), (5, "variance")):
            table = np.zeros((len(rows), 6))
            for i, r in enumerate(rows):
                v = np.ravel(r[j])
                table[i, : v.size] = v
            out[name] = table
        if imu:
            row, bias, noise, std = self._imu
            out.update(imu_bias=bias[: n + 1], imu_noise=noise[: n + 1], imu_variance=std**2)
            out["imu_delay"] = self.imu_delay
            out["imu_limit"] = np.repeat([row.gyro_range, row.accel_range], 3).astype(float)
        return out

    def _sample_parts(self, s: _Sampled, i: int) -> list[tuple]:
        """:meth:`_sample`'s readings of sample i as (kind, time, offset, glitch, variance,
        resolution): the same numbers, the state left out."""
        row, t, noise = s.row, float(s.times[i]), s.noise[i]
        if isinstance(row, PositionFix):
            jump = s.direction[i] * (s.glitch[i] < row.glitch_probability)
            return [
                ("position", t, np.asarray(row.noise) * noise[:3], row.glitch_position * jump,
                 np.asarray(row.noise) ** 2, 0.0),
                ("velocity", t, row.velocity_noise * noise[3:], row.glitch_velocity * jump,
                 np.full(3, row.velocity_noise**2), 0.0),
            ]  # fmt: skip
        if row.type == "attitude":
            return [("attitude", t, row.noise * noise, 0.0, np.full(3, row.noise**2), 0.0)]
        if row.type == "heading":
            return [("heading", t, row.noise * noise[:1], 0.0, np.array([row.noise**2]), 0.0)]
        extra = row.noise if isinstance(row, LoadEncoder) else 0.0
        var = np.full(2, extra**2 + row.resolution**2 / 12)
        return [(row.type, t, extra * noise[:2], 0.0, var, row.resolution)]

    def _imu_reading(self, k: int, u, d) -> Reading:
        row, bias, noise, std = self._imu
        if self.actuators is None:
            w, f = self._imu_fn(self._history[k], u, d, self.p)
        else:
            xa = np.concatenate([self._history[k], self._thrust])
            w, f = self._imu_fn(xa, u, d, self.p, self.actuators)
        value = np.concatenate([np.ravel(w), np.ravel(f)]) + bias[k] + noise[k]
        limit = np.repeat([row.gyro_range, row.accel_range], 3)
        clipped = np.clip(value, -limit, limit)
        self.saturated += bool((clipped != value).any())
        return Reading("imu", k * self.Ts, clipped, std**2)

    def _sample(self, s: _Sampled, i: int, k: int) -> list[Reading]:
        row, t = s.row, float(s.times[i])
        x = self._state_at(t, k)
        noise = s.noise[i]
        if isinstance(row, PositionFix):
            jump = s.direction[i] * (s.glitch[i] < row.glitch_probability)
            pos = x[POSITION] + np.asarray(row.noise) * noise[:3] + row.glitch_position * jump
            vel = x[NQ + POSITION.start : NQ + POSITION.stop] + row.velocity_noise * noise[3:]
            vel = vel + row.glitch_velocity * jump
            return [
                Reading("position", t, pos, np.asarray(row.noise) ** 2),
                Reading("velocity", t, vel, np.full(3, row.velocity_noise**2)),
            ]
        if row.type == "attitude":
            return [
                Reading("attitude", t, x[ATTITUDE] + row.noise * noise, np.full(3, row.noise**2))
            ]
        if row.type == "heading":
            return [
                Reading("heading", t, x[[PSI]] + row.noise * noise[:1], np.array([row.noise**2]))
            ]
        part = TILT if isinstance(row, TiltEncoder) else LOAD
        extra = row.noise if isinstance(row, LoadEncoder) else 0.0
        value = np.round((x[part] + extra * noise[:2]) / row.resolution) * row.resolution
        return [Reading(row.type, t, value, np.full(2, extra**2 + row.resolution**2 / 12))]
