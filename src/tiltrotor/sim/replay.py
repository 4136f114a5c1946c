"""The flight an exported C library replays (``tiltrotor export-c``): a recorded one, or a
scenario flown with the closed loop, and the export with it (:mod:`tiltrotor.native.export`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._config import ConfigError, from_table
from ..control.config import ControllerConfig
from ..control.design import get_design
from ..model.params import PlantParameters
from ..native.export import export_c
from ..scenario.scenario import Scenario, load_scenario
from .closed_loop import IncompleteRun, Sensor, compensated, run_closed_loop
from .replay_ekf import check_estimator_exportable, export_ekf_with_replay
from .results import Results

__all__ = ["replay_source", "export_with_replay"]


def replay_source(
    flight: str | Path | None = None, scenario: str | None = None, duration: float | None = None
) -> tuple[Results | None, Scenario]:
    """What to replay: a results file and the scenario it flew, or a scenario to fly.

    Parameters
    ----------
    flight : path, optional
        A results file (``tiltrotor run``); its scenario is the one in its metadata.
    scenario : str, optional
        Without ``flight``: a scenario TOML or shipped name (None: the paper's).
    duration : float, optional
        Without ``flight``: shorten that scenario to this length [s].

    Returns
    -------
    (Results or None, Scenario)
        The flight loaded (None: the scenario is to be flown) and its scenario.
    """
    if flight:
        res = Results.load(flight)
        return res, from_table(Scenario, res.meta["scenario"])
    sc = load_scenario(scenario)
    return None, sc if duration is None else sc.shortened(duration)


def export_with_replay(
    out: str | Path,
    scenario: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    flight: Results | None = None,
) -> tuple[int, int]:
    """Export the designed cascade as C into ``out`` with the replay of a flight.

    The library exported is the one that flew: with the measurement delay of the scenario's
    sensor compensated as :func:`~tiltrotor.sim.closed_loop.run_closed_loop` compensates it,
    and with the scenario's extended Kalman filter in front of it when it has one
    (:func:`~tiltrotor.sim.replay_ekf.export_ekf_with_replay`: the replay then feeds the
    sensors' readings).

    Parameters
    ----------
    out : path
        The export's directory (:func:`~tiltrotor.native.export.export_c`).
    scenario : Scenario
        The scenario flown: its reference is replayed and its sensor's delay compensated.
    config, params
        The controller configuration and the vehicle (designed with :func:`get_design`).
    flight : Results, optional
        The recorded flight whose states are replayed; None: fly ``scenario`` (a lost or
        interrupted flight replays as far as it went).

    Returns
    -------
    (int, int)
        The inner steps replayed and the measurement delay compensated [inner steps].

    Raises
    ------
    ConfigError
        If the flight holds no step to replay.
    """
    with_ekf = check_estimator_exportable(scenario, flight)  # the EKF in front of the cascade
    design = get_design(params, config)[0]
    config = compensated(config, Sensor.told_delay(scenario, Sensor.for_scenario(scenario).delay))
    if with_ekf:
        steps = export_ekf_with_replay(out, scenario, config, params, design, flight)
        return steps, config.inner.predict_steps
    if flight is None:
        try:
            flight = run_closed_loop(scenario, config, params, design=design)
        except IncompleteRun as exc:
            flight = exc.results
    if flight["t"].size < 2:
        raise ConfigError("--flight: the results hold no step to replay")
    reference = scenario.reference()
    t = flight["t"][:-1]  # the last sample has no step after it
    refs = np.array([reference(float(tk)) for tk in t])
    export_c(out, params, design, config, flight["x"][:-1], refs)
    return t.size, config.inner.predict_steps
