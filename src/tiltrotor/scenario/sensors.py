"""The vehicle's sensors and its estimator, as scenario tables: ``[estimator]`` and ``[[sensor]]``.

``[estimator] type = "ekf"`` puts the extended Kalman filter of :mod:`tiltrotor.sim.estimator`
between the sensors and the controller; ``"none"`` (the default) keeps the paper's state
feedback (the controller reads the state, through ``[[measurement]]`` and the ``noise``
disturbances if the scenario has them). The sensors come from a shipped profile
(``sensors = "mocap-lab"``, ``"rtk-outdoor"`` or ``"gnss-outdoor"``: ``params/sensors.toml``,
every number with its source) and the scenario's own ``[[sensor]]`` rows, each of which
replaces the profile's row of its ``type`` (or adds one)::

    [estimator]
    type = "ekf"
    sensors = "mocap-lab"

    [[sensor]]              # the load encoder of the profile, replaced by a coarser one
    type = "load"
    rate_hz = 100.0
    resolution = 0.005

Sensor types: ``imu`` (gyro and accelerometer: noise density, bias random walk, turn-on bias,
range), ``position`` (a position fix from ``mocap``, ``rtk`` or ``gnss``, with velocity),
``attitude`` (from motion capture), ``heading`` (a magnetometer's yaw), ``tilt`` (the servos'
encoders) and ``load`` (a two-axis encoder at the rope's attachment). Every sampled sensor has
a rate, a transport delay, a dropout probability per sample and outage windows; the position
fix also has glitches (a jump of its velocity and position with a probability per sample).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

from .._config import ConfigError, from_table, read_toml, spec
from .measurement import MAX_DELAY_MS

__all__ = [
    "Imu",
    "PositionFix",
    "AttitudeFix",
    "HeadingFix",
    "TiltEncoder",
    "LoadEncoder",
    "SENSOR_TYPES",
    "EstimatorConfig",
    "ESTIMATOR_TYPES",
    "sensor_profiles",
    "sensor_rows",
    "delayed_rows",
    "profiles_path",
]

_PROBABILITY = {"ge": 0, "lt": 1}


@dataclass(frozen=True, kw_only=True)
class _Sampled:
    """What every sampled sensor shares: rate, delay, dropouts and outages."""

    rate_hz: float = spec(ge=1, doc="Hz: samples per second (read at most once per inner step)")
    delay_ms: float = spec(0.0, ge=0, le=MAX_DELAY_MS, doc="ms: from sampling to arrival")
    dropout: float = spec(0.0, **_PROBABILITY, doc="probability that a sample is lost")
    outages: tuple[tuple[float, ...], ...] = spec(
        (), item_len=2, doc="s: [start, end) windows without samples"
    )

    def validate(self, prefix: str) -> None:
        for i, (start, end) in enumerate(self.outages):
            if not end > start:
                raise ConfigError(f"{prefix}.outages[{i}]: end {end:g} s must follow {start:g} s")


@dataclass(frozen=True, kw_only=True)
class Imu:
    """Gyro and accelerometer at the body origin, body axes. Each reading is the mean of the
    samples of one inner period (so the rate must reach the inner rate), with white noise of
    the given density, a bias that starts at a draw of ``*_bias_initial`` per axis and walks,
    and clipped to the range (each clipped reading counted)."""

    rate_hz: float = spec(gt=0, doc="Hz: sample rate")
    gyro_noise_density: float = spec(ge=0, doc="rad/s/sqrt(Hz)")
    gyro_bias_walk: float = spec(ge=0, doc="rad/s^2/sqrt(Hz): bias random walk")
    gyro_bias_initial: float = spec(0.0, ge=0, doc="rad/s: turn-on bias (std per axis)")
    gyro_range: float = spec(gt=0, doc="rad/s: full scale")
    accel_noise_density: float = spec(ge=0, doc="m/s^2/sqrt(Hz)")
    accel_bias_walk: float = spec(ge=0, doc="m/s^3/sqrt(Hz): bias random walk")
    accel_bias_initial: float = spec(0.0, ge=0, doc="m/s^2: turn-on bias (std per axis)")
    accel_range: float = spec(gt=0, doc="m/s^2: full scale")
    delay_ms: float = spec(
        0.0,
        ge=0,
        le=MAX_DELAY_MS,
        doc="ms: from sampling to arrival (PX4's other delays are relative to the IMU: 0)",
    )
    type: str = spec("imu", choices=("imu",))


@dataclass(frozen=True, kw_only=True)
class PositionFix(_Sampled):
    """A position fix (motion capture, RTK or plain GNSS) with its velocity."""

    source: str = spec(choices=("mocap", "rtk", "gnss"), doc="what it stands for")
    noise: tuple[float, ...] = spec(len=3, ge=0, doc="m: white noise std on x, y, z")
    velocity_noise: float = spec(gt=0, doc="m/s: white noise std of the velocity")
    glitch_probability: float = spec(0.0, **_PROBABILITY, doc="per sample")
    glitch_velocity: float = spec(0.0, ge=0, doc="m/s: the velocity jump of a glitch")
    glitch_position: float = spec(0.0, ge=0, doc="m: the position jump of a glitch")
    type: str = spec("position", choices=("position",))


@dataclass(frozen=True, kw_only=True)
class AttitudeFix(_Sampled):
    """The body's attitude (ZYX Euler angles) from motion capture."""

    noise: float = spec(ge=0, doc="rad: white noise std per angle")
    type: str = spec("attitude", choices=("attitude",))


