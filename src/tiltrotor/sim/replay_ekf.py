"""The flight an exported flight computer replays (``tiltrotor export-c`` of a scenario with
``[estimator] type = "ekf"``): the sensor readings the filter was fed, the input applied, and the
estimate it gave, recorded from a flight of the closed loop, and the export with them
(:mod:`tiltrotor.native.export_ekf`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._config import ConfigError
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign
from ..model.layout import NX
from ..model.params import PlantParameters
from ..native.export_ekf import export_c_ekf, launch_point
from ..scenario.scenario import Scenario
from .closed_loop import IncompleteRun, prepare, run_closed_loop
from .estimator import ExtendedKalmanFilter, measured_kinds, trim_input
from .results import Results

__all__ = ["export_ekf_with_replay", "record_ekf_flight", "check_estimator_exportable"]


def check_estimator_exportable(scenario: Scenario, flight: Results | None) -> bool:
    """Whether the export carries the built-in EKF (the scenario's ``[estimator]``); refuse, in
    one line, a recorded flight whose controller read a user's Python estimator (the export
    has no C form of it, and replaying the true states would not be the flight)."""
    if scenario.estimator.type == "ekf":
        _check_imu_on_time(scenario)
        return True
    if flight is not None and "x_estimate" in flight.arrays:
        reason = flight.meta.get("loop_reason", "")
        name = (
            reason.split("estimator=")[1].split()[0].strip(",;()") if "estimator=" in reason else ""
        )
        raise ConfigError(
            f"estimator: the flight's estimator {name or '(a plug-in)'} is Python code the C "
            "export cannot carry; export-c exports the built-in EKF ([estimator] type = 'ekf')"
        )
    return False


def _check_imu_on_time(scenario: Scenario) -> None:
    """Refuse, in one line naming the field, an IMU whose readings arrive late: the exported
    filter (``tiltrotor_fc``) steps on the IMU reading of now, as PX4 measures every delay
    relative to the IMU; its replay check of such a flight failed (1.2e-2 in the estimate)."""
    from .measuring import Sensor

    if Sensor.for_scenario(scenario).delay:
        raise ConfigError(
            "disturbance: a noise delay_steps on a scenario with sensors delays the IMU too, "
            "which the exported filter cannot carry (it steps on the IMU reading of now)"
        )
    for i, row in enumerate(scenario.sensors()):
        if row.type == "imu" and row.delay_ms > 0:
            raise ConfigError(
                f"sensor[{i}].delay_ms: the exported filter steps on the IMU reading of now; "
                "give the other sensors' delays relative to the IMU (PX4's convention)"
            )


def _sensor_sizes(rows) -> dict:
    """The readings that may arrive at one step (the newest sample of each sensor: one per
    kind it reports) and those fused at one step of the buffer (a period's samples of a
    sampled sensor arrive over at most two steps at a fixed delay; the IMU's at its step)."""
    per_row = [(len(measured_kinds([r])), r.type == "imu") for r in rows]
    return {
        "step_readings": sum(m for m, _ in per_row),
        "max_readings": sum(m if imu else 2 * m for m, imu in per_row),
    }


def record_ekf_flight(
    scenario: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    design: ControllerDesign,
    flight: Results | None = None,
) -> tuple[dict, dict, dict]:
    """The filter, the sensors and the recorded flight :func:`export_c_ekf` takes.

    The readings are the run's sensors (a fresh :class:`~tiltrotor.sim.instruments.SensorSuite`
    of the scenario: the same draws) read from the flight's true states, inputs and forces,
    as both closed loops read them.

    Parameters
    ----------
    scenario, config, params, design
        The scenario (with ``[estimator] type = "ekf"``), the controller configuration (its
        delay compensated), the controller's nominal vehicle and its design.
    flight : Results, optional
        The flight to replay; None: fly ``scenario`` (a lost flight replays as far as it went).

    Returns
    -------
    (dict, dict, dict)
        The filter's start and tuning, the sensors' variances and sizes, the recorded flight
        (see :func:`~tiltrotor.native.export_ekf.export_c_ekf`).
    """
    setup = prepare(scenario, config, params, design=design, loop="python")
    ekf, suite = setup.estimator, setup.instruments
    if type(ekf) is not ExtendedKalmanFilter:  # a scenario's estimator is the built-in one
        raise ConfigError(f"estimator: {type(ekf).__qualname__} has no C form")
    if flight is None:
        try:
            flight = run_closed_loop(scenario, config, params, design=design)
        except IncompleteRun as exc:
            flight = exc.results
    n = flight["t"].size - 1
    if n < 1:
        raise ConfigError("--flight: the results hold no step to replay")
    first = setup.x0[:NX] if setup.chain is None else _chain_first(setup.chain, setup.x0)
    launch = launch_point(setup.sensor(first))
    x, u, d, d_load = flight["x"], flight["u"], flight["d"], flight["d_load"]
    if "rotor_thrust" in flight.arrays:  # a rotor lag: an actuated IMU reads its thrusts
        x = np.concatenate([x, flight["rotor_thrust"]], axis=1)
    suite.reset(setup.x0)
    readings, u_applied, variance = [], np.zeros((n, 4)), {}
    for k in range(n):
        u_applied[k] = trim_input(params, design.trim).u if k == 0 else u[k - 1]
        forces = np.concatenate([d[k - 1], d_load[k - 1]]) if k else np.zeros(6)
        step = suite.read(k, x[k], u_applied[k], forces)
        readings.append([(r.kind, float(r.time), np.asarray(r.value, dtype=float)) for r in step])
        for r in step:
            v = np.asarray(r.variance, dtype=float)
            if not np.array_equal(variance.setdefault(r.kind, v), v):
                raise ConfigError(
                    f"sensor: two sensors report {r.kind} with different noise; the export "
                    "carries one variance per kind"
                )
    missing = [kind for kind in ekf.kinds if kind not in variance]
    if missing:
        raise ConfigError(
            f"--duration: the replay holds no {missing[0]} reading (the export takes each "
            "kind's variance from the flight); replay a longer one"
        )
    sensors = {"variance": variance, **_sensor_sizes(scenario.sensors())}
    reference = scenario.reference()
    recorded = {
        "launch": launch,
        "readings": readings,
        "u_applied": u_applied,
        "estimate": np.asarray(flight["x_estimate"][:n], dtype=float),
        "references": np.array([reference(float(t)) for t in flight["t"][:n]]),
    }
    return ekf.compiled_form(design.trim), sensors, recorded


def _chain_first(chain, x0: np.ndarray) -> np.ndarray:
    """What a sensor chain delivers at the first step."""
    chain.reset(x0)
    return chain.read(0)


def export_ekf_with_replay(
    out: str | Path,
    scenario: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    design: ControllerDesign,
    flight: Results | None = None,
) -> int:
    """Export the cascade with the scenario's EKF into ``out`` with the replay of a flight
    (:func:`record_ekf_flight`); returns the steps replayed."""
    filt, sensors, recorded = record_ekf_flight(scenario, config, params, design, flight)
    export_c_ekf(out, params, design, config, filt, sensors, recorded)
    return len(recorded["readings"])
