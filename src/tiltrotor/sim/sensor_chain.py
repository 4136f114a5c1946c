"""The scenario's sensor chain in flight (``[[measurement]]``, :mod:`tiltrotor.scenario.measurement`).

At every plant step the true state passes the chain's filters (``tr_sensor_filter``, the one
CasADi source of :mod:`tiltrotor.model.sensing`) into a history of the filtered state, one row
per plant step. What the controller reads at inner step k is that history at a time of its own
for each state entry: the newest sample of the entry's group that has arrived by t_k. Sample
times, jitter draws and arrivals do not depend on the flight, so they are computed for the
whole run at once (:class:`SensorChain`), as (rows back, fraction) per step and entry; both
loops read the history the same way (the compiled loop in ``tr_sim.c``).
"""

from __future__ import annotations

import math

import numpy as np

from ..model.dynamics import NX
from ..model.sensing import biquad, filter_rest_state, group_indices, sensor_filter_function
from ..scenario.measurement import Measurement

__all__ = ["SensorChain", "reading_lags"]

_NS = 1_000_000_000  # times are compared in integer nanoseconds: exact multiples stay exact


def _entry_per_state(entries: tuple[Measurement, ...]) -> list[Measurement | None]:
    """The entry that measures each state entry (a later entry overrides an earlier one)."""
    owner: list[Measurement | None] = [None] * NX
    for m in entries:
        for i in group_indices(m.group):
            owner[i] = m
    return owner


def reading_lags(m: Measurement, n: int, Ts: float, h: float, rng) -> np.ndarray:
    """How far back [plant steps h] the reading of inner step k (t_k = k Ts, k < n) looks for
    the entry ``m``: (t_k - tau_k) / h with tau_k the time of the newest sample arrived by t_k.

    Samples are taken at m / rate_hz (at every reading for rate 0) and arrive delay + j later,
    j uniform in [-jitter, jitter] per sample, drawn from ``rng`` in sample order.
    """
    t_k = np.arange(n, dtype=np.int64) * round(Ts * _NS)
    delay, jitter = round(m.delay_ms * 1e6), m.jitter_ms * 1e6
    if m.rate_hz == 0:  # a sample per reading, taken delay + j before it
        j = rng.uniform(-jitter, jitter, n) if jitter else np.zeros(n)
        taken = t_k - delay - np.rint(j).astype(np.int64)
        return (t_k - taken) / (h * _NS)
    period = _NS / m.rate_hz
    # every sample that can arrive within the run, from those taken before t = 0 (the rest state)
    first = -math.ceil((delay + jitter) / period) - 1
    last = math.floor(t_k[-1] / period) + 1
    idx = np.arange(first, last + 1)
    taken = np.rint(idx * period).astype(np.int64)
    j = rng.uniform(-jitter, jitter, idx.size) if jitter else np.zeros(idx.size)
    arrive = taken + delay + np.rint(j).astype(np.int64)
    # the newest sample arrived by each reading: a running maximum over arrival order
    step_of_arrival = np.searchsorted(t_k, arrive, side="left")
    newest = np.full(n + 1, -1, dtype=np.int64)
    np.maximum.at(newest, np.minimum(step_of_arrival, n), np.arange(idx.size))
    newest = np.maximum.accumulate(newest[:n])
    if newest[0] < 0:
        raise ValueError("internal: no sample has arrived at t = 0")
    return (t_k - taken[newest]) / (h * _NS)


class SensorChain:
    """The run's sensor chain: filters, the history of the filtered state and the reading
    schedule.

    Parameters
    ----------
    entries : tuple of Measurement
        The scenario's ``[[measurement]]`` entries (non-empty).
    n : int
        Inner steps of the run.
    Ts, h : float
        The inner period and the plant step [s] (h divides Ts).
    rng : numpy.random.Generator
        The chain's random stream (jitter draws, entry by entry in order).

    Attributes
    ----------
    coeffs : ndarray (20, 5)
        Biquad coefficients per state entry (:func:`~tiltrotor.model.sensing.biquad`).
    back, frac : ndarray (n, 20) int32, ndarray (n, 20)
        The reading of step k for entry i: ``(1 - frac) H[-1 - back] + frac H[-2 - back]``, H
        the history, its newest row the filtered state at t_k.
    depth : int
        Rows of history kept.
    """

    def __init__(self, entries, n: int, Ts: float, h: float, rng):
        self.h = h
        owner = _entry_per_state(tuple(entries))
        self.coeffs = np.array(
            [
                biquad(0, 0.0, h) if m is None else biquad(m.filter_order, m.filter_cutoff_hz, h)
                for m in owner
            ]
        )
        lags = np.zeros((n, NX))
        for m in entries:  # one draw sequence per entry, in order
            lag = reading_lags(m, n, Ts, h, rng)
            for i in group_indices(m.group):
                if owner[i] is m:
                    lags[:, i] = lag
        self.back = np.floor(lags + 1e-12).astype(np.int32)
        self.frac = np.clip(lags - self.back, 0.0, 1.0)
        self.depth = int(self.back.max()) + 2
        self._filter = sensor_filter_function()
        self._history = np.zeros((self.depth, NX))
        self._head = 0
        self._z = np.zeros((2, NX))

    def reset(self, x0: np.ndarray) -> None:
        """At rest at x0 (20,): every filter settled, the whole history x0."""
        self._z, self._history = self.at_rest(x0)
        self._head = self.depth - 1

    def at_rest(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The filter state (2, 20) and the history (depth, 20) at rest at x0 (20,), its
        newest row the last (what the compiled loop starts from)."""
        return filter_rest_state(self.coeffs, x0), np.tile(
            np.asarray(x0, dtype=float), (self.depth, 1)
        )

    def readings(self, k0: int) -> tuple[np.ndarray, np.ndarray]:
        """The reading schedule from step k0 on: (back int32, frac), contiguous (·, 20)."""
        return np.ascontiguousarray(self.back[k0:]), np.ascontiguousarray(self.frac[k0:])

    def push(self, x: np.ndarray) -> None:
        """The true state (20,) after one plant step: filtered into the history."""
        z, y = self._filter(self._z, x, self.coeffs.T)
        self._z = np.asarray(z, dtype=float)
        self._head = (self._head + 1) % self.depth
        self._history[self._head] = np.asarray(y, dtype=float).ravel()

    def read(self, k: int) -> np.ndarray:
        """What the controller reads at inner step k (20,) (the history's newest row being the
        filtered state at t_k)."""
        back, frac = self.back[k], self.frac[k]
        cols = np.arange(NX)
        near = self._history[(self._head - back) % self.depth, cols]
        far = self._history[(self._head - back - 1) % self.depth, cols]
        return (1.0 - frac) * near + frac * far