@dataclass(frozen=True, kw_only=True)
class HeadingFix(_Sampled):
    """The yaw from a magnetometer (after its calibration and declination)."""

    noise: float = spec(ge=0, doc="rad: white noise std")
    type: str = spec("heading", choices=("heading",))


@dataclass(frozen=True, kw_only=True)
class TiltEncoder(_Sampled):
    """The two servo tilt angles, quantised to the encoder's resolution."""

    resolution: float = spec(gt=0, doc="rad: one count")
    type: str = spec("tilt", choices=("tilt",))


@dataclass(frozen=True, kw_only=True)
class LoadEncoder(_Sampled):
    """A two-axis encoder at the rope's attachment: gamma_1, gamma_2 quantised, plus noise."""

    resolution: float = spec(gt=0, doc="rad: one count")
    noise: float = spec(0.0, ge=0, doc="rad: white noise std (the rope's own flex)")
    type: str = spec("load", choices=("load",))


#: ``[[sensor]] type = ...`` -> its table layout.
SENSOR_TYPES = {
    "imu": Imu,
    "position": PositionFix,
    "attitude": AttitudeFix,
    "heading": HeadingFix,
    "tilt": TiltEncoder,
    "load": LoadEncoder,
}
SensorConfig = Imu | PositionFix | AttitudeFix | HeadingFix | TiltEncoder | LoadEncoder
ESTIMATOR_TYPES = ("none", "ekf")


