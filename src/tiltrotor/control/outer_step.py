"""The outer step (Sec. 4) as two CasADi functions: the one source of every runtime.

``tr_outer_pre`` (:func:`pre_function`) takes the measured state, the planar reference and the
loop's memory and returns the heading-frame error state (load angles re-expressed at the trim
attitude, the integral states rotated into the heading frame, the one-step delay prediction),
the vertex weights' clip flag, K(zeta) of (26), the tightened half-widths, and the condensed QP
of the planner (terminal rows without the support of R_Np, which the runtimes subtract from
``AfW``). ``tr_outer_post`` (:func:`post_function`) takes the plan's first input and the nominal
state the mismatch refers to and returns Delta Upsilon = K(zeta) e_hat + g_0 clipped to V and to
the rate limit, Upsilon rotated back, the attitude of eq. (13) within the tilt bound, and the
next integral.

The Python runtime (:class:`~tiltrotor.control.outer.OuterController`) calls the compiled
functions and solves the QP with DAQP; the C library (:mod:`tiltrotor.native.sources`)
generates the same functions into its sources and solves the QP in C. Between the two, only the
QP solve and the fallback bookkeeping are written twice, and tests pin them to each other.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..model.dynamics import pack_parameters, symbolic_model
from ..model.kinematics import equivalent_load_angles
from ..model.layout import (
    DQ_SLICE,
    GAMMA_1,
    GAMMA_2,
    MEM_DELTA_UPSILON,
    MEM_DHAT,
    MEM_HAS_UPSILON,
    MEM_HISTORY,
    MEM_INTEGRAL,
    MEM_NOMINAL,
    MEM_PREDICTION,
    MEM_UPSILON,
    MEMORY_SIZE,
    N_ERROR,
    N_Q1,
    NU,
    NX,
    PLANAR,
    PLANAR_SIZE,
    PLANAR_VELOCITY,
    PSI,
    Q_SLICE,
    ROLL_PITCH,
    X,
    Y,
    planar_entries,
)
from ..model.params import PlantParameters
from .outer_model import (
    extended_pair,
    response_forcing,
    response_lift,
    vertex_weight_expressions,
)

__all__ = [
    "PRE_OUTPUTS",
    "GAIN_OUTPUTS",
    "NOMINAL_OUTPUTS",
    "POST_OUTPUTS",
    "clip",
    "mismatch_gain_expr",
    "known_terms_function",
    "pre_function",
    "post_function",
    "attitude_inversion",
]

#: Outputs of ``tr_outer_pre``, in the order the C glue reads them.
PRE_OUTPUTS = (
    "err",
    "x0",
    "clipped",
    "K",
    "tE",
    "tV",
    "err_meas",
    "A",
    "B",
    "dhat",
    "H",
    "f",
    "C",
    "lower",
    "upper",
    "PhiX",
    "Gam",
    "AfW",
)
#: The outputs of a planner without a QP (the gain-only K(zeta) e).
GAIN_OUTPUTS = PRE_OUTPUTS[:10]
#: The stochastic tube's further outputs: its QP from the propagated nominal state z (the
#: recovery initialisation's fallback), which differs from the QP from the measured error
#: (``x0``, ``f``, ``lower``, ``upper``, ``PhiX``) in these entries only.
NOMINAL_OUTPUTS = ("x0_z", "f_z", "lower_z", "upper_z", "PhiX_z")
#: Outputs of ``tr_outer_post``.
POST_OUTPUTS = (
    "attitude",
    "upsilon",
    "delta_upsilon",
    "integral_next",
    "saturated",
    "prediction",
    "demand",
    "nominal_next",
)


def clip(x, lo, hi):
    """x clipped to [lo, hi] elementwise, NaN kept (as numpy's clip): C's fmin and fmax drop
    NaN, which would turn a non-finite command into a saturated finite one."""
    return ca.if_else(x < lo, lo, ca.if_else(x > hi, hi, x))


def mismatch_gain_expr(A, B, P, R):
    """Eq. (26) on CasADi expressions: K = -(R + B' P B)^-1 B' P A (the numeric form for the
    offline design is :func:`tiltrotor.control.lmi.mismatch_gain`)."""
    return -ca.solve(R + B.T @ P @ B, B.T @ P @ A)


def known_terms_function(params: PlantParameters) -> ca.Function:
    """(q, dq, u) -> (n_x, n_y, f_z^B): known terms of (11)-(13) from the outer model (8).

    n_xy = [C_q2 dq2 + mu_q2 dq2 + G_q2]_{x,y} - F_xy, with only the outer rates (decoupled model),
    F_xy the inertial x, y components of R_B^I [f_x^B, f_y^B, 0].
    """
    m = symbolic_model()
    pn = ca.DM(pack_parameters(params))
    dq2 = ca.vertcat(m.dq[X], m.dq[Y], ca.SX.zeros(N_Q1), m.dq[GAMMA_1], m.dq[GAMMA_2])
    r_r, r_l = m.thrust_directions()
    fb = r_r * m.u[0] + r_l * m.u[1]
    Fxy = m.R[PLANAR, PLANAR] @ fb[PLANAR]
    bias = ca.substitute(m.bias + m.G, m.dq, dq2)[PLANAR]
    out = ca.substitute(ca.vertcat(bias - Fxy, fb[2]), m.p, pn)
    return ca.Function("outer_known", [m.q, m.dq, m.u], [out])


def attitude_inversion(ups, known, psi, tilt_max=None):
    """Eq. (13): the roll and pitch realising the inertial planar force ``ups`` (2) given the
    known terms ``known`` = (n_x, n_y, f_z^B) at yaw ``psi``; returns (phi, theta, saturated).
    Without vertical thrust the attitude is level and saturated; with ``tilt_max`` both angles
    are clipped to it (and saturated is set when that acts)."""
    f_z = known[2]
    a1, a2 = ups[0] + known[0], ups[1] + known[1]
    usable = f_z > 1e-6  # eq. (13) undefined without vertical thrust: level, saturated
    fz = ca.if_else(usable, f_z, 1.0)
    arg_phi = (ca.sin(psi) * a1 - ca.cos(psi) * a2) / fz
    phi = ca.asin(clip(arg_phi, -1.0, 1.0))
    arg_theta = (ca.cos(psi) * a1 + ca.sin(psi) * a2) / (fz * ca.cos(phi))
    theta = ca.asin(clip(arg_theta, -1.0, 1.0))
    sat = ca.logic_or(ca.fabs(arg_phi) > 1, ca.fabs(arg_theta) > 1)
    phi, theta = ca.if_else(usable, phi, 0.0), ca.if_else(usable, theta, 0.0)
    sat = ca.if_else(usable, sat, 1)
    if tilt_max is not None:
        over = ca.logic_or(ca.fabs(phi) > tilt_max, ca.fabs(theta) > tilt_max)
        phi = ca.if_else(over, clip(phi, -tilt_max, tilt_max), phi)
        theta = ca.if_else(over, clip(theta, -tilt_max, tilt_max), theta)
        sat = ca.logic_or(sat, over)
    return phi, theta, sat


def _heading(psi):
    """The inertial -> heading-frame rotation (2 x 2) at yaw psi."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(ca.horzcat(c, s), ca.horzcat(-s, c))


#: Common subexpressions evaluated once: the same operations on the same operands, so the same
#: numbers, and less C for the compiler to read: the paper design's pre step has 10 % fewer
#: instructions (12,482 -> 11,252; at -O2 gcc finds them itself, the step is as fast).
_CSE = {"cse": True}


def pre_function(outer) -> tuple[ca.Function, dict]:
    """``tr_outer_pre(x (20), planar (6), mem)`` of one outer controller, with the sizes the
    runtimes need (``nv``, ``ncon``, ``nF``, ``nafw`` and the terminal facets ``F``).

    ``planar`` = [x, dx, d2x, y, dy, d2y] of the reference; ``mem`` = [integral (2), Upsilon in
    flight (2, inertial), whether it exists, the previous Delta Upsilon (2, heading frame), the
    previous step's ``prediction`` of the error measured now (10), the disturbance estimate
    (2, inertial), the stochastic tube's nominal state (10), the Upsilon before the one in
    flight (pairs, newest first)] (:data:`MEMORY_SIZE`).

    With ``prediction = "delay"`` the planning state ``err`` is the error predicted
    ``delay_steps`` ahead (10). With ``"response"`` (issue 31) it is the error measured now and
    the past effective commands, [e, c_{k-1}, ..., c_{k-n+1}] (10 + 2 (n - 1) for n taps), the
    state of the model the design extended
    (:func:`~tiltrotor.control.outer_model.extended_model`).

    With ``disturbance_gain`` L > 0 (offset-free MPC, issue 21) the loop estimates a planar
    force d [N] that enters like Delta Upsilon, e+ = A e + B (Delta Upsilon + d) + w: the
    residual of the last prediction, r = e_meas - prediction, updates d_hat += L B^+ r (B^+ the
    least-squares inverse of B(zeta)), so d_hat is a first-order filter of d with pole 1 - L,
    whatever the loop does. The plan is made for the effective input Delta Upsilon + d_hat (in
    V, rate limited), the command applied is that minus d_hat, and every prediction carries
    d_hat: a constant force is estimated instead of being left in W. Output ``dhat`` is the
    updated estimate (inertial: it rotates with the heading as the integrals do). With
    ``rate_weight`` the QP's cost also weighs the change of the command, sum_j w_j (g_0,j -
    Delta Upsilon_prev,j)^2 (a damping of the command's step-to-step oscillation). A planner with ``qp_expressions(iota, x0)`` (the
    tube and the nominal MPC, :class:`~tiltrotor.control.mpc.TubeMPC`) adds its condensed QP;
    one without (the gain-only planner) has :data:`GAIN_OUTPUTS` only. The stochastic tube
    (issue 34) plans from the measured error and adds :data:`NOMINAL_OUTPUTS`, its QP from
    the nominal state z the last plan predicted for now (``mem`` holds it; z = err before
    the first step), which the runtimes solve only when the first QP is infeasible.
    """
    cfg, lpv = outer.cfg, outer.lpv
    x = ca.SX.sym("x", NX)
    pr = ca.SX.sym("planar", PLANAR_SIZE)
    mem = ca.SX.sym("mem", MEMORY_SIZE)
    Rt = _heading(x[PSI])
    e_pos = Rt @ (x[PLANAR] - pr[planar_entries(0)])
    e_vel = Rt @ (x[PLANAR_VELOCITY] - pr[planar_entries(1)])
    zeta = Rt @ pr[planar_entries(2)]
    att_trim = outer.q_trim[ROLL_PITCH]
    gam, dgam = equivalent_load_angles(x[Q_SLICE], x[DQ_SLICE], att_trim, outer.rope_length)
    g_ref = ca.DM(lpv.gamma_eq) + ca.DM(outer.S_gamma) @ zeta
    # The integrals are kept in the inertial frame (they reject inertial disturbances) and
    # rotated into the heading frame with the errors: integrating heading-frame errors would
    # turn the accumulated integral with the vehicle at every corner.
    err = ca.vertcat(e_pos, gam - g_ref, e_vel, dgam, Rt @ mem[MEM_INTEGRAL])
    err_meas = err  # the error as measured now (E is judged on it)
    iota, clipped = vertex_weight_expressions(zeta, lpv.accel_max)
    A = sum(iota[i] * ca.DM(lpv.A[i]) for i in range(4))
    B = sum(iota[i] * ca.DM(lpv.B[i]) for i in range(4))
    d_hat = Rt @ mem[MEM_DHAT]  # heading frame
    in_flight = mem[MEM_HAS_UPSILON] > 0
    if cfg.disturbance_gain > 0:
        residual = err_meas - mem[MEM_PREDICTION]
        update = cfg.disturbance_gain * ca.solve(B.T @ B, B.T @ residual)
        d_hat = d_hat + ca.if_else(in_flight, update, ca.DM.zeros(2))  # none before a step
    ups_tr = ca.DM(lpv.upsilon_gain) @ zeta
    taps = outer.design.taps
    if taps is not None:
        # The response model (issue 31): no prediction; the plan starts from the error now and
        # the past effective commands (the inertial Upsilon in the heading frame now, less
        # the trim's, plus the estimate: the model's input), 0 before the first step.
        past = [mem[MEM_UPSILON]]
        past += [mem[MEM_HISTORY][2 * j : 2 * j + 2] for j in range(taps.shape[0] - 2)]
        eff = [ca.if_else(in_flight, Rt @ c - ups_tr + d_hat, ca.DM.zeros(2)) for c in past]
        err = ca.vertcat(err, *eff[: taps.shape[0] - 1])
    elif cfg.delay_steps:
        # The command issued now is realised one outer step later (smooth-step shaper):
        # predict the error at that time with the outer model and the command in flight.
        u_fl = ca.if_else(in_flight, Rt @ mem[MEM_UPSILON], ups_tr)
        err = A @ err + B @ (u_fl - ups_tr + d_hat)
    planner = outer.mpc
    stochastic = bool(getattr(planner, "stochastic", False))
    # the stochastic tube plans from the measured error (recovery initialisation, issue 34);
    # its fallback, the indirect-feedback QP, from the nominal state z
    x0 = err if stochastic or cfg.initial_condition == "measured" else ca.SX.zeros(err.shape[0])
    outs = {"err": err, "x0": x0, "clipped": clipped, "err_meas": err_meas, "A": A, "B": B}
    outs["dhat"] = Rt.T @ d_hat
    qp = getattr(planner, "qp_expressions", None)
    if qp is not None:
        qiota, qx0, q = qp()
        qfun = ca.Function("qp", [qiota, qx0], list(q.values()))
        res = dict(zip(q, qfun(iota, x0), strict=True))
        if stochastic:
            # z is the state the previous plan predicted for now, in that plan's coordinates:
            # not rotated to the new heading, so that the shifted plan stays feasible (rotating
            # it moved z out of the feasible set in every loss of feasibility measured)
            z = ca.if_else(in_flight, mem[MEM_NOMINAL], err)
            rz = dict(zip(q, qfun(iota, z), strict=True))
            outs["x0_z"] = z
            # indirect feedback: the cost on the prediction from the measured error
            outs["f_z"] = rz["f"] + rz["Fd"] @ (err - z)
            # the shifted plan lies on this QP's boundary (its active rows stay active), up to
            # the terminal set's vertex-gain design, which both solvers' feasibility tests call
            # an infeasibility (measured on fragile-load flights): the rows are widened by a
            # fixed fraction of their scale (TubeMPC.NOMINAL_RELAX), the same in both runtimes
            widen = ca.DM(planner.NOMINAL_RELAX * planner.row_scale)
            outs["lower_z"] = rz["lower"] - widen
            outs["upper_z"] = rz["upper"] + widen
            outs["PhiX_z"] = rz["PhiX"]
        outs.update({k: res[k] for k in PRE_OUTPUTS[3:] if k not in outs})
        weight = np.asarray(cfg.rate_weight, dtype=float)
        if np.any(weight > 0):  # the cost 0.5 g'Hg + f'g gains sum_j w_j (g_0,j - prev_j)^2
            m = planner.m
            H = ca.SX(res["H"])
            f = ca.SX(res["f"])
            for j in range(m):
                H[j, j] += 2 * weight[j]
                f[j] -= 2 * weight[j] * mem[MEM_DELTA_UPSILON.start + j]
            outs["H"], outs["f"] = H, f
            if stochastic:
                f_z = ca.SX(outs["f_z"])
                for j in range(m):
                    f_z[j] -= 2 * weight[j] * mem[MEM_DELTA_UPSILON.start + j]
                outs["f_z"] = f_z
        names = PRE_OUTPUTS + (NOMINAL_OUTPUTS if stochastic else ())
    else:
        Ax, Bx = (A, B) if taps is None else extended_pair(A, B, response_lift(taps))
        outs["K"] = mismatch_gain_expr(Ax, Bx, ca.DM(outer.design.P), ca.DM(outer.R))
        outs["tE"] = ca.DM(np.tile(cfg.E, cfg.Np + 1))
        outs["tV"] = ca.DM(np.tile(cfg.V, cfg.Np))
        names = GAIN_OUTPUTS
    fun = ca.Function(
        "tr_outer_pre",
        [x, pr, mem],
        [outs[k] for k in names],
        ["x", "planar", "mem"],
        list(names),
        _CSE,
    )
    if qp is not None:
        dims = {
            "nv": planner.m * planner.Nc,
            "ncon": int(fun.size_out(names.index("C"))[0]),
            "nF": int(planner.F.shape[0]),
            "nafw": int(fun.size_out(names.index("AfW"))[1]),
            "F": planner.F,
            "soft_scale": planner.soft_scale,
        }
    else:
        dims = {"nv": 0, "ncon": 0, "nF": 0, "nafw": 0, "F": np.zeros((0, err.shape[0]))}
        dims["soft_scale"] = np.zeros(0)
    return fun, dims


def post_function(outer, params: PlantParameters) -> ca.Function:
    """``tr_outer_post``: Delta Upsilon, Upsilon, the attitude command and the next integral.

    Inputs: the state x (20), planar (6), the applied input u (4, for f^B in (13)), the error
    state err (10), the nominal state the mismatch refers to x_now (10), the plan's first input
    g0 (2), K(zeta) (2 x 10), the previous Delta Upsilon (2), whether the rate limit clips (a
    fallback, or a plan found only without the rate rows), the integral (2), A(zeta),
    B(zeta) (10 x 10, 10 x 2) and the disturbance estimate ``dhat`` (2, inertial, the
    ``dhat`` of ``tr_outer_pre``).

    ``delta_upsilon`` is the effective input, in V and rate limited; the command applied,
    ``upsilon``, is Upsilon_tr + delta_upsilon - dhat (rotated back to the inertial frame).

    Besides the command it returns what makes the tube checkable in flight: ``prediction``,
    the outer model's prediction of the error the next step will measure (the residual
    w = measured - predicted is what W must bound), and ``demand``, K(zeta) e_hat + g_0 before
    the V clip (V is judged on it). A planner without a QP (the gain-only K(zeta) e) has its
    command rate limited always, as the MPC's are by their rate rows.
    """
    cfg, lpv = outer.cfg, outer.lpv
    n = outer.design.P.shape[0]  # the planning state: 10, or with the response model's history
    taps = outer.design.taps
    x = ca.SX.sym("x", NX)
    pr = ca.SX.sym("planar", PLANAR_SIZE)
    u = ca.SX.sym("u", NU)
    err = ca.SX.sym("err", n)
    x_now = ca.SX.sym("x_now", n)
    g0 = ca.SX.sym("g0", 2)
    K = ca.SX.sym("K", 2, n)
    dprev = ca.SX.sym("dups_prev", 2)
    rclip = ca.SX.sym("rate_clip")
    integral = ca.SX.sym("integral", 2)
    A = ca.SX.sym("A", N_ERROR, N_ERROR)
    B = ca.SX.sym("B", N_ERROR, 2)
    dhat = ca.SX.sym("dhat", 2)
    Rt = _heading(x[PSI])
    zeta = Rt @ pr[planar_entries(2)]
    V = ca.DM(cfg.V)
    # The MPC keeps g in V minus K R; a fallback (K e alone) must respect V as well.
    demand = K @ (err - x_now) + g0
    d_ups = clip(demand, -V, V)
    if cfg.rate_limit > 0:
        lim = cfg.rate_limit
        clipped = clip(d_ups, dprev - lim, dprev + lim)
        has_qp = getattr(outer.mpc, "qp_expressions", None) is not None
        d_ups = ca.if_else(rclip > 0, clipped, d_ups) if has_qp else clipped
    # the estimated disturbance is compensated: the plant receives the effective input minus it
    ups = Rt.T @ (ca.DM(lpv.upsilon_gain) @ zeta + d_ups - Rt @ dhat)
    known = known_terms_function(params)(x[Q_SLICE], x[DQ_SLICE], u)
    # the inner loop is only asked for attitudes it can fly
    phi, theta, sat = attitude_inversion(ups, known, x[PSI], cfg.tilt_max)
    integral_new = integral + lpv.Ts * (x[PLANAR] - pr[planar_entries(0)])
    if taps is not None:
        # the response model: the command just computed and the past ones, each by its share
        e = slice(0, N_ERROR)
        prediction = A @ err[e] + B @ response_forcing(taps, d_ups, err)
        nominal_next = A @ x_now[e] + B @ response_forcing(taps, g0, x_now)
    else:
        # with the one-step delay, err is already the prediction of the next measured error
        # (the command in flight acts until then); without it, the command just computed acts
        prediction = err if cfg.delay_steps else A @ err + B @ d_ups
        # the nominal state of the next step, z+ = A z + B g_0 (the stochastic tube's, in this
        # step's heading frame: the QP's own prediction)
        nominal_next = A @ x_now + B @ g0
    return ca.Function(
        "tr_outer_post",
        [x, pr, u, err, x_now, g0, K, dprev, rclip, integral, A, B, dhat],
        [ca.vertcat(phi, theta), ups, d_ups, integral_new, sat, prediction, demand, nominal_next],
        [
            "x",
            "planar",
            "u",
            "err",
            "x_now",
            "g0",
            "K",
            "dups_prev",
            "rate_clip",
            "integral",
            "A",
            "B",
            "dhat",
        ],
        list(POST_OUTPUTS),
        _CSE,
    )
