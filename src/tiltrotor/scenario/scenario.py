"""Scenarios, validated from TOML: the reference (``[trajectory] type = "square"`` (the paper's,
the default for files without ``type``) or ``"hover"``), disturbances, the simulation, the
initial offsets, plant overrides and the safety envelope."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .._config import ConfigError, from_table, read_toml, spec, to_table
from ..model.layout import (
    ATTITUDE,
    ATTITUDE_RATE,
    LOAD,
    NX,
    POSITION,
    REF_PLANAR,
    REF_PSI,
    TILT,
    VELOCITY,
)
from .catalog import make_reference
from .measurement import Measurement, check_measurements
from .reference_checks import SLOWER, check_limits
from .references import MAX_DURATION, lemniscate_rate
from .sensors import SENSOR_TYPES, EstimatorConfig, SensorConfig, sensor_rows

__all__ = [
    "Scenario",
    "Pulse",
    "Step",
    "Sine",
    "Noise",
    "Wind",
    "DISTURBANCE_TYPES",
    "load_scenario",
    "shipped_scenarios",
    "default_scenario_path",
    "SafetyConfig",
    "SquareTrajectory",
    "HoverTrajectory",
    "TRAJECTORY_TYPES",
    "peak_acceleration",
    "check_polytope",
    "CheckedTrajectory",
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

    def validate(self, prefix: str) -> None:
        _check_planned(prefix, "leg_time", self.hover_time + 4 * self.leg_time + 3 * self.turn_time)


@dataclass(frozen=True)
class HoverTrajectory:
    """Hold ``position`` [m] and ``yaw`` [rad] (recoveries from offsets, gust studies)."""

    type: str = spec("hover", choices=("hover",))
    position: tuple[float, ...] = spec((0.0, 0.0, 0.0), len=3, doc="m")
    yaw: float = spec(0.0, doc="rad")


_YAW = ("head-on", "fixed", "look-at")
#: The longest measurement delay a noise entry may ask for [inner steps] (tr_sim.c holds as many).
MAX_DELAY_STEPS = 8


@dataclass(frozen=True, kw_only=True)
class _PathFlight:
    """What every path flown rest to rest shares: placement, laps, speed ramps, hover before and
    after, and the yaw mode."""

    center: tuple[float, ...] = spec((0.0, 0.0), len=2, doc="m")
    altitude: float = spec(0.0, doc="m")
    laps: float = spec(1.0, gt=0)
    ramp: float = spec(3.0, gt=0, doc="s: speed ramp at both ends")
    start: float = spec(1.0, ge=0, doc="s of hover before the motion")
    hold: float = spec(2.0, ge=0, doc="s of hover at the end")
    yaw: str = spec("head-on", choices=_YAW)
    yaw_value: float = spec(0.0, doc="rad (yaw = fixed)")
    look_at: tuple[float, ...] = spec((0.0, 0.0), len=2, doc="m (yaw = look-at)")
    yaw_rate_max: float = spec(1.5, gt=0, doc="rad/s: the reference's yaw rate must stay below")
    yaw_accel_max: float = spec(3.0, gt=0, doc="rad/s^2: and its yaw acceleration")


def _check_planned(prefix: str, key: str, seconds: float) -> None:
    """Refuse a trajectory longer than the longest run before its reference is built (a huge
    ``laps`` would otherwise build tables for hours)."""
    if not seconds <= MAX_DURATION:
        raise ConfigError(
            f"{prefix}.{key}: the trajectory would take {seconds:.4g} s, longer than the "
            f"longest run ({MAX_DURATION:g} s)"
        )


@dataclass(frozen=True, kw_only=True)
class CircleTrajectory(_PathFlight):
    """``laps`` of a circle flown rest to rest: the speed ramps up over ``ramp`` seconds."""

    radius: float = spec(gt=0, doc="m")
    speed: float = spec(gt=0, doc="m/s (cruise)")
    phase: float = spec(-math.pi / 2, doc="rad: start angle on the circle (default: below c)")
    direction: int = spec(1, ge=-1, le=1, doc="1 counter-clockwise, -1 clockwise")
    type: str = spec("circle", choices=("circle",))

    def validate(self, prefix: str) -> None:
        if self.direction == 0:
            raise ConfigError(f"{prefix}.direction: expected 1 or -1")
        moving = self.laps * 2 * math.pi * self.radius / self.speed
        _check_planned(prefix, "laps", self.start + moving + self.ramp + self.hold)


@dataclass(frozen=True, kw_only=True)
class HelixTrajectory(CircleTrajectory):
    """A circle that climbs ``climb`` metres per lap."""

    climb: float = spec(1.0, doc="m per lap")
    type: str = spec("helix", choices=("helix",))


@dataclass(frozen=True, kw_only=True)
class LemniscateTrajectory(_PathFlight):
    """Figure eight (lemniscate of Gerono) of ``width`` x ``height``: ``period`` s per loop at
    cruise, or ``speed``, the peak speed along the path at cruise (one of the two)."""

    width: float = spec(gt=0, doc="m")
    height: float = spec(gt=0, doc="m")
    period: float = spec(0.0, ge=0, doc="s per loop at cruise (or speed)")
    speed: float = spec(0.0, ge=0, doc="m/s: peak speed at cruise (or period)")
    type: str = spec("lemniscate", choices=("lemniscate",))

    def validate(self, prefix: str) -> None:
        if (self.period > 0) == (self.speed > 0):
            raise ConfigError(
                f"{prefix}.period: set either period (s per loop) or speed (m/s), not "
                f"{'both' if self.period > 0 else 'neither'}"
            )
        moving = self.laps * 2 * math.pi / lemniscate_rate(self)
        _check_planned(prefix, "laps", self.start + moving + self.ramp + self.hold)


@dataclass(frozen=True)
class Waypoint:
    """One waypoint: ``position`` [m], and whether to come to rest there (``stop``) and to fly
    the leg into it straight (``straight``: at rest at both of its ends)."""

    position: tuple[float, ...] = spec(len=3, doc="m: [x, y, z]")
    stop: bool = spec(False)
    straight: bool = spec(False)


@dataclass(frozen=True)
class WaypointsTrajectory:
    """Minimum-snap polynomials through ``points`` (or ``waypoint`` tables, with per-point
    ``stop`` and ``straight``), at rest at both ends, timed from the speed, acceleration and
    jerk limits (:class:`tiltrotor.scenario.waypoints.WaypointsReference`)."""

    points: tuple[tuple[float, ...], ...] = spec((), item_len=3, doc="m: [x, y, z] each")
    waypoint: tuple[Waypoint, ...] = spec((), doc="or tables with position, stop, straight")
    speed: float = spec(1.0, gt=0, doc="m/s")
    accel: float = spec(0.6, gt=0, doc="m/s^2 per axis")
    jerk: float = spec(1.0, gt=0, doc="m/s^3 per axis")
    corridor: float = spec(0.0, ge=0, doc="m: largest distance from the legs (0: none)")
    altitude: float = spec(0.0, doc="m added to every z")
    start: float = spec(1.0, ge=0, doc="s")
    hold: float = spec(2.0, ge=0, doc="s")
    yaw: str = spec("head-on", choices=_YAW)
    yaw_value: float = spec(0.0, doc="rad (fixed; head-on with no horizontal motion)")
    look_at: tuple[float, ...] = spec((0.0, 0.0), len=2, doc="m")
    yaw_rate_max: float = spec(1.5, gt=0, doc="rad/s")
    yaw_accel_max: float = spec(3.0, gt=0, doc="rad/s^2")
    type: str = spec("waypoints", choices=("waypoints",))

    def validate(self, prefix: str) -> None:
        if self.points and self.waypoint:
            raise ConfigError(f"{prefix}.waypoint: give either points or waypoint tables")
        n = len(self.points or self.waypoint)
        if n < 2:
            key = "waypoint" if self.waypoint else "points"
            raise ConfigError(f"{prefix}.{key}: expected at least 2 waypoints, got {n}")
        if self.waypoint and self.waypoint[0].straight:
            raise ConfigError(f"{prefix}.waypoint[0].straight: the first waypoint has no leg")


@dataclass(frozen=True)
class CsvTrajectory:
    """Time-stamped positions from a CSV file (columns t, x, y, z and optionally psi), fitted to
    C4 within ``tolerance`` of every sample (least-squares degree-9 splines at rest at both ends,
    :class:`tiltrotor.scenario.csv_path.CsvReference`)."""

    file: str = spec(doc="path of the CSV file (relative: to the scenario file)")
    # 1 mm: a motion-capture system's accuracy, a tenth of the vehicle's tracking error in the
    # shipped scenarios, and far above the rounding of values written with 4 or more decimals
    tolerance: float = spec(
        1e-3, gt=0, doc="m (x, y, z) and rad (psi): largest distance of the fit from a sample"
    )
    yaw_value: float = spec(0.0, doc="rad (without a psi column)")
    yaw_rate_max: float = spec(1.5, gt=0, doc="rad/s (of a psi column)")
    yaw_accel_max: float = spec(3.0, gt=0, doc="rad/s^2 (of a psi column)")
    type: str = spec("csv", choices=("csv",))

    def validate(self, prefix: str) -> None:
        if not Path(self.file).is_file():
            raise ConfigError(f"{prefix}.file: no such file {self.file!r}")


#: ``[trajectory] type = ...`` -> its table layout.
TRAJECTORY_TYPES = {
    "square": SquareTrajectory,
    "hover": HoverTrajectory,
    "circle": CircleTrajectory,
    "helix": HelixTrajectory,
    "lemniscate": LemniscateTrajectory,
    "waypoints": WaypointsTrajectory,
    "csv": CsvTrajectory,
}
TrajectoryConfig = (
    SquareTrajectory
    | HoverTrajectory
    | CircleTrajectory
    | HelixTrajectory
    | LemniscateTrajectory
    | WaypointsTrajectory
    | CsvTrajectory
)


def _on_channel(value: np.ndarray, channel: str) -> np.ndarray:
    """(m,) values on one axis of (m, 3) forces."""
    out = np.zeros((value.size, 3))
    out[:, "xyz".index(channel)] = value
    return out


@dataclass(frozen=True)
class Pulse:
    """A trapezoid force (the paper scenario's): ramps up over ``ramp``, holds, ramps down.
    Implements :class:`tiltrotor.interfaces.Disturbance`."""

    channel: str = spec(choices=("x", "y", "z"))
    start: float = spec(ge=0, doc="s")
    ramp: float = spec(gt=0, doc="s")
    hold: float = spec(ge=0, doc="s")
    amplitude: float = spec(doc="N")
    type: str = spec("pulse", choices=("pulse",))

    def force(self, t: float, x=None) -> np.ndarray:
        f = np.zeros(3)
        f["xyz".index(self.channel)] = self.value(t)
        return f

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

    def force_series(self, times: np.ndarray) -> np.ndarray:
        """:meth:`force` at many times at once, shape (m, 3) (the compiled loop's input)."""
        t = np.atleast_1d(np.asarray(times, dtype=float))
        a, t1 = self.amplitude, self.start + self.ramp
        t2 = t1 + self.hold
        t3 = t2 + self.ramp
        value = np.zeros(t.shape)
        # the branches of :meth:`value`, evaluated on the pulse's own samples only (a pulse is
        # short: a 50 s flight's three pulses cost 0.13 ms each per block on every sample)
        on = np.flatnonzero(~((t <= self.start) | (t >= t3)))  # a NaN time stays NaN
        w = t[on]
        value[on] = np.select(
            [w < t1, w <= t2], [a * (w - self.start) / self.ramp, a], a * (t3 - w) / self.ramp
        )
        return _on_channel(value, self.channel)


@dataclass(frozen=True)
class Step:
    """A force switched on at ``start`` through a ``ramp`` and held (a step gust)."""

    channel: str = spec(choices=("x", "y", "z"))
    start: float = spec(ge=0, doc="s")
    amplitude: float = spec(doc="N")
    ramp: float = spec(0.3, gt=0, doc="s")
    type: str = spec("step", choices=("step",))

    def force(self, t: float, x=None) -> np.ndarray:
        f = np.zeros(3)
        f["xyz".index(self.channel)] = self.amplitude * min(
            max((t - self.start) / self.ramp, 0.0), 1.0
        )
        return f

    def force_series(self, times: np.ndarray) -> np.ndarray:
        t = np.asarray(times, dtype=float)
        value = self.amplitude * np.minimum(np.maximum((t - self.start) / self.ramp, 0.0), 1.0)
        return _on_channel(value, self.channel)


@dataclass(frozen=True)
class Sine:
    """``amplitude`` sin(2 pi ``frequency`` (t - start) + ``phase``) from ``start`` on."""

    channel: str = spec(choices=("x", "y", "z"))
    amplitude: float = spec(doc="N")
    frequency: float = spec(gt=0, doc="Hz")
    start: float = spec(0.0, ge=0, doc="s")
    phase: float = spec(0.0, doc="rad")
    type: str = spec("sine", choices=("sine",))

    def force(self, t: float, x=None) -> np.ndarray:
        f = np.zeros(3)
        if t >= self.start:
            arg = 2 * math.pi * self.frequency * (t - self.start) + self.phase
            f["xyz".index(self.channel)] = self.amplitude * math.sin(arg)
        return f

    def force_series(self, times: np.ndarray) -> np.ndarray:
        t = np.asarray(times, dtype=float)
        arg = 2 * math.pi * self.frequency * (t - self.start) + self.phase
        value = np.where(t >= self.start, self.amplitude * np.sin(arg), 0.0)
        return _on_channel(value, self.channel)


@dataclass(frozen=True)
class Noise:
    """Gaussian state-measurement noise (the controller sees x + noise), with per-group standard
    deviations, and an optional measurement delay of ``delay_steps`` inner steps. It applies no force. Its
    randomness comes from ``simulation.seed`` (one stream per noise entry)."""

    position: float = spec(0.0, ge=0, doc="m (x, y, z)")
    attitude: float = spec(0.0, ge=0, doc="rad (phi, theta, psi)")
    tilt: float = spec(0.0, ge=0, doc="rad (alpha_R, alpha_L)")
    load_angle: float = spec(0.0, ge=0, doc="rad (gamma_1, gamma_2)")
    velocity: float = spec(0.0, ge=0, doc="m/s")
    rate: float = spec(0.0, ge=0, doc="rad/s (all angular rates)")
    delay_steps: int = spec(
        0, ge=0, le=MAX_DELAY_STEPS, doc="inner steps of measurement delay (the longest entry's)"
    )
    type: str = spec("noise", choices=("noise",))

    def force(self, t: float, x=None) -> np.ndarray:
        return np.zeros(3)

    def force_series(self, times: np.ndarray) -> np.ndarray:
        return np.zeros((np.size(times), 3))

    def std(self) -> np.ndarray:
        """Standard deviations of the state's entries [q, dq] (NX,)."""
        std = np.empty(NX)
        std[POSITION], std[ATTITUDE] = self.position, self.attitude
        std[TILT], std[LOAD] = self.tilt, self.load_angle
        std[VELOCITY] = self.velocity
        std[ATTITUDE_RATE.start :] = self.rate  # every angular rate
        return std


#: Strongest mean wind [m/s] (a category-5 hurricane sustains about 70 m/s): beyond it the drag
#: overflows instead of describing weather.
MAX_WIND_SPEED = 100.0


@dataclass(frozen=True)
class Wind:
    """A mean wind of ``mean_speed`` blowing towards ``direction`` plus Dryden turbulence
    (MIL-HDBK-1797, low altitude) of the given intensity, acting through quadratic drag on the
    vehicle and on the load (drag areas in the plant parameters). Seeded from
    ``simulation.seed``; built for the run by :meth:`prepare`."""

    mean_speed: float = spec(ge=0, le=MAX_WIND_SPEED, doc="m/s")
    direction: float = spec(0.0, doc="deg: the direction the wind blows towards, from +x")
    intensity: str = spec("light", choices=("none", "light", "moderate", "severe"))
    height: float = spec(10.0, gt=0, doc="m above ground for the turbulence scales")
    type: str = spec("wind", choices=("wind",))

    def force(self, t: float, x=None) -> np.ndarray:
        raise RuntimeError("wind: call prepare() to build the run's wind field first")

    def prepare(self, params, duration: float, dt: float, rng):
        """The run's :class:`tiltrotor.scenario.wind.WindDrag` (turbulence generated once)."""
        from .wind import WindDrag

        return WindDrag(self, params, duration, dt, rng)


#: ``[[disturbance]] type = ...`` -> its table layout (``pulse`` for files without ``type``).
DISTURBANCE_TYPES = {"pulse": Pulse, "step": Step, "sine": Sine, "noise": Noise, "wind": Wind}
DisturbanceConfig = Pulse | Step | Sine | Noise | Wind


# MAX_DURATION (from references): the longest run [s]; the logs are preallocated (one hour at
# 12 ms is 300k samples, about 0.2 GB), and no longer reference is built.
#: Smallest plant step [s]: 120 RK4 steps per 12 ms inner period. Below it the fused integrator's
#: generated C grows past several MB and takes minutes to compile, for no accuracy gain (the
#: closed-loop metrics at 1 and 3 ms already agree to 1e-9).
MIN_PLANT_DT = 1e-4


#: Seeds are stored as signed 64-bit integers (results attributes, campaign rows).
SEED_RANGE = (0, 2**63, "[0, 2**63)")
#: Plant engines of ``[simulation] engine``.
ENGINES = ("tiltrotor", "mujoco")


@dataclass(frozen=True)
class SimulationConfig:
    duration: float = spec(gt=0, le=MAX_DURATION, doc="s")
    # no fixed upper bound: check_timing requires it to divide the controller's inner period
    plant_dt: float = spec(ge=MIN_PLANT_DT, doc="s; must divide the inner period")
    seed: int = spec(0, int_range=SEED_RANGE, doc="stored as a 64-bit integer")
    # what integrates the plant: our Euler-Lagrange model, or MuJoCo on the exported MJCF (RK4 at
    # plant_dt, through the plant seam; needs the mujoco extra and [forces] model = "physical")
    engine: str = spec("tiltrotor", choices=ENGINES)


@dataclass(frozen=True)
class InitialConfig:
    """Offsets from rest on the reference at t = 0 (default: none)."""

    position: tuple[float, ...] = spec((0.0, 0.0, 0.0), len=3, doc="m")
    load_angles: tuple[float, ...] = spec((0.0, 0.0), len=2, doc="rad")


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
    initial: InitialConfig = field(default_factory=InitialConfig)
    disturbance: tuple[DisturbanceConfig, ...] = spec(
        (), variants=DISTURBANCE_TYPES, default_variant="pulse"
    )
    plant: dict[str, float] = field(default_factory=dict)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    # the sensor chain (scenario/measurement.py): none, every state exact and on time
    measurement: tuple[Measurement, ...] = spec(())
    # the vehicle's sensors and its estimator (scenario/sensors.py): none, the state is read
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    sensor: tuple[SensorConfig, ...] = spec((), variants=SENSOR_TYPES)

    def sensors(self) -> tuple:
        """The sensors this scenario flies: ``[estimator] sensors``' profile with the
        ``[[sensor]]`` rows over it (:func:`tiltrotor.scenario.sensors.sensor_rows`)."""
        return sensor_rows(self.estimator, self.sensor)

    def checked_trajectory(self) -> CheckedTrajectory:
        """The ``[trajectory]``'s reference with its checks, built once per trajectory (a
        campaign validates the same one for every run); a CSV file's anew (its content may
        change)."""
        if isinstance(self.trajectory, CsvTrajectory):
            return CheckedTrajectory(self.trajectory)
        return _checked_trajectory(self.trajectory)

    def reference(self, accel_max: float | None = None):
        """The reference (:class:`tiltrotor.interfaces.Reference`) of ``[trajectory]``; a
        built-in one checked against its limits (:meth:`CheckedTrajectory.check_limits`), and
        with ``accel_max`` [m/s^2] every one against the outer model's polytope over the run
        (:meth:`CheckedTrajectory.check_polytope`): one reference for both checks."""
        checked = self.checked_trajectory()
        if not isinstance(self.trajectory, CsvTrajectory):
            checked.check_limits()
        if accel_max is not None:
            checked.check_polytope(self.simulation.duration, accel_max)
        return checked.reference

    def validate(self, prefix: str) -> None:
        # The plant step bounds every sampled signal; check_timing checks the inner period too.
        self._check_sampling(self.simulation.plant_dt, "the plant step simulation.plant_dt")
        check_measurements(self.measurement, self.simulation.plant_dt)
        self._check_sensors()
        # The paper's polytope (Sec. 6: 1 m/s^2; run_closed_loop checks the configured one
        # too); then every built-in reference is checked: finite, C4, within its own limits.
        checked = self.checked_trajectory()  # one reference for both checks
        checked.check_polytope(self.simulation.duration, 1.0)
        checked.check_limits()
        for key, factor in self.plant.items():
            if factor <= 0:
                raise ConfigError(f"plant.{key}: a scale factor must be positive, got {factor}")

    def _check_sensors(self) -> None:
        """One row per sensor type; sensors only with an estimator, an EKF only with an IMU."""
        types = [r.type for r in self.sensor]
        for i, kind in enumerate(types):
            if kind in types[:i]:
                raise ConfigError(f"sensor[{i}].type: a second {kind!r} row (one per type)")
        rows = self.sensors()
        if self.estimator.type == "none" and rows:
            raise ConfigError(
                "estimator.type: 'none' reads the state; sensors need an estimator ('ekf')"
            )
        if self.estimator.type == "ekf" and not any(r.type == "imu" for r in rows):
            raise ConfigError("sensor: the EKF needs an IMU (a row of type 'imu' or a profile)")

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

    def _check_sampling(self, dt: float, what: str) -> None:
        """A sine disturbance sampled every ``dt`` [s] must lie below the Nyquist frequency
        1 / (2 dt), or it aliases into another, slower force than the one configured."""
        nyquist = 1.0 / (2.0 * dt)
        for i, d in enumerate(self.disturbance):
            if isinstance(d, Sine) and d.frequency >= nyquist:
                raise ConfigError(
                    f"disturbance[{i}].frequency: {d.frequency:g} Hz is not below the Nyquist "
                    f"frequency {nyquist:.4g} Hz of {what} = {dt:g} s (the force would alias)"
                )

    def check_timing(self, inner_Ts: float) -> None:
        """Raise unless the plant step divides the inner period, the run lasts one period and
        every sine disturbance lies below the Nyquist frequency of the inner period (the loop
        samples disturbances once per inner step and holds them over the plant steps)."""
        self._check_sampling(inner_Ts, "the inner period")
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


def peak_acceleration(reference, duration: float, dt: float = 0.01) -> float:
    """Largest heading-frame reference acceleration component [m/s^2], sampled every dt [s]
    over the reference and the run (the outer model's scheduling variable zeta)."""
    from .reference_checks import sample_reference

    t_end = max(float(reference.duration), duration)
    ts = np.arange(0.0, t_end + dt, dt)
    peak = 0.0
    for i in range(0, ts.size, 20000):
        r = sample_reference(reference, ts[i : i + 20000])
        acc, psi = r[:, REF_PLANAR, 2], r[:, REF_PSI, 0]
        c, s = np.cos(psi), np.sin(psi)
        along, across = c * acc[:, 0] + s * acc[:, 1], -s * acc[:, 0] + c * acc[:, 1]
        peak = max(peak, float(np.abs(along).max()), float(np.abs(across).max()))
    return peak


def check_polytope(reference, duration: float, accel_max: float, kind: str | None = None) -> None:
    """Raise ConfigError if the reference leaves the outer model's polytope
    |zeta_1|, |zeta_2| <= accel_max (sampled, heading frame); ``kind`` (the trajectory type)
    picks the setting the message names."""
    _raise_outside(peak_acceleration(reference, duration), accel_max, kind)


class CheckedTrajectory:
    """A ``[trajectory]``'s reference, built once from its (frozen) configuration, and the
    checks a scenario runs on it, each computed once: the outer model's polytope over a run
    (:meth:`check_polytope`) and the limits of the table (:meth:`check_limits`).

    Parameters
    ----------
    config : one of :data:`TRAJECTORY_TYPES`
        The validated ``[trajectory]`` table.
    """

    def __init__(self, config):
        self.config = config
        self.reference = make_reference(config)
        self._peak_accel: dict[float, float] = {}
        self._peaks: dict | None = None

    def peak_acceleration(self, duration: float) -> float:
        """:func:`peak_acceleration` [m/s^2] of the reference over a run of ``duration`` [s]."""
        if duration not in self._peak_accel:
            self._peak_accel[duration] = peak_acceleration(self.reference, duration)
        return self._peak_accel[duration]

    def check_polytope(self, duration: float, accel_max: float) -> None:
        """Raise ConfigError if the reference leaves |zeta_1|, |zeta_2| <= ``accel_max``
        [m/s^2] in a run of ``duration`` [s] (:func:`check_polytope`), naming the setting."""
        kind = self.config.type
        if kind == "lemniscate" and self.config.speed > 0:
            kind = "lemniscate-speed"  # timed by its speed: name the key the user set
        _raise_outside(self.peak_acceleration(duration), accel_max, kind)

    def check_limits(self) -> dict:
        """The reference's peaks, checked against the table's limits
        (:func:`tiltrotor.scenario.reference_checks.check_limits`; raises ConfigError)."""
        if self._peaks is None:
            self._peaks = check_limits(self.reference, self.config)
        return self._peaks


@lru_cache(maxsize=8)
def _checked_trajectory(config) -> CheckedTrajectory:
    """The :class:`CheckedTrajectory` of a built-in trajectory, by its configuration (a frozen,
    hashable dataclass)."""
    return CheckedTrajectory(config)


def _raise_outside(acc: float, accel_max: float, kind: str | None = None) -> None:
    if acc > accel_max + 1e-9:
        hint = SLOWER.get(kind or "", "") or "a slower reference"
        field_name = hint.split("trajectory.")[1].split()[0] if "trajectory." in hint else ""
        raise ConfigError(
            f"trajectory{'.' + field_name if field_name else ''}: the peak reference "
            f"acceleration {acc:.3f} m/s^2 leaves the polytope |d2x|, |d2y| <= {accel_max:g} "
            f"m/s^2 of the outer model (slow the reference down: {hint})"
        )


def default_scenario_path() -> Path:
    return Path(str(resources.files("tiltrotor") / "scenarios" / "paper.toml"))


def shipped_scenarios() -> list[str]:
    """Names of the scenarios that ship with the package (``tiltrotor run NAME``)."""
    return sorted(p.stem for p in default_scenario_path().parent.glob("*.toml"))


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate a scenario: a TOML file, or the name of a shipped one (``figure8``);
    the paper scenario by default."""
    if path is not None and not Path(path).is_file() and str(path) in shipped_scenarios():
        path = default_scenario_path().parent / f"{path}.toml"
    path = Path(path) if path is not None else default_scenario_path()
    data = read_toml(path)
    traj = data.get("trajectory")
    if isinstance(traj, dict) and traj.get("type") == "csv" and isinstance(traj.get("file"), str):
        file = Path(traj["file"]).expanduser()
        if not file.is_absolute():  # relative to the scenario file, not the working directory
            traj["file"] = str((path.parent / file).resolve())
    return from_table(Scenario, data)
