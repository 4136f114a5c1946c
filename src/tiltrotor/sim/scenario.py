"""Scenarios, validated from TOML: the reference (``[trajectory] type = "square"`` (the paper's,
the default for files without ``type``) or ``"hover"``), disturbances, the simulation, the
initial offsets, plant overrides and the safety envelope."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .._config import ConfigError, from_table, read_toml, spec, to_table
from .references import make_reference

__all__ = [
    "Scenario",
    "Pulse",
    "load_scenario",
    "default_scenario_path",
    "SafetyConfig",
    "SquareTrajectory",
    "HoverTrajectory",
    "TRAJECTORY_TYPES",
]


@dataclass(frozen=True)
class SquareTrajectory:
    """The paper's square (Sec. 6): side, leg and turn times, hover before, climb, altitude."""

    side: float = spec(gt=0, doc="m")
    leg_time: float = spec(gt=0, doc="s")
    turn_time: float = spec(gt=0, doc="s")
    hover_time: float = spec(ge=0, doc="s")
    climb: float = spec(doc="m")
    altitude: float = spec(doc="m")
    type: str = spec("square", choices=("square",))


@dataclass(frozen=True)
class HoverTrajectory:
    """Hold ``position`` [m] and ``yaw`` [rad] (recoveries from offsets, gust studies)."""

    type: str = spec("hover", choices=("hover",))
    position: tuple[float, ...] = spec((0.0, 0.0, 0.0), len=3, doc="m")
    yaw: float = spec(0.0, doc="rad")


#: ``[trajectory] type = ...`` -> its table layout.
TRAJECTORY_TYPES = {"square": SquareTrajectory, "hover": HoverTrajectory}
TrajectoryConfig = SquareTrajectory | HoverTrajectory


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
class SafetyConfig:
    """The safety envelope: a run that leaves it stops at once ("lost control", exit code 3)."""

    tilt_max: float = spec(1.0, gt=0, doc="rad: angle between body z and the vertical")
    load_angle_max: float = spec(1.2, gt=0, doc="rad: angle between the rope and the vertical")
    position_error_factor: float = spec(
        3.0, gt=0, doc="x E: |x|, |y| (and |z|) tracking error bound, in multiples of E_x, E_y"
    )


@dataclass(frozen=True)
class Scenario:
    """A closed-loop scenario (see ``scenarios/paper.toml``)."""

    trajectory: TrajectoryConfig = spec(variants=TRAJECTORY_TYPES, default_variant="square")
    simulation: SimulationConfig = spec()
    initial: InitialConfig = spec()
    disturbance: tuple[Pulse, ...] = ()
    plant: dict[str, float] = field(default_factory=dict)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def reference(self):
        """The reference object (``planar(t)``, ``inner(t)``) of ``[trajectory]``."""
        return make_reference(self.trajectory)

    def peak_acceleration(self, dt: float = 0.01) -> float:
        """Largest heading-frame reference acceleration component [m/s^2], sampled every dt [s]
        over the reference and the run (the outer model's scheduling variable zeta)."""
        ref = self.reference()
        t_end = max(ref.t_end, self.simulation.duration)
        peak = 0.0
        for t in np.arange(0.0, t_end + dt, dt):
            acc = ref.planar(t)[:, 2]
            psi = ref.inner(t)[1, 0]
            c, s = math.cos(psi), math.sin(psi)
            zeta = (c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1])
            peak = max(peak, abs(zeta[0]), abs(zeta[1]))
        return peak

    def check_polytope(self, accel_max: float) -> None:
        """Raise if the reference leaves the outer model's polytope |zeta_1|, |zeta_2| <= accel_max."""
        acc = self.peak_acceleration()
        if acc > accel_max + 1e-9:
            raise ConfigError(
                f"trajectory: the peak reference acceleration {acc:.3f} m/s^2 leaves the "
                f"polytope |d2x|, |d2y| <= {accel_max:g} m/s^2 of the outer model "
                "(slow the reference down, e.g. a longer trajectory.leg_time)"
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
