"""The outer model with the realised attitude response (issue 31, research prototype).

The package runs this model as ``outer.prediction = "response"`` (:func:`~tiltrotor.control.
outer.design_outer`, :mod:`~tiltrotor.control.outer_step`, both runtimes); this module keeps the
research's tap estimates (:func:`shaper_taps`) and its prototype loop, which the scripts of
``docs/research/issue31`` (section h7) run and the tests compare the wired step with.

The shipped outer model predicts the command in flight as a pure delay of one outer step
(``outer.delay_steps``): the command issued at step k acts, whole, over [k+1, k+2]. The shaper
(:class:`~tiltrotor.control.shaping.SmoothStepShaper`) realises it instead as a smooth transition
spread over about two outer periods, and the inner loop follows that reference. Here the share
of a command realised in each outer period (the *taps* h_j, period averages of the realised
attitude after a command held for one period) enters the outer model as a finite impulse
response, with the past commands as extra states:

    e_{k+1} = A e_k + B (h_0 c_k + h_1 c_{k-1} + ... + h_{n-1} c_{k-n+1}),
    xi_k = [e_k, c_{k-1}, ..., c_{k-n+1}]   (10 + 2 (n - 1) states), input c_k.

The Lyapunov matrix, the gains (26) and the terminal set (30) are designed on that model
(:func:`design_response_outer`); :class:`AttitudeResponseOuterLoop` runs the tube MPC on it
behind the :class:`~tiltrotor.interfaces.OuterLoop` interface, with the shipped outer step's
compiled error state, disturbance estimate and attitude inversion
(:mod:`~tiltrotor.control.outer_step`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..build.compiler import compile_functions
from ..model.layout import (
    MEM_DHAT,
    MEM_HAS_UPSILON,
    MEM_INTEGRAL,
    MEM_PREDICTION,
    MEM_UPSILON,
    N_ERROR,
    PSI,
)
from ..model.params import PlantParameters
from .invariant import RPIResult, max_rpi
from .lmi import design_outer_lyapunov, mismatch_gain
from .mpc import TubeMPC
from .outer import OuterController, OuterDesign
from .outer_model import OuterLPV, extended_model, vertex_weights
from .outer_step import post_function, pre_function
from .polytope import Box, Polytope
from .shaping import SmoothStepShaper

__all__ = [
    "shaper_taps",
    "inner_lag_taps",
    "extended_model",
    "ResponseOuterDesign",
    "design_response_outer",
    "ResponseMemory",
    "AttitudeResponseOuterLoop",
]

#: taps below this share of a command are dropped (their sum is moved to the last one kept)
TAP_TOL = 1e-4


def _period_means(y: np.ndarray, ratio: int) -> np.ndarray:
    """Means over each outer period of a response sampled every inner step, (n,) -> (n // ratio,):
    the trapezoid rule between the samples (the reference is continuous in time)."""
    yt = 0.5 * (y[:-1] + y[1:])
    n = yt.size // ratio
    return yt[: n * ratio].reshape(n, ratio).mean(axis=1)


def _trim(taps: np.ndarray) -> np.ndarray:
    """The taps without the negligible tail, normalised to sum 1 (the realised command is the
    command at steady state)."""
    keep = np.flatnonzero(np.abs(taps) > TAP_TOL)
    taps = taps[: keep[-1] + 1].copy()
    return taps / taps.sum()


def shaper_taps(duration: float, box: int, Ts: float, ratio: int, lag=None) -> np.ndarray:
    """Share of one outer command realised in each outer period (n,), sum 1.

    The command is issued at the start of period 0 and held for ``ratio`` inner steps of ``Ts``
    [s]; the shaper (``duration`` [s], ``box`` steps) sees it from the next inner step on
    (:class:`~tiltrotor.control.cascade.CascadeController`). ``lag`` (optional) is a discrete
    single-input single-output model (A, B, C) of the inner closed loop from the attitude
    reference to the realised thrust direction at the inner period, unit gain (e.g.
    :func:`inner_lag_taps`); without it the attitude is taken to follow its reference exactly.
    """
    n_steps = ratio * (int(np.ceil((duration + box * Ts) / (ratio * Ts))) + 8)
    sh = SmoothStepShaper(duration, Ts, 1, box)
    r = np.zeros(n_steps + 1)
    for k in range(n_steps):
        r[k] = sh.state[0, 0]  # the reference the inner step k flies (before the shaper steps)
        sh.step(np.array([1.0 if k < ratio else 0.0]))
    r[n_steps] = sh.state[0, 0]
    if lag is not None:
        A, B, C = (np.atleast_2d(np.asarray(a, dtype=float)) for a in lag)
        z = np.zeros(A.shape[0])
        y = np.zeros_like(r)
        for k in range(r.size):
            y[k] = (C @ z)[0]
            z = A @ z + B[:, 0] * r[k]
        r = y
    return _trim(_period_means(r, ratio))


def inner_lag_taps(bandwidth: float, order: int, Ts: float):
    """(A, B, C) of the critically damped lag (w / (s + w))^order discretised exactly (zero-order
    hold) at ``Ts`` [s], ``bandwidth`` w [rad/s]: a low-order model of the inner closed loop for
    :func:`shaper_taps` ``lag``."""
    import scipy.linalg

    Ac = -bandwidth * np.eye(order) + bandwidth * np.eye(order, k=-1)
    Bc = np.zeros((order, 1))
    Bc[0, 0] = bandwidth
    M = np.zeros((order + 1, order + 1))
    M[:order, :order], M[:order, order:] = Ac * Ts, Bc * Ts
    E = scipy.linalg.expm(M)
    C = np.zeros((1, order))
    C[0, -1] = 1.0
    return E[:order, :order], E[:order, order:], C


def _per_channel(taps, m: int) -> np.ndarray:
    """Taps (n,) or (n, m) as (n, m)."""
    taps = np.asarray(taps, dtype=float)
    return np.tile(taps[:, None], (1, m)) if taps.ndim == 1 else taps


@dataclass(frozen=True)
class ResponseOuterDesign:
    """The tube MPC's offline design on the extended model.

    Attributes
    ----------
    taps : ndarray (n,)
    A, B : ndarray (4, N, N), (4, N, 2)
        Extended vertex models (:func:`extended_model`).
    Q, R, P : ndarray (N, N), (2, 2), (N, N)
    K_vertices : ndarray (4, 2, N)
    W : ndarray (N,)
        Disturbance box (the past commands are known: 0 there).
    omega : RPIResult
        Terminal set (30) of the extended model.
    lyapunov : object
        The LMI design (24)-(25) with its certificate.
    """

    taps: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K_vertices: np.ndarray
    W: np.ndarray
    omega: RPIResult
    lyapunov: object


def design_response_outer(
    outer: OuterDesign, taps: np.ndarray, history_weight: float, R_scale: float = 1.0
) -> ResponseOuterDesign:
    """(24)-(26) and (30) on the extended model of ``outer``'s LPV model.

    ``history_weight`` weighs each past command in Q (relative to R: Q_c = history_weight R);
    ``R_scale`` multiplies the configuration's R. X is E on the first four states and K_i xi in
    V at every vertex, and the past commands in V (they were commands).
    """
    cfg = outer.config
    lpv: OuterLPV = outer.lpv
    taps = _per_channel(taps, lpv.B.shape[2])
    Ax, Bx = extended_model(lpv.A, lpv.B, taps)
    N = Ax.shape[1]
    nh = taps.shape[0] - 1
    R = np.diag(cfg.R) * R_scale
    Q = np.zeros((N, N))
    Q[:N_ERROR, :N_ERROR] = np.diag(cfg.Q)
    for j in range(nh):
        Q[N_ERROR + 2 * j : N_ERROR + 2 * j + 2, N_ERROR + 2 * j : N_ERROR + 2 * j + 2] = (
            history_weight * R
        )
    ly = design_outer_lyapunov(list(Ax), list(Bx), Q, R)
    P = np.asarray(ly.P)
    K_v = np.array([mismatch_gain(Ax[i], Bx[i], P, R) for i in range(len(Ax))])
    rows, rhs = [], []
    for j, e in enumerate(cfg.E):
        rows += [np.eye(N)[j], -np.eye(N)[j]]
        rhs += [e, e]
    for j in range(nh):
        for i, v in enumerate(cfg.V):
            r = np.eye(N)[N_ERROR + 2 * j + i]
            rows += [r, -r]
            rhs += [v, v]
    for K in K_v:
        for j, v in enumerate(cfg.V):
            rows += [K[j], -K[j]]
            rhs += [v, v]
    X = Polytope(np.array(rows), np.array(rhs))
    W = np.concatenate([cfg.W, np.zeros(N - N_ERROR)])
    closed = [Ax[i] + Bx[i] @ K_v[i] for i in range(len(Ax))]
    omega = max_rpi(closed, Box.symmetric(W), X, max_iter=cfg.rpi_max_iter)
    return ResponseOuterDesign(taps, Ax, Bx, Q, R, P, K_v, W, omega, ly)


@dataclass(frozen=True)
class ResponseMemory:
    """What :class:`AttitudeResponseOuterLoop` keeps between steps.

    Attributes
    ----------
    integral : ndarray (2,)
        Inertial integral of the planar position error [m s].
    history : ndarray (n - 1, 2)
        The inertial Upsilon of the last n - 1 steps, newest first [N] (the trim's before the
        first step).
    delta_ups : ndarray (2,)
        The previous effective Delta Upsilon, heading frame [N].
    prediction : ndarray (10,)
        The previous step's prediction of the error measured now.
    dhat : ndarray (2,)
        The disturbance estimate, inertial [N].
    started : bool
        Whether a step has run (the estimate is not updated before).
    """

    integral: np.ndarray
    history: np.ndarray
    delta_ups: np.ndarray
    prediction: np.ndarray
    dhat: np.ndarray
    started: bool = False


class AttitudeResponseOuterLoop:
    """The tube MPC on the outer model with the realised attitude response (an
    :class:`~tiltrotor.interfaces.OuterLoop`).

    Every outer step: the shipped outer step's ``tr_outer_pre`` gives the error measured now,
    A(zeta), B(zeta) and the disturbance estimate (updated from this loop's own prediction); the
    extended state [e, past effective commands] starts the QP of the extended tube MPC; its
    first input (plus K(zeta) times the mismatch, as :class:`OuterController`) is rate limited
    and inverted to the attitude by the shipped ``tr_outer_post``.

    Parameters
    ----------
    params : PlantParameters
    design : ControllerDesign
        The shipped design (its outer configuration and LPV model).
    response : ResponseOuterDesign
    """

    def __init__(self, params: PlantParameters, design, response: ResponseOuterDesign):
        self.oc = OuterController(params, design.outer)
        # the shipped step's functions, from their public builders (the same generated file)
        pre, _ = pre_function(self.oc)
        self._pre_names = pre.name_out()
        self._pre, self._post = compile_functions(
            "tr_gen_outer", [pre, post_function(self.oc, params)], optimize="-O1"
        )
        self.cfg = design.outer.config
        self.lpv = design.outer.lpv
        self.response = response
        self.taps = _per_channel(response.taps, 2)
        om = response.omega.polytope
        cfg = self.cfg
        self.mpc = TubeMPC(
            response.A,
            response.B,
            response.Q,
            response.R,
            response.P,
            cfg.E,
            cfg.V,
            response.W,
            om.A,
            om.b,
            cfg.Np,
            cfg.Nc,
            cfg.beyond_Nc,
            cfg.soft_penalty,
        )
        self.reset()

    def reset(self) -> None:
        nh = self.taps.shape[0] - 1
        self.memory = ResponseMemory(
            integral=np.zeros(2),
            history=np.zeros((nh, 2)),
            delta_ups=np.zeros(2),
            prediction=np.zeros(N_ERROR),
            dhat=np.zeros(2),
        )
        self.mpc.reset()

    def step(self, x, planar_reference, u) -> tuple[np.ndarray, dict]:
        out, self.memory, info = self.step_from(self.memory, x, planar_reference, u)
        return out, info

    def step_from(self, mem: ResponseMemory, x, planar_reference, u):
        """One step from ``mem``: (attitude command (2,), the memory it leaves, info)."""
        x = np.asarray(x, dtype=float)
        planar = np.ravel(planar_reference)
        oc, cfg = self.oc, self.cfg
        m_in = np.zeros(oc.memory.vector().size)
        m_in[MEM_UPSILON] = mem.history[0] if mem.history.size else 0.0
        m_in[MEM_HAS_UPSILON] = float(mem.started)
        m_in[MEM_PREDICTION] = mem.prediction
        m_in[MEM_DHAT] = mem.dhat
        m_in[MEM_INTEGRAL] = mem.integral
        o = dict(zip(self._pre_names, self._pre(x, planar, m_in), strict=True))
        err = np.asarray(o["err_meas"], dtype=float).ravel()
        A, B = np.asarray(o["A"]), np.asarray(o["B"])
        dhat_i = np.asarray(o["dhat"], dtype=float).ravel()  # inertial, updated
        c, s = np.cos(x[PSI]), np.sin(x[PSI])
        Rt = np.array([[c, s], [-s, c]])
        zeta = Rt @ planar.reshape(2, -1)[:, 2]
        ups_tr = self.lpv.upsilon_gain @ zeta
        d_hat = Rt @ dhat_i
        # past effective commands in the heading frame: applied + the estimate (the model's input)
        hist = [Rt @ h - ups_tr + d_hat if mem.started else np.zeros(2) for h in mem.history]
        xi = np.concatenate([err, *hist]) if hist else err
        iota, clipped = vertex_weights(zeta, self.lpv.accel_max)
        q = self.mpc.evaluate(iota, xi)
        rate = (mem.delta_ups, np.full(2, cfg.rate_limit)) if cfg.rate_limit > 0 else None
        if np.any(np.asarray(cfg.rate_weight) > 0):
            q = dict(q)
            H, f = q["H"].copy(), q["f"].copy()
            for j, w in enumerate(cfg.rate_weight):
                H[j, j] += 2 * w
                f[j] -= 2 * w * mem.delta_ups[j]
            q["H"], q["f"] = H, f
        sol = self.mpc.solve_pre(q, xi, rate)
        demand = q["K"] @ (xi - sol.x_nom_now) + sol.g[0]
        clip_rate = float(cfg.rate_limit > 0 and (bool(sol.fallback) or self.mpc.rate_dropped))
        zero = np.zeros(N_ERROR)
        att, ups, d_ups, integral, sat, *_ = self._post(
            x, planar, u, zero, zero, demand, np.zeros((2, N_ERROR)), mem.delta_ups,
            clip_rate, mem.integral, A, B, dhat_i,
        )  # fmt: skip
        d_ups = np.asarray(d_ups, dtype=float).ravel()
        ups = np.asarray(ups, dtype=float).ravel()
        forced = self.taps[0] * d_ups + sum(
            (t * h for t, h in zip(self.taps[1:], hist, strict=True)), np.zeros(2)
        )
        prediction = A @ err + B @ forced
        history = np.vstack([ups[None, :], mem.history[:-1]]) if hist else mem.history
        new = ResponseMemory(
            integral=np.asarray(integral, dtype=float).ravel(),
            history=history,
            delta_ups=d_ups,
            prediction=prediction,
            dhat=dhat_i,
            started=True,
        )
        info = {
            "error": err,
            "upsilon": ups,
            "delta_upsilon": d_ups,
            "status": sol.status,
            "error_measured": err,
            "prediction": prediction,
            "demand": demand,
            "disturbance": dhat_i,
            "slack": sol.slack,
            "zeta_clipped": bool(clipped),
            "saturated": bool(np.asarray(sat).ravel()[0]),
        }
        return np.asarray(att, dtype=float).ravel(), new, info
