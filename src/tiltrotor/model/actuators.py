"""Actuator dynamics between the commands and the rigid-body model: rotor lag and position servos.

The paper's actuators are ideal: the thrusts f_R, f_L and the servo torques tau_alpha are the
model's inputs. ``[actuators.rotor]`` and ``[actuators.tilt]`` of a parameter file put real ones
in between (:class:`~tiltrotor.model.params.RotorLag`, :class:`~tiltrotor.model.params.PositionServo`):

Rotor lag (per rotor)
    The commanded thrust f_c, clamped to [thrust_min, thrust_max], is followed by the thrust
    state f: f' = clip((f_c - f) / tau, -slew, slew), tau = tau_up when f_c > f, else tau_down.
Position servo (per tilt joint)
    The input is the commanded angle alpha_c, clamped to [angle_min, angle_max]. The servo reads
    its own encoder, alpha_m = res floor(alpha / res + 1/2), ignores errors inside its deadband,
    demands the tilt rate v = clip(kp e, -slew, slew) and, through its velocity loop, the tilt
    acceleration a_d = kv (v - alpha'). It exerts the joint torque that realises a_d in the
    coupled dynamics, tau = S^-1 (a_d - ddq0_alpha) with S = (M^-1)_alpha,alpha and ddq0 the
    accelerations without servo torque, clipped to +-tilt_torque_max; the body takes the
    reaction through M. In the small, alpha'' = kp kv (alpha_c - alpha) - kv alpha': a first
    order lag of 1/kp with a velocity loop of 1/kv, or omega_n^2 = kp kv, 2 zeta omega_n = kv.

The actuated state is x_a = [q, dq, f_R, f_L] (22,): the rigid-body state of
:mod:`~tiltrotor.model.dynamics` and the rotor thrusts (unused, constant, when the thrust is not
lagged). The actuator parameters enter as a numeric vector (:func:`pack_actuators`, layout
:data:`ACTUATOR_LAYOUT`), so one compiled function serves every actuator set. The paper's
vehicle never comes here: its plant is the model of Sec. 2 itself.
"""

from __future__ import annotations

import math
from functools import cache

import casadi as ca
import numpy as np

from .dynamics import ND, NP, NQ, NU, NX, cholesky_solve_columns, symbolic_model
from .params import PlantParameters, PositionServo

__all__ = [
    "ACTUATOR_LAYOUT",
    "NA",
    "N_ROTOR",
    "NXA",
    "ROTOR_STATE_NAMES",
    "EFFORT_NAMES",
    "EFFORT_UNITS",
    "pack_actuators",
    "actuated_xdot_function",
    "actuated_interval_function",
    "actuated_rk4_step",
    "actuated_step_function",
]

#: Order of the numeric actuator vector (:func:`pack_actuators`): flags are 1.0 or 0.0.
ACTUATOR_LAYOUT = (
    "lagged",  # 1: the thrust is a state
    "tau_up",  # [s]
    "tau_down",  # [s]
    "thrust_slew",  # [N/s], 0: none
    "thrust_min",  # [N]
    "thrust_max",  # [N]
    "position",  # 1: position servos
    "kp",  # [1/s] position gain
    "kv",  # [1/s] velocity-loop gain
    "tilt_slew",  # [rad/s]
    "angle_min",  # [rad]
    "angle_max",  # [rad]
    "resolution",  # [rad], 0: exact encoder
    "deadband",  # [rad]
    "torque_max",  # [N m]
)
NA = len(ACTUATOR_LAYOUT)
N_ROTOR = 2
NXA = NX + N_ROTOR
ROTOR_STATE_NAMES = ("f_R", "f_L")
#: What the actuators exert, logged with an actuated plant: the rotor thrusts and servo torques.
EFFORT_NAMES = ("f_R", "f_L", "tau_alpha_R", "tau_alpha_L")
EFFORT_UNITS = ("N", "N", "N m", "N m")


def pack_actuators(params: PlantParameters) -> np.ndarray:
    """The numeric actuator vector (NA,) of a vehicle, in the order of :data:`ACTUATOR_LAYOUT`."""
    r, t = params.rotor, params.tilt
    values = {
        "lagged": float(r.lagged),
        "tau_up": r.tau_up,
        "tau_down": r.tau_down,
        "thrust_slew": r.slew,
        "thrust_min": params.thrust_min,
        "thrust_max": params.thrust_max,
        "position": 0.0,
        "kp": 0.0,
        "kv": 0.0,
        "tilt_slew": 0.0,
        "angle_min": 0.0,
        "angle_max": 0.0,
        "resolution": 0.0,
        "deadband": 0.0,
        "torque_max": params.tilt_torque_max,
    }
    if isinstance(t, PositionServo):
        kp, kv = t.response.gains()
        values |= {
            "position": 1.0,
            "kp": kp,
            "kv": kv,
            "tilt_slew": math.radians(t.slew_deg_s),
            "angle_min": math.radians(t.angle_min_deg),
            "angle_max": math.radians(t.angle_max_deg),
            "resolution": math.radians(t.encoder_resolution_deg),
            "deadband": math.radians(t.deadband_deg),
        }
    return np.array([values[k] for k in ACTUATOR_LAYOUT], dtype=float)


def _clip(v, lo, hi):
    return ca.fmin(ca.fmax(v, lo), hi)


def _rotor_rates(a: dict, f, f_c):
    """(thrust applied (2,), thrust-state derivative (2,)) of the rotor lag."""
    lagged = a["lagged"] > 0
    tau = ca.if_else(f_c > f, a["tau_up"], a["tau_down"])
    # a zero time constant never divides: the lag's branch is taken only when lagged
    raw = ca.if_else(lagged, (f_c - f) / ca.if_else(lagged, tau, 1.0), 0.0)
    slew = a["thrust_slew"]
    rate = ca.if_else(slew > 0, _clip(raw, -slew, slew), raw)
    return ca.if_else(lagged, f, f_c), rate


