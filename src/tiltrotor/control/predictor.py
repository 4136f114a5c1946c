"""Compensation of a known measurement delay: the state the sensor will report ``steps`` inner
steps from now, predicted now (issue 20).

A measurement that is ``steps`` inner steps old is carried forward over those steps with the
controller's nominal model (RK4, ``substeps`` per inner step, no external force) and the inputs
the controller applied in them, which it knows: the classic predictor for a known delay. The
loop then acts on the predicted state, so a delay it was told about costs it only the model's
prediction error (forces and parameters it does not know), not the phase of the delay.
``tr_predict`` (:func:`predictor_function`) is one CasADi function that both runtimes call:
:class:`~tiltrotor.control.cascade.CascadeController` compiled, the C library generated.
"""

from __future__ import annotations

import casadi as ca

from ..model.dynamics import ND, NU, NX, pack_parameters
from ..model.params import PlantParameters
from ..model.simulate import rk4_interval_function

__all__ = ["predictor_function"]


def predictor_function(params: PlantParameters, Ts: float, steps: int, substeps: int):
    """``tr_predict(x (20), u_hist (4, steps)) -> x_hat (20)``: x carried forward ``steps``
    inner steps of ``Ts`` [s] with the inputs of ``u_hist`` (oldest first), the nominal model
    ``params`` and ``substeps`` RK4 steps per inner step (a loop in the generated code, not
    unrolled)."""
    if steps < 1:
        raise ValueError(f"predict_steps: at least 1 to build a predictor, got {steps}")
    rk4 = rk4_interval_function(substeps)
    p = ca.DM(pack_parameters(params))
    x, u = ca.MX.sym("x", NX), ca.MX.sym("u", NU)
    one = ca.Function("tr_predict_step", [x, u], [rk4(x, u, ca.DM.zeros(ND), p, Ts / substeps)])
    run = one.mapaccum("tr_predict_run", steps)
    X, U = ca.MX.sym("x", NX), ca.MX.sym("u_hist", NU, steps)
    out = run(X, U)
    return ca.Function("tr_predict", [X, U], [out[:, -1]], ["x", "u_hist"], ["x_hat"])
