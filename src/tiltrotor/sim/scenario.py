"""Scenarios: square-like trajectory, yaw head-on, disturbance profile, validated from TOML."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .._config import ConfigError, from_table, read_toml, spec, to_table
from .references import smooth_step

__all__ = [
    "Scenario",
    "TrajectoryConfig",
    "Pulse",
    "load_scenario",
    "default_scenario_path",
    "Trajectory",
]

_S_MAX = {}  # max |d^k s / d tau^k| of the smooth step, k = 1, 2 (computed once)


def _smooth_step_peaks() -> tuple[float, float]:
    if not _S_MAX:
        tau = np.linspace(0, 1, 20001)
        vals = np.array([smooth_step(t, 0.0, 1.0) for t in tau])
        _S_MAX[1] = float(np.abs(vals[:, 1]).max())
        _S_MAX[2] = float(np.abs(vals[:, 2]).max())
    return _S_MAX[1], _S_MAX[2]


@dataclass(frozen=True)
class TrajectoryConfig:
    side: float = spec(gt=0, doc="m")
    leg_time: float = spec(gt=0, doc="s")
    turn_time: float = spec(gt=0, doc="s")
    hover_time: float = spec(ge=0, doc="s")
    climb: float = spec(doc="m")
    altitude: float = spec(doc="m")


@dataclass(frozen=True)
class Pulse:
    channel: str = spec(choices=("x", "y", "z"))
    start: float = spec(ge=0, doc="s")
    ramp: float = spec(gt=0, doc="s")
    hold: float = spec(ge=0, doc="s")
    amplitude: float = spec(doc="N")

    def value(self, t: float) -> float:
        a = self.amplitude
        t1 = self.start + self.ramp
        t2 = t1 + self.hold
        t3 = t2 + self.ramp
        if t <= self.start or t >= t3:
            return 0.0
        if t < t1:
            return a * (t - self.start) / self.ramp
        if t <= t2:
            return a
        return a * (t3 - t) / self.ramp


#: Longest run [s]: the logs are preallocated (one hour at 12 ms is 300k samples, about 0.2 GB).
MAX_DURATION = 3600.0
#: Smallest plant step [s]: 120 RK4 steps per 12 ms inner period. Below it the fused integrator's
#: generated C grows past several MB and takes minutes to compile, for no accuracy gain (the
#: closed-loop metrics at 1 and 3 ms already agree to 1e-9).
MIN_PLANT_DT = 1e-4


@dataclass(frozen=True)
class SimulationConfig:
    duration: float = spec(gt=0, le=MAX_DURATION, doc="s")
    plant_dt: float = spec(ge=MIN_PLANT_DT, le=0.012, doc="s; must divide the inner period")
    seed: int = spec(ge=0)


@dataclass(frozen=True)
class InitialConfig:
    position: tuple[float, ...] = spec(len=3, doc="m")
    load_angles: tuple[float, ...] = spec(len=2, doc="rad")


@dataclass(frozen=True)
class Scenario:
    """A closed-loop scenario (see ``scenarios/paper.toml``)."""

    trajectory: TrajectoryConfig
    simulation: SimulationConfig
    initial: InitialConfig
    disturbance: tuple[Pulse, ...] = ()
    plant: dict[str, float] = field(default_factory=dict)

    def peak_acceleration(self) -> float:
        """Largest |reference acceleration| along a leg [m/s^2] (legs are axis-aligned)."""
        _, a1 = _smooth_step_peaks()
        return self.trajectory.side / self.trajectory.leg_time**2 * a1

    def check_polytope(self, accel_max: float) -> None:
        """Raise if the reference leaves the outer model's polytope |d2x|, |d2y| <= accel_max."""
        acc = self.peak_acceleration()
        if acc > accel_max + 1e-12:
            raise ConfigError(
                f"trajectory.leg_time: the peak reference acceleration {acc:.3f} m/s^2 leaves the "
                f"polytope |d2x|, |d2y| <= {accel_max:g} m/s^2 of the outer model (lengthen the legs)"
            )

    def validate(self, prefix: str) -> None:
        # The paper's polytope (Sec. 6: 1 m/s^2); run_closed_loop checks the configured one too.
        self.check_polytope(1.0)
        for key, factor in self.plant.items():
            if factor <= 0:
                raise ConfigError(f"plant.{key}: a scale factor must be positive, got {factor}")

    def to_dict(self) -> dict:
        return to_table(self)

    def with_plant(self, overrides: dict[str, float]) -> Scenario:
        import dataclasses

        return dataclasses.replace(self, plant=dict(overrides))

    def shortened(self, duration: float) -> Scenario:
        """The same scenario with another duration [s], validated like the file's."""
        data = self.to_dict()
        data["simulation"]["duration"] = duration
        return from_table(Scenario, data)

    def check_timing(self, inner_Ts: float) -> None:
        """Raise unless the plant step divides the inner period and the run lasts one period."""
        sim = self.simulation
        ratio = inner_Ts / sim.plant_dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ConfigError(
                f"simulation.plant_dt: {sim.plant_dt:g} s must divide the inner period "
                f"{inner_Ts:g} s (e.g. {inner_Ts / max(1, round(ratio)):g} s)"
            )
        if sim.duration < inner_Ts:
            raise ConfigError(
                f"simulation.duration: {sim.duration:g} s is shorter than one inner period "
                f"({inner_Ts:g} s)"
            )


def default_scenario_path() -> Path:
    return Path(str(resources.files("tiltrotor") / "scenarios" / "paper.toml"))


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate a scenario TOML file (the paper scenario by default)."""
    data = read_toml(path if path is not None else default_scenario_path())
    return from_table(Scenario, data)


class Trajectory:
    """The reference of a scenario: positions, yaw and their derivatives at any time.

    ``planar(t)`` -> (2, 3): [x, dx, d2x], [y, dy, d2y]; ``inner(t)`` -> (2, 5): z and psi with
    four derivatives. Corners: (0,0), (s,0), (s,s), (0,s).
    """

    def __init__(self, cfg: TrajectoryConfig, z0: float = 0.0):
        self.cfg = cfg
        s = cfg.side
        self.corners = np.array([[0, 0], [s, 0], [s, s], [0, s], [0, 0]], dtype=float)
        self.z0 = z0
        self.t_legs = []
        t = cfg.hover_time
        for k in range(4):
            self.t_legs.append(t)
            t += cfg.leg_time
            if k < 3:
                t += cfg.turn_time
        self.t_end = t

    def planar(self, t: float) -> np.ndarray:
        out = np.zeros((2, 3))
        out[:, 0] = self.corners[0]
        for k, t0 in enumerate(self.t_legs):
            if t <= t0:
                break  # later legs have not started
            delta = self.corners[k + 1] - self.corners[k]
            if t >= t0 + self.cfg.leg_time:
                out[:, 0] += delta  # completed leg
                continue
            out += np.outer(delta, smooth_step(t, t0, self.cfg.leg_time, 3))
        return out

    def inner(self, t: float) -> np.ndarray:
        c = self.cfg
        out = np.zeros((2, 5))
        t0 = self.t_legs[0]
        if t >= t0 + c.leg_time:
            out[0, 0] = c.climb
        elif t > t0:
            out[0] = c.climb * smooth_step(t, t0, c.leg_time)
        out[0, 0] += self.z0 + c.altitude
        for k in range(3):
            t_turn = self.t_legs[k] + c.leg_time
            if t <= t_turn:
                break
            if t >= t_turn + c.turn_time:
                out[1, 0] += math.pi / 2
            else:
                out[1] += (math.pi / 2) * smooth_step(t, t_turn, c.turn_time)
        return out
