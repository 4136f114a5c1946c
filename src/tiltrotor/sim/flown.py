"""The flown plant: our model of the flown vehicle (checked to trim, kept for the latest
vehicles), and its side of the Python loop: its initial state with any actuator states, the
actuator logs, and one inner period of it (one plant step at a time through a sensor chain)."""

from __future__ import annotations

import numpy as np

from ..interfaces import plant_state
from ..model.dynamics import NU, NX
from ..model.layout import D_LOAD, D_VEHICLE
from ..model.params import PlantParameters
from ..model.plant import Plant

__all__ = ["flown_vehicle", "plant_start", "actuator_logs", "plant_interval"]

#: Flown vehicles :func:`flown_vehicle` keeps, the latest first to go last.
FLOWN_KEPT = 8
#: (nominal parameters, flown parameters, our model of them) by the nominal parameters' id and
#: the scenario's [plant] factors; the entry holds the nominal parameters, so their id stays
#: theirs while it is kept.
_FLOWN: dict = {}


def flown_vehicle(params: PlantParameters, overrides: dict) -> tuple[PlantParameters, Plant]:
    """``params`` scaled by the scenario's [plant] factors ``overrides`` and our model of that
    vehicle, checked to trim (raises :class:`~tiltrotor.model.params.ParameterError` or
    :class:`~tiltrotor.model.plant.TrimError` as :meth:`~.PlantParameters.scaled` and
    :meth:`~tiltrotor.model.plant.Plant.trim` do), for the latest :data:`FLOWN_KEPT` vehicles
    computed once: a campaign flies each run with every one of its controllers and a grid's
    runs share their vehicle, and the scaled copy's validation and the trim check took 1.3 ms
    of each flight."""
    key = (id(params), tuple(sorted(overrides.items())))
    kept = _FLOWN.get(key)
    if kept is not None and kept[0] is params:
        return kept[1], kept[2]
    plant_params = params.scaled(overrides) if overrides else params
    model = Plant(plant_params)
    model.trim()
    while len(_FLOWN) >= FLOWN_KEPT:
        _FLOWN.pop(next(iter(_FLOWN)))
    _FLOWN[key] = (params, plant_params, model)
    return plant_params, model


def plant_start(plant, x0: np.ndarray) -> np.ndarray:
    """The flown plant's initial state: the rigid-body ``x0`` (20,) followed by the plant's
    actuator states at its trim (a plant with ``actuator_states``, e.g. a rotor lag)."""
    if not getattr(plant, "actuator_states", ()):
        return x0.copy()
    return np.concatenate([x0, plant.actuator_trim(plant.trim())])


def actuator_logs(plant, log: dict) -> bool:
    """Allocate the actuator logs in ``log`` for a plant with actuator dynamics (rotor states
    and what the actuators exert); False for the paper's ideal actuators."""
    params = getattr(plant, "params", None)
    if not isinstance(params, PlantParameters) or params.ideal_actuators:
        return False
    n = log["x"].shape[0]
    log["effort"] = np.full((n, NU), np.nan)
    if getattr(plant, "actuator_states", ()):
        log["rotor_thrust"] = np.full((n, len(plant.actuator_states)), np.nan)
        log["rotor_thrust"][0] = plant.actuator_trim(plant.trim())
    return True


def plant_interval(flown, x, u, d, Ts: float, chain, t: float):
    """The plant over one inner period: the state after it and what the actuators exerted at
    its start (its ``last_effort``, or None). With a sensor chain the plant is stepped one
    plant step at a time, each state pushed through the chain."""
    if chain is None:
        x = plant_state(flown.step(x, u, d[D_VEHICLE], d[D_LOAD], Ts), t, x.size)
        return x, getattr(flown, "last_effort", None)
    effort = None
    for _ in range(int(round(Ts / chain.h))):
        x = plant_state(flown.step(x, u, d[D_VEHICLE], d[D_LOAD], chain.h), t, x.size)
        effort = getattr(flown, "last_effort", None) if effort is None else effort
        chain.push(x[:NX])
    return x, effort
