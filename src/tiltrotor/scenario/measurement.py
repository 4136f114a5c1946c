"""The sensor chain of a scenario: ``[[measurement]]`` entries, one per measured group.

Each entry says how one group of the state (:data:`tiltrotor.model.sensing.GROUPS`, or
``"all"``) reaches the controller: low-passed at the plant step by a Butterworth filter,
sampled at its own rate, and delivered after a transport delay that jitters from sample to
sample. The controller knows none of this unless its own configuration says so (e.g.
``[inner] predict_steps``). Groups without an entry reach it as today: exact and on time.

Example (PX4's default gyro filter, a 2nd-order Butterworth at 40 Hz, plus 10 ms of transport
delay on everything)::

    [[measurement]]
    group = "all"
    delay_ms = 10.0

    [[measurement]]
    group = "body_rates"
    delay_ms = 10.0
    filter_order = 2
    filter_cutoff_hz = 40.0

A later entry for a group overrides the earlier ones for it (so ``"all"`` can set a default).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .._config import ConfigError, from_table, read_toml, spec, to_table
from ..model.sensing import GROUPS, biquad

__all__ = [
    "Measurement",
    "GROUP_NAMES",
    "MAX_DELAY_MS",
    "check_measurements",
    "shipped_chain",
    "SENSOR_CHAINS_PATH",
]

#: The shipped sensor chains by name (``[[name]]`` lists of measurement entries).
SENSOR_CHAINS_PATH = Path(str(resources.files("tiltrotor") / "params" / "sensor-chains.toml"))

GROUP_NAMES = ("all", *GROUPS)
#: Longest transport delay [ms]: beyond it a measurement describes another flight.
MAX_DELAY_MS = 1000.0


@dataclass(frozen=True)
class Measurement:
    """How one group of the state reaches the controller (module docstring)."""

    group: str = spec(choices=GROUP_NAMES, doc="the measured group, or 'all'")
    rate_hz: float = spec(
        0.0, ge=0, doc="Hz: sample rate (0: a fresh sample at every controller step)"
    )
    delay_ms: float = spec(0.0, ge=0, le=MAX_DELAY_MS, doc="ms: transport delay")
    jitter_ms: float = spec(0.0, ge=0, doc="ms: each sample's delay varies uniformly by +-this")
    filter_order: int = spec(0, int_range=(0, 3, "{0, 1, 2}"), doc="Butterworth order (0: none)")
    filter_cutoff_hz: float = spec(0.0, ge=0, doc="Hz: the filter's cutoff (order > 0)")

    def validate(self, prefix: str) -> None:
        if self.jitter_ms > self.delay_ms:
            raise ConfigError(
                f"{prefix}.jitter_ms: {self.jitter_ms:g} ms exceeds the delay "
                f"{self.delay_ms:g} ms (a sample cannot arrive before it is taken)"
            )
        if self.filter_order > 0 and self.filter_cutoff_hz <= 0:
            raise ConfigError(f"{prefix}.filter_cutoff_hz: a filter of order > 0 needs a cutoff")
        if 0 < self.rate_hz < 1.0:
            raise ConfigError(f"{prefix}.rate_hz: at least 1 Hz (or 0), got {self.rate_hz:g}")


def check_measurements(entries: tuple[Measurement, ...], plant_dt: float) -> None:
    """Raise unless every entry's filter and sample rate fit the plant step [s]."""
    for i, m in enumerate(entries):
        name = f"measurement[{i}]"
        if m.rate_hz > 1.0 / plant_dt * (1 + 1e-9):
            raise ConfigError(
                f"{name}.rate_hz: {m.rate_hz:g} Hz is faster than the plant step "
                f"simulation.plant_dt = {plant_dt:g} s samples ({1 / plant_dt:g} Hz)"
            )
        try:
            biquad(m.filter_order, m.filter_cutoff_hz, plant_dt)
        except ValueError as exc:
            raise ConfigError(f"{name}.filter_cutoff_hz: {exc} (simulation.plant_dt)") from None


def shipped_chain(name: str, delay_ms: float = 0.0) -> tuple[dict, ...]:
    """The entries of the shipped sensor chain ``name`` (:data:`SENSOR_CHAINS_PATH`), each
    validated, as scenario tables, with ``delay_ms`` [ms] of transport delay on each (an entry
    for a group overrides an earlier ``"all"``, so a delay on everything must be on it too).

    Raises
    ------
    ConfigError
        An unknown name, or an entry that is not a valid measurement (naming the field).
    """
    chains = read_toml(SENSOR_CHAINS_PATH)
    if name not in chains:
        raise ConfigError(f"sensor chain {name!r}: expected one of {', '.join(sorted(chains))}")
    out = []
    for i, entry in enumerate(chains[name]):
        m = from_table(Measurement, {**entry, "delay_ms": delay_ms}, prefix=f"{name}[{i}]")
        out.append(to_table(m))
    return tuple(out)
