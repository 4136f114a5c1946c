"""The pieces of :func:`~tiltrotor.sim.closed_loop.run_closed_loop` for a loop of one's own.

A user whose simulator owns the time loop (a game engine, hardware in the loop) drives our
controller with these, and gets the same metrics, figures and results files:

- :class:`~tiltrotor.sim.measuring.Sensor`: what the controller measures (the scenario's noise and
  delay, seeded as the run seeds it; a scenario's ``[[measurement]]`` chain is
  :class:`~tiltrotor.sim.sensor_chain.SensorChain`, fed every plant step's state, as
  ``run_closed_loop`` feeds it);
- :class:`~tiltrotor.sim.closed_loop.SafetyMonitor`: the scenario's safety envelope;
- :class:`~tiltrotor.control.outer_log.OuterLog`: the controller's ``info["outer"]`` gathered on the
  outer-step time base;
- :meth:`Results.from_arrays <tiltrotor.sim.results.Results.from_arrays>`: the run as Results,
  metrics computed;
- :func:`~tiltrotor.sim.closed_loop.initial_state`: where ``run_closed_loop`` starts a scenario
  (the one function both use);
- :class:`~tiltrotor.model.plant.ModelPlant` and :func:`~tiltrotor.interfaces.check_plant`: our
  model behind the plant seam, and the seam's conformance check.

Example: the paper scenario, flown by a loop of one's own (``plant`` any
:class:`~tiltrotor.interfaces.Plant`; this is what ``run_closed_loop(plant=plant,
loop="python")`` does, and it gives the same Results)::

    import numpy as np
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.design import get_design
    from tiltrotor.model.params import load_parameters
    from tiltrotor.sim.harness import (
        ModelPlant, OuterLog, Results, SafetyMonitor, Sensor, initial_state,
    )
    from tiltrotor.scenario.scenario import load_scenario

    scenario, config, params = load_scenario(), load_controller_config(), load_parameters()
    design, _ = get_design(params, config)
    plant = ModelPlant(params, dt=scenario.simulation.plant_dt)
    controller = CascadeController(params, design, config)
    controller.reset(design.trim)
    reference, sensor = scenario.reference(), Sensor.for_scenario(scenario)
    monitor = SafetyMonitor(scenario.safety, config.outer.E)
    Ts, n = config.inner.Ts, int(round(scenario.simulation.duration / config.inner.Ts))
    x = initial_state(plant.trim(), reference, scenario)
    X, U, REF = [x], [], []
    outer = OuterLog()
    for k in range(n):
        r = reference(k * Ts)
        u_cmd, info = controller.step(k * Ts, sensor(x), r)
        u, _ = plant.saturate(u_cmd)
        d = sum((f.force(k * Ts, x) for f in scenario.disturbance), np.zeros(3))
        x = plant.step(x, u, d, np.zeros(3), Ts)
        outer.record(info)
        X.append(x); U.append(u)
        REF.append([*r[0:3, 0], *info["attitude_reference"], r[3, 0]])
        if monitor(x, r[2:4], r[0:2]):
            break
    m = len(U)
    res = Results.from_arrays(
        np.arange(m + 1) * Ts, np.array(X), np.array([*U, U[-1]]), np.array([*REF, REF[-1]]),
        outer=outer.arrays(), scenario=scenario, config=config, params=params, design=design,
    )
    print(res.metrics["rms_xy"])

(The scenario's pulses act on the vehicle only; a wind acts through
``Wind.prepare(params, duration, Ts, rng)``, see ``run_closed_loop``.)
"""

from __future__ import annotations

from ..control.outer_log import OuterLog
from ..interfaces import Plant, check_plant
from ..model.plant import ModelPlant
from .closed_loop import SafetyMonitor, Sensor, initial_state
from .results import Results

__all__ = [
    "Plant",
    "check_plant",
    "ModelPlant",
    "Sensor",
    "SafetyMonitor",
    "OuterLog",
    "Results",
    "initial_state",
]