@dataclass(frozen=True)
class EstimatorConfig:
    """``[estimator]``: which estimator reads the sensors, and the EKF's tuning.

    The process noise drives the model's rates (white accelerations: the model's error; the
    forces it does not know are the force estimate's) and the force estimate (a random walk);
    the biases walk as the IMU's table says. The model is the plant's own, so its rates' noise
    is small: with 30 times more on the velocity and 10 times more on the body rates the
    accelerometer's information went into the process noise and the load angles' error reached
    0.03 rad at hover; the defaults are tuned on the paper scenario with ``mocap-lab`` for a
    consistent filter (each normalised squared error's mean near 1,
    ``benchmarks/estimation.py``): with 0.01 m/s^2, 0.1 rad/s^2 and 0.01 rad/s^2 on the
    velocity, tilt and load rates the state's NEES was inside its 95 % bounds on 74-78 % of
    the samples (the filter overestimated its variance, most of all the velocity's and the
    tilt rates'); with 0.001, 0.005 and 0.0005, on 84-86 % (seeds 0-2, 50 s), and the load
    angles' rms error fell from 0.004-0.008 to 0.0008-0.0011 rad. The NEES of those (its mean
    15 of 20) showed the filter still underconfident, most of all in its load angles and pitch.
    A search over the six intensities (seeds 0-1, the NEES logged by the compiled loop,
    ``nees_state``) and a check against the envelope's body mass x1.2 and x0.8 cases on 10 seeds
    each chose 0.0005 on the velocity, 0.3 on the body rates, 0.00015 on the tilt rates and 1.0
    N/sqrt(s) on the force: inside on 91.6 % of the samples of seeds 2-9 (0.88-0.95; before
    87 %), rtk-outdoor 0.90-0.94, gnss-outdoor 0.90-0.93, the mass cases 10 and 5 of 10 seeds
    flown as before. Lower velocity noise (3e-5) reached 93-95 % but lost x1.2 on one seed and
    x0.8 on 7 (the filter trusting a model 20 % off); the force's 1.0 is what kept them.
    The start's priors matter outdoors:
    the accelerometer's turn-on bias, the force and a roll or pitch error are one unobservable
    combination at a constant attitude, so a loose prior (0.05 rad, 1 N) let a plain-GNSS flight start with a
    0.05 rad attitude error and be lost in 3.3 s.

    ``reset_timeout``: PX4's EKF2 resets its position and velocity to the GNSS after
    ``reset_timeout_max`` = 7 s without fusing them (``src/modules/ekf2/EKF/common.h``, a
    constant, not a parameter; its gates are ``EKF2_GPS_P_GATE`` and ``EKF2_GPS_V_GATE``, 5
    standard deviations). 7 s is PX4's budget of inertial dead reckoning between GNSS fixes;
    here, on motion capture at 120 Hz, a body 20 % heavier than the model had its fixes
    rejected from 0.5 s on and was lost at 7.1 s, so the default is the shorter 0.5 s (60
    rejected fixes in a row; a glitch is one, a dropout rejects none).

    ``thrust_noise`` and ``initial_thrust`` drive a vehicle with actuator dynamics' rotor
    thrusts (:mod:`tiltrotor.model.estimation`); its model is the plant's lag, so the noise is
    small: on the paper square with ``mocap-lab`` on the hardware vehicle (seed 0, the tilt
    offsets' walk crossing the servo's band in one time constant) 0.01, 0.1
    and 1 N/sqrt(s) gave rms_xy 0.042 / 0.042 / 0.045 m and rms_psi 0.016 / 0.015 / 0.018 rad,
    the load angles' estimate error rms 0.005-0.008 / 0.007 / 0.011-0.028 rad (0.01 let the
    load's NEES reach 2.4). The start's thrusts are the trim's, known to 0.1 N.

    ``initial_load``: without a load encoder nothing tells the filter where the load hangs at
    the start. 0.005 rad (hanging at rest) is kept: with it a start at 0.3-0.4 rad took 14-17 s
    to settle (the envelope's gamma_1 0.3, 0.4 and gamma_2 0.4 rad cases fail its 12 s); with
    0.1 rad (0.005 rad/s on the rates) they settle in 2-8 s, but a body mass off by 20 % (the
    envelope's mass.main_body x0.8, x1.2) then swings the load 0.59 / 0.63 rad (0.25 / 0.14 rad
    with 0.005; its criterion 0.3 rad), the load angles' rms error of the paper-mocap flight
    rises from 0.001 to 0.009 rad and the state's NEES inside its 95 % bounds falls from 86.8 %
    to 85.9 % (seed 0). Ten times the velocity noise (0.01) makes both kinds of case recover,
    at 76 % NEES.
    """

    type: str = spec("none", choices=ESTIMATOR_TYPES)
    sensors: str = spec("", doc="a shipped sensor profile (params/sensors.toml), or none")
    gate_probability: float = spec(
        0.9999, gt=0, lt=1, doc="chi-square gate: a consistent innovation passes this often"
    )
    reset_timeout: float = spec(
        0.5,
        gt=0,
        doc="s: a kind rejected this long resets to its reading (PX4 EKF2 reset_timeout_max)",
    )
    substeps: int = spec(1, int_range=(1, 9, "1..8"), doc="RK4 steps per inner period")
    covariance_steps: int = spec(
        1,
        int_range=(1, 9, "1..8"),
        doc="inner steps one covariance prediction covers (the mean: every step; 1 on a vehicle "
        "with actuator dynamics). 3 flies the paper on mocap-lab at 184-196x against 146-157x, "
        "but on mocap-lab loses the mass x1.2 case's 0.15 m and the released swing's recovery",
    )
    velocity_noise: float = spec(5e-4, gt=0, doc="m/s^2/sqrt(Hz) on the velocity")
    rate_noise: float = spec(0.3, gt=0, doc="rad/s^2/sqrt(Hz) on the body rates")
    tilt_rate_noise: float = spec(1.5e-4, gt=0, doc="rad/s^2/sqrt(Hz) on the tilt rates")
    load_rate_noise: float = spec(0.0005, gt=0, doc="rad/s^2/sqrt(Hz) on the load rates")
    angle_noise: float = spec(1e-4, gt=0, doc="m or rad/sqrt(Hz) on q (numerical floor)")
    force_noise: float = spec(1.0, gt=0, doc="N/sqrt(s): random walk of the force")
    initial_position: float = spec(0.1, gt=0, doc="m: std of the launch point")
    initial_yaw: float = spec(0.1, gt=0, doc="rad: std of the yaw at the launch point")
    initial_angle: float = spec(
        0.01, gt=0, doc="rad: std of the other angles at the start (levelled at the trim)"
    )
    initial_rate: float = spec(0.05, gt=0, doc="m/s, rad/s: std of the rates at the start")
    initial_load: float = spec(0.005, gt=0, doc="rad: std of the load's angles (hanging)")
    initial_load_rate: float = spec(
        0.005, gt=0, doc="rad/s: std of the load's rates at the start (released at rest)"
    )
    initial_force: float = spec(0.2, gt=0, doc="N: std of the force at the start")
    thrust_noise: float = spec(
        0.1, gt=0, doc="N/sqrt(s): on the rotor thrusts (a vehicle with actuator dynamics)"
    )
    initial_thrust: float = spec(
        0.1, gt=0, doc="N: std of the rotor thrusts at the start (a vehicle with a rotor lag)"
    )
    nees_every: int = spec(
        10,
        int_range=(1, 1001, "1..1000"),
        doc="inner steps between the samples of the state's NEES the run logs (its "
        "consistency against the true state; 1: every step, 3 % of the compiled loop's time)",
    )
    initial_gyro_bias: float = spec(0.02, gt=0, doc="rad/s: std at the start")
    initial_accel_bias: float = spec(0.2, gt=0, doc="m/s^2: std at the start")

    def validate(self, prefix: str) -> None:
        if self.sensors and self.sensors not in sensor_profiles():
            raise ConfigError(
                f"{prefix}.sensors: no shipped profile {self.sensors!r} "
                f"(expected one of {sorted(sensor_profiles())})"
            )


