"""What the controller reads: the true state through the scenario's sensor chain, its noise and
delay (:class:`Sensor`), and an estimator if the run has one."""

from __future__ import annotations

import collections

import numpy as np

from ..interfaces import estimator_output
from ..model.dynamics import NX
from ..scenario.scenario import Noise, Scenario

__all__ = ["Sensor", "measure"]


class Sensor:
    """What the controller measures: the state plus the scenario's noise (each noise entry draws
    from its own stream), ``delay`` inner steps old (the longest delay any entry asks for; at
    the start, while fewer measurements exist, the first one). ``noises`` holds (standard
    deviations (20,), generator) per entry: the compiled loop draws from the same generators in
    the same order and delays the same way.

    Parameters
    ----------
    noises : list of Noise
        The scenario's ``type = "noise"`` disturbance entries.
    streams : list of numpy.random.SeedSequence (or seeds)
        One per noise entry.

    ``sensor(x)`` takes the true state (20,) and returns the measurement (20,); call it once
    per inner step, in order (the delay and the random streams advance with each call). For a
    user's own loop, :meth:`for_scenario` builds the sensor :func:`run_closed_loop` uses.
    """

    @classmethod
    def for_disturbances(cls, disturbances: list, streams: list) -> Sensor:
        """The sensor of a run's disturbance list with its random streams (one per entry, in
        order: ``SeedSequence(seed).spawn``); the noise entries among them are measured."""
        pairs = [
            (d, s) for d, s in zip(disturbances, streams, strict=False) if isinstance(d, Noise)
        ]
        return cls([d for d, _ in pairs], [s for _, s in pairs])

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> Sensor:
        """The sensor :func:`run_closed_loop` builds for ``scenario`` (same seeds, same draws)."""
        disturbances = list(scenario.disturbance)
        streams = np.random.SeedSequence(scenario.simulation.seed).spawn(len(disturbances) + 1)
        return cls.for_disturbances(disturbances, streams)

    @staticmethod
    def told_delay(scenario: Scenario, delay: int) -> int:
        """The measurement delay [inner steps] the controller's predictor is told for a sensor
        ``delay`` steps late in ``scenario``: the delay itself, or 0 when the scenario has
        sensors. Their readings are then delayed instead and each is fused at its sample time,
        so the estimate the controller reads is of now; a predictor told the delay too lost the
        vehicle within 1 s (the envelope's delay cases on ``paper-mocap``)."""
        return 0 if scenario.sensors() else delay

    def __init__(self, noises: list, streams: list):
        self.noises = [
            (n.std(), np.random.default_rng(s)) for n, s in zip(noises, streams, strict=True)
        ]
        self.delay = max((n.delay_steps for n in noises), default=0)
        self._held: collections.deque = collections.deque(maxlen=self.delay + 1)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        meas = x.copy()
        for std, rng in self.noises:
            meas += std * rng.standard_normal(x.size)
        if not self.delay:
            return meas
        self._held.append(meas)  # the last delay + 1 measurements, oldest first
        return self._held[0]


def measure(
    k: int, t: float, x, u, chain, sensor: Sensor, estimator, log: dict, instruments=None
) -> np.ndarray:
    """What the controller reads at inner step k (time t [s]) of the Python loop: the plant
    state x (its first 20 entries; through the sensor ``chain`` if there is one), with the
    ``sensor``'s noise and delay, then through the ``estimator`` if there is one, given the
    input u (4,) applied over the period before (its estimate logged in ``log["x_estimate"]``,
    and each entry of its ``info`` that names a log of the run in that log). The run's
    ``instruments`` (:class:`~tiltrotor.sim.instruments.SensorSuite`), if any, add their
    readings as ``y["readings"]``, from the true state and the forces of the period before.
    Returns (20,)."""
    true = x[:NX] if chain is None else chain.read(k)
    seen = sensor(true)
    if estimator is not None:
        y = {"state": seen}
        if instruments is not None:
            before = max(k - 1, 0)  # the forces of the period before (none before t = 0)
            d = np.concatenate([log["d"][before], log["d_load"][before]]) if k else np.zeros(6)
            y["readings"] = instruments.read(k, x, u, d)  # x: with any rotor thrusts
        seen, info = estimator_output(estimator.step(t, y, u.copy()), t)
        log["x_estimate"][k] = seen
        for name, value in info.items():
            if name in log and name != "x_estimate":
                log[name][k] = value
        if "nees_state" in log and callable(getattr(estimator, "nees", None)):  # vs the truth
            log["nees_state"][k] = estimator.nees(x[:NX])
    return seen
