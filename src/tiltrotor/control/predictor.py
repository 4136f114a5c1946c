"""Compensation of a known measurement delay: the state the sensor will report ``steps`` inner
steps from now, predicted now (issue 20).

A measurement that is ``steps`` inner steps old is carried forward over those steps with the
controller's nominal model (RK4, ``substeps`` per inner step, no external force) and the inputs
the controller applied in them, which it knows: the classic predictor for a known delay. The
loop then acts on the predicted state, so a delay it was told about costs it only the model's
prediction error (forces and parameters it does not know), not the phase of the delay.

The model step is ``tr_plant_rk4`` of :func:`tiltrotor.model.simulate.plant_step_functions`
(one RK4 step, parameters and step length as inputs): the one CasADi function both runtimes
call, ``steps x substeps`` times per inner step (:func:`predict` here, ``tiltrotor_predict``
in the C library), generated into the same file the compiled loop's plant is, so it is
compiled once for every delay, every vehicle and both uses.
"""

from __future__ import annotations

import numpy as np

from ..model.dynamics import ND

__all__ = ["predict"]


def predict(step, x, u_hist, p, Ts: float, substeps: int) -> np.ndarray:
    """x (20) carried over the inner steps of ``u_hist`` (4, steps; oldest first) of ``Ts``
    [s] each, ``substeps`` RK4 steps per inner step, with the compiled ``step``
    (``tr_plant_rk4``), no external force and the packed nominal parameters ``p``."""
    h = Ts / substeps
    x = np.asarray(x, dtype=float)
    d = np.zeros(ND)
    for j in range(u_hist.shape[1]):
        for _ in range(substeps):
            x = np.asarray(step(x, u_hist[:, j], d, p, h), dtype=float)
    return x