def _servo_demand(a: dict, alpha, dalpha, alpha_c):
    """The tilt acceleration (2,) [rad/s^2] the position servos demand."""
    res = a["resolution"]
    exact = res <= 0
    measured = ca.if_else(exact, alpha, res * ca.floor(alpha / ca.if_else(exact, 1.0, res) + 0.5))
    e = _clip(alpha_c, a["angle_min"], a["angle_max"]) - measured
    e = ca.sign(e) * ca.fmax(ca.fabs(e) - a["deadband"], 0.0)
    v = _clip(a["kp"] * e, -a["tilt_slew"], a["tilt_slew"])
    return a["kv"] * (v - dalpha)


@cache
def actuated_xdot_function() -> ca.Function:
    """``(xa (22,), u (4,), d (6,), p (NP,), a (NA,)) -> (xadot (22,), effort (4,))``: the
    actuated plant's state derivative and what its actuators exert (thrusts [N], servo
    torques [N m]). u holds the thrust commands and, by the tilt mode, the servo torques or
    the commanded tilt angles [rad]."""
    m = symbolic_model()
    parts = m.function("parts", ["q", "dq", "u", "d", "p"], {"M": m.M_fd, "rhs": m.rhs})
    xa, u = ca.SX.sym("xa", NXA), ca.SX.sym("u", NU)
    d, p, av = ca.SX.sym("d", ND), ca.SX.sym("p", NP), ca.SX.sym("a", NA)
    a = {k: av[i] for i, k in enumerate(ACTUATOR_LAYOUT)}
    q, dq, f = xa[0:NQ], xa[NQ:NX], xa[NX:NXA]
    f_c = _clip(u[0:2], a["thrust_min"], a["thrust_max"])
    thrust, f_rate = _rotor_rates(a, f, f_c)
    position = a["position"] > 0
    tau_in = ca.if_else(position, ca.SX.zeros(2), u[2:4])
    M, rhs = parts(q, dq, ca.vertcat(thrust, tau_in), d, p)
    tilt = slice(6, 8)  # the servo torques act on alpha_R, alpha_L only (B's last columns)
    E = ca.SX.zeros(NQ, 2)
    E[6, 0] = E[7, 1] = 1.0
    sol = cholesky_solve_columns(M, ca.horzcat(rhs, E))
    ddq0, minv_e = sol[:, 0], sol[:, 1:3]
    demand = _servo_demand(a, q[tilt], dq[tilt], u[2:4])
    tau_servo = ca.solve(minv_e[tilt, :], demand - ddq0[tilt])
    tau_servo = ca.if_else(position, _clip(tau_servo, -a["torque_max"], a["torque_max"]), 0.0)
    ddq = ddq0 + minv_e @ tau_servo
    effort = ca.vertcat(thrust, ca.if_else(position, tau_servo, tau_in))
    return ca.Function(
        "plant_act_xdot",
        [xa, u, d, p, av],
        [ca.vertcat(dq, ddq, f_rate), effort],
        ["xa", "u", "d", "p", "a"],
        ["xadot", "effort"],
    )


@cache
def actuated_rk4_step() -> ca.Function:
    """``plant_act_rk4_step(xa, u, d, p, a, h) -> (xa(t + h), effort at t)``: one RK4 step of
    h [s] with u and d held (SX)."""
    f = actuated_xdot_function()
    x, u = ca.SX.sym("xa", NXA), ca.SX.sym("u", NU)
    d, p, av, h = ca.SX.sym("d", ND), ca.SX.sym("p", NP), ca.SX.sym("a", NA), ca.SX.sym("h")
    k1, effort = f(x, u, d, p, av)
    k2 = f(x + h / 2 * k1, u, d, p, av)[0]
    k3 = f(x + h / 2 * k2, u, d, p, av)[0]
    k4 = f(x + h * k3, u, d, p, av)[0]
    return ca.Function(
        "plant_act_rk4_step",
        [x, u, d, p, av, h],
        [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), effort],
    )


def actuated_interval_function(n_sub: int) -> ca.Function:
    """``(xa, u, d, p, a, h) -> (xa(t + n_sub h), effort at t)``: n_sub RK4 steps of h [s] with
    u and d held (zero-order hold)."""
    step = actuated_rk4_step()
    X, U = ca.MX.sym("xa", NXA), ca.MX.sym("u", NU)
    D, P, A, H = ca.MX.sym("d", ND), ca.MX.sym("p", NP), ca.MX.sym("a", NA), ca.MX.sym("h")
    xk, effort0 = step(X, U, D, P, A, H)
    for _ in range(n_sub - 1):
        xk = step(xk, U, D, P, A, H)[0]
    return ca.Function(
        f"plant_act_rk4_x{n_sub}",
        [X, U, D, P, A, H],
        [xk, effort0],
        ["xa", "u", "d", "p", "a", "h"],
        ["xf", "effort"],
    )


@cache
def actuated_step_function() -> ca.Function:
    """``tr_plant_act_rk4(xa, u, d, p, a, h) -> (xf, effort)``: one RK4 step of h [s] of the
    actuated plant, under the name the compiled closed loop (``tr_sim.c``) calls."""
    step = actuated_interval_function(1)
    ins = [ca.MX.sym(step.name_in(i), *step.size_in(i)) for i in range(step.n_in())]
    return ca.Function("tr_plant_act_rk4", ins, step.call(ins), step.name_in(), step.name_out())
