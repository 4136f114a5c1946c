"""The plant of a vehicle with actuator dynamics, linearised for the margins (issue 31).

A vehicle whose actuators are not the paper's ideal ones (``[actuators]`` of its parameters:
:mod:`tiltrotor.model.actuators`) is flown with actuator states: the rotor thrusts behind their
lag and, with position servos, the tilt joints driven by the servo's own loop. Its plant inputs
are then the thrust commands and, by the tilt type, the servo torques or the commanded tilt
angles. :func:`plant_linearizations` takes the continuous Jacobians of that actuated model
(:func:`~tiltrotor.model.actuators.actuated_xdot_function`, exact, CasADi) at an operating
point, for the margins' :class:`~tiltrotor.analysis.margins.LinearCascade`, with:

- the servo's dead band and encoder quantisation left out (the small-signal servo law
  a_d = kv (kp (alpha_c - alpha) - alpha')): both are discontinuities whose derivative is zero
  almost everywhere, so a Jacobian through them would cut the servo loop, and the small signal
  of a margin lives inside them;
- the rotor lag linear with one time constant: the lag takes ``tau_up`` on a rising and
  ``tau_down`` on a falling thrust, which has no derivative where the command equals the
  thrust; the plant is linearised at each of the two (the small signal moves between them) and
  the margins take the worse (:mod:`tiltrotor.analysis.margins`);
- the slew and angle limits and the torque clip inactive (their interior, exact).

The state is x_a = [q, dq, f_R, f_L] (22,) with a rotor lag, [q, dq] (20,) without one (the
thrust is then its command); the first 20 entries are the measured rigid-body state.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from ..model.actuators import (
    ACTUATOR_LAYOUT,
    NXA,
    ROTOR_STATE_NAMES,
    actuated_xdot_function,
    pack_actuators,
)
from ..model.dynamics import pack_parameters
from ..model.layout import NX, TILT, U_NAMES
from ..model.params import PlantParameters, PositionServo

__all__ = [
    "POSITION_INPUT_NAMES",
    "LINEARIZATION_NOTE",
    "input_names",
    "state_names",
    "rotor_lag_cases",
    "linear_actuators",
    "plant_linearizations",
    "worst_case",
]

#: The plant inputs of a vehicle with position servos: thrust and tilt-angle commands [N, rad].
POSITION_INPUT_NAMES = ("f_c_R", "f_c_L", "alpha_c_R", "alpha_c_L")
#: What the linearisation of an actuated plant leaves out (printed with its margins).
LINEARIZATION_NOTE = (
    "actuator states in the plant; the servo dead band and encoder quantisation left out of "
    "the linearisation (slew, angle and torque limits inactive); the rotor lag linearised at "
    "tau_up and at tau_down, the worse margin reported"
)
_LINEAR = {"resolution": 0.0, "deadband": 0.0}  # the servo law without its discontinuities


def input_names(params: PlantParameters) -> tuple[str, ...]:
    """The names of the plant inputs (4,) of the vehicle ``params``."""
    return POSITION_INPUT_NAMES if isinstance(params.tilt, PositionServo) else U_NAMES


def state_names(params: PlantParameters) -> tuple[str, ...]:
    """The names of the actuator states after the rigid-body 20 (the rotor thrusts with a
    lag, else none)."""
    return ROTOR_STATE_NAMES if params.rotor.lagged else ()


def rotor_lag_cases(params: PlantParameters) -> tuple[float | None, ...]:
    """The rotor time constants [s] the plant is linearised at: ``tau_up`` and ``tau_down``
    (one if equal), or (None,) without a lag."""
    r = params.rotor
    if not r.lagged:
        return (None,)
    return (r.tau_up,) if r.tau_up == r.tau_down else (r.tau_up, r.tau_down)


def linear_actuators(params: PlantParameters, rotor_tau: float | None) -> np.ndarray:
    """The actuator vector (:data:`~tiltrotor.model.actuators.ACTUATOR_LAYOUT`) of the
    linearisation: the vehicle's, with the exact encoder, no dead band and the rotor lag's two
    time constants both ``rotor_tau`` [s] (None: no lag)."""
    a = dict(zip(ACTUATOR_LAYOUT, pack_actuators(params), strict=True)) | _LINEAR
    if rotor_tau is not None:
        a["tau_up"] = a["tau_down"] = float(rotor_tau)
    return np.array([a[k] for k in ACTUATOR_LAYOUT], dtype=float)


@cache
def _jacobian_function() -> ca.Function:
    f = actuated_xdot_function()
    xa, u, d, p, a = (ca.SX.sym(f.name_in(i), *f.size_in(i)) for i in range(f.n_in()))
    xdot = f(xa, u, d, p, a)[0]
    jac = [ca.jacobian(xdot, xa), ca.jacobian(xdot, u)]
    return ca.Function("plant_act_jacobians", [xa, u, d, p, a], jac)


def plant_linearizations(
    params: PlantParameters, xa: np.ndarray, u: np.ndarray, d: np.ndarray
) -> list[tuple[float | None, np.ndarray, np.ndarray]]:
    """Continuous-time Jacobians of the actuated plant at an operating point, one per rotor
    time constant of :func:`rotor_lag_cases`.

    Parameters
    ----------
    params : PlantParameters
        The flown vehicle (actuators not ideal).
    xa : ndarray
        The plant state: (22,) [q, dq, f_R, f_L] with a rotor lag, (20,) without.
    u : ndarray, shape (4,)
        The plant input held: thrust commands [N] and servo torques [N m] or angle commands
        [rad].
    d : ndarray, shape (6,)
        The forces on the vehicle and on the load [N].

    Returns
    -------
    list of (rotor_tau, Ac, Bc)
        rotor_tau [s] or None; Ac (n, n), Bc (n, 4) with n = xa.size.
    """
    n = np.size(xa)
    u = np.asarray(u, dtype=float).copy()
    full = np.concatenate([xa, u[:2]]) if n == NX else np.asarray(xa, dtype=float)
    if full.size != NXA:
        raise ValueError(f"xa: expected {NX} or {NXA} entries, got {n}")
    if isinstance(params.tilt, PositionServo):
        # without the dead band the servo error enters as sign(e) |e| = e, whose derivative
        # CasADi takes as sign(e)^2: 0 where the command equals the angle exactly (a trim):
        # the next double up gives the derivative 1 and changes nothing else
        same = u[2:4] == full[TILT]
        u[2:4] = np.where(same, np.nextafter(u[2:4], np.inf), u[2:4])
    out = []
    for tau in rotor_lag_cases(params):
        A, B = _jacobian_function()(
            full, u, d, pack_parameters(params), linear_actuators(params, tau)
        )
        out.append((tau, np.array(A)[:n, :n], np.array(B)[:n]))
    return out


def worst_case(cases: list[dict]) -> dict:
    """The worse of each figure of several plant linearisations' margins (each a
    :func:`~tiltrotor.analysis.margins.margins_at` dict): the largest spectral radius (and its
    slowest modes), per loop the smallest disk (all its fields) and delay margin, and the
    smallest sensor delay margin. The cases themselves under ``"cases"``."""
    worst = max(cases, key=lambda m: m["spectral_radius"])
    out = {
        "spectral_radius": worst["spectral_radius"],
        "spectral_radius_per_inner_step": worst["spectral_radius_per_inner_step"],
        "stable": all(m["stable"] for m in cases),
        "loops": {},
        "slowest_modes": worst["slowest_modes"],
    }
    for name in cases[0]["loops"]:
        loops = [m["loops"][name] for m in cases]
        disk = min(loops, key=lambda v: v["alpha"])
        out["loops"][name] = disk | {"delay_margin": min(v["delay_margin"] for v in loops)}
    out["sensor_delay_margin"] = min(m["sensor_delay_margin"] for m in cases)
    return out | {"cases": cases}