def profiles_path() -> Path:
    """The shipped sensor profiles (``params/sensors.toml``)."""
    return Path(str(resources.files("tiltrotor") / "params" / "sensors.toml"))


@cache
def sensor_profiles() -> dict[str, tuple]:
    """The shipped sensor profiles: name -> its rows (validated sensor tables)."""
    path = profiles_path()
    out = {}
    for name, table in read_toml(path).items():
        rows = []
        for i, row in enumerate(table.get("sensor", [])):
            where = f"{path.name}: {name}.sensor[{i}]"
            if row.get("type") not in SENSOR_TYPES:
                raise ConfigError(f"{where}.type: expected one of {sorted(SENSOR_TYPES)}")
            rows.append(from_table(SENSOR_TYPES[row["type"]], row, where))
        out[name] = tuple(rows)
    return out


def delayed_rows(rows: tuple, delay_ms: float) -> tuple:
    """The sensors ``rows`` with every reading arriving ``delay_ms`` later (the measurement
    delay of a ``noise`` disturbance, on a vehicle that flies on sensors)."""
    return tuple(dataclasses.replace(r, delay_ms=r.delay_ms + delay_ms) for r in rows)


def sensor_rows(estimator: EstimatorConfig, rows: tuple) -> tuple:
    """The sensors a scenario flies: its profile's rows, each replaced by the scenario's row of
    the same type, then the scenario's other rows (in their order)."""
    own = {r.type: r for r in rows}
    base = sensor_profiles()[estimator.sensors] if estimator.sensors else ()
    merged = [own.pop(r.type, r) for r in base]
    return tuple(merged + [r for r in rows if r.type in own])
