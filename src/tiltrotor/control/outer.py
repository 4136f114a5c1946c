"""Outer loop (Sec. 4): the robust tube-based MPC in the heading frame.

Offline (:func:`design_outer`): the polytopic LPV model at the hover trim, the Lyapunov matrix P of
(24)-(25) with its certificate, the vertex gains K_i of (26), and the terminal set Omega of (30)
(maximal robust positively invariant set of the vertex closed loops within E and K_i x in V).

Online (:class:`OuterController`, every T_so): rotate the planar errors into the heading frame of
the measured yaw, form the error state (with the integrals it keeps), interpolate A(zeta), B(zeta)
at the reference acceleration, compute K(zeta) by (26), solve the MPC (tightened by the reachable
sets), apply Upsilon = Upsilon_tr + K(zeta) e_hat + g_0, rotate it back and invert (12) by (13).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..build.compiler import compile_functions
from ..model.layout import (
    DQ_SLICE,
    E_DQ2,
    E_LOAD,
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
    NU,
    NX,
    PSI,
    Q_SLICE,
    RESPONSE_TAPS_MAX,
)
from ..model.params import PlantParameters
from .config import OuterConfig
from .guards import ControllerInputError, require_finite
from .invariant import RPIResult, max_rpi
from .lmi import design_outer_lyapunov, mismatch_gain
from .mpc import MPCSolution, TubeMPC
from .outer_model import OuterLPV, build_outer_lpv, extended_model
from .outer_step import (
    attitude_inversion,
    known_terms_function,
    post_function,
    pre_function,
)
from .polytope import Box, Polytope, SetComputationError
from .prs import PRSResult, design_prs

__all__ = [
    "OuterDesign",
    "design_outer",
    "OuterController",
    "OuterStats",
    "OuterMemory",
    "OuterOutput",
    "constraint_set",
    "planning_weights",
    "ControllerInputError",
    "AttitudeInversion",
]


@dataclass(frozen=True)
class OuterDesign:
    """Offline part of the tube MPC.

    Attributes
    ----------
    config : OuterConfig
    lpv : OuterLPV
    P : ndarray (N, N)
        Lyapunov matrix / terminal weight, on the planning state (:meth:`model`: N = 10, or
        10 + 2 (n - 1) with the attitude response).
    K_vertices : ndarray (4, 2, N)
        Mismatch gains (26) at the vertices.
    lyapunov : object
        The LMI design result (with its certificate).
    omega : RPIResult
        Terminal set (30) with its LP certificate.
    taps : ndarray (n, 2) or None
        With ``prediction = "response"`` the attitude response the model carries (the share of
        a command realised in each outer period, per channel), else None.
    """

    config: OuterConfig
    lpv: OuterLPV
    P: np.ndarray
    K_vertices: np.ndarray
    lyapunov: object
    omega: RPIResult
    q_trim: np.ndarray
    prs: PRSResult | None = None  # guarantee = "stochastic": the PRS; omega is then nominal
    taps: np.ndarray | None = None

    def model(self) -> tuple[np.ndarray, np.ndarray]:
        """The vertex models the MPC plans with, (A (4, N, N), B (4, N, 2)): the LPV model's, or
        with the attitude response its extension
        (:func:`~tiltrotor.control.outer_model.extended_model`)."""
        if self.taps is None:
            return self.lpv.A, self.lpv.B
        return extended_model(self.lpv.A, self.lpv.B, self.taps)

    def weights(self) -> tuple[np.ndarray, np.ndarray]:
        """(Q (N, N), R (2, 2)) of the planning state (:func:`planning_weights`)."""
        return planning_weights(self.config, self.P.shape[0])

    def disturbance_box(self) -> np.ndarray:
        """W on the planning state (N,): the past commands of the response model are known."""
        return np.concatenate([self.config.W, np.zeros(self.P.shape[0] - N_ERROR)])

    def summary(self) -> dict:
        ly = self.lyapunov
        A, B = self.model()
        cl = [A[i] + B[i] @ self.K_vertices[i] for i in range(4)]
        return {
            "trace_P": float(np.trace(self.P)),
            "lmi_certificate_margin": float(ly.lmi_certificate_margin),
            "lmi_certificate_ok": bool(ly.certificate_ok),
            "spectral_radius_max": float(max(np.abs(np.linalg.eigvals(a)).max() for a in cl)),
            "terminal_halfspaces": int(self.omega.polytope.A.shape[0]),
            "terminal_seconds": float(self.omega.time_s),
            "terminal_certified": bool(self.omega.certified),
            "terminal_worst_slack": float(np.max(self.omega.slack)),
            "lmi_seconds": float(getattr(ly, "solve_time", float("nan"))),
            "gamma_eq": self.lpv.gamma_eq.tolist(),
            "vertex_spread_A": float(np.abs(self.lpv.A - self.lpv.A.mean(0)).max()),
            "guarantee": self.config.guarantee,
            "prediction": self.config.prediction,
            "planning_states": int(self.P.shape[0]),
            **({"prs": self.prs.summary()} if self.prs is not None else {}),
        }


def planning_weights(config: OuterConfig, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(Q (n, n), R (2, 2)) of the MPC on a planning state of n entries: the configuration's on
    the 10 error states, and ``history_weight`` R on each past command of the response model."""
    R = np.diag(config.R)
    Q = np.zeros((n, n))
    Q[:N_ERROR, :N_ERROR] = np.diag(config.Q)
    for j in range(N_ERROR, n, 2):
        Q[j : j + 2, j : j + 2] = config.history_weight * R
    return Q, R


def constraint_set(config: OuterConfig, K_list, prs: PRSResult | None = None) -> Polytope:
    """X = E intersected with {K_i x in V for every vertex i} (unbounded directions allowed) on
    the planning state (10, or with the response model's past commands, which were commands:
    each in V too); with ``prs`` each half-width less its tightening (the nominal state's
    constraints)."""
    n = np.shape(K_list[0])[1]
    E = np.asarray(config.E, dtype=float)
    V = np.tile(np.asarray(config.V, dtype=float), (len(K_list), 1))
    if prs is not None:
        E, V = E - prs.tight_E, V - prs.tight_V
    rows, rhs = [], []
    for j, e in enumerate(E):
        r = np.zeros(n)
        r[j] = 1.0
        rows += [r, -r]
        rhs += [e, e]
    for j in range(N_ERROR, n, 2):  # the past commands of the response model
        for i, v in enumerate(config.V):
            r = np.eye(n)[j + i]
            rows += [r, -r]
            rhs += [v, v]
    for i, K in enumerate(K_list):
        for j, v in enumerate(V[i]):
            rows += [K[j], -K[j]]
            rhs += [v, v]
    return Polytope(np.array(rows), np.array(rhs))


def _stochastic_prs(config: OuterConfig, closed, K_v) -> PRSResult:
    """The PRS of a stochastic design (:func:`~tiltrotor.control.prs.design_prs`), refused when
    its certificate fails or the tightening empties E or V."""
    prs = design_prs(
        closed,
        K_v,
        np.array(config.w_second_moment),
        len(config.E),
        config.chance_level,
        config.prs,
    )
    if not prs.certified:
        raise SetComputationError(
            f"the PRS at outer.chance_level = {config.chance_level} (outer.prs = "
            f"{config.prs!r}) is not certified: Lyapunov margin {prs.lyapunov_margin:.3g}, "
            f"Monte Carlo levels {np.round(prs.mc_levels, 4).tolist()}"
        )
    left_E = np.asarray(config.E) - prs.tight_E
    left_V = np.asarray(config.V)[None, :] - prs.tight_V
    if left_E.min() <= 0 or left_V.min() <= 0:
        raise SetComputationError(
            f"the PRS at outer.chance_level = {config.chance_level} (outer.prs = "
            f"{config.prs!r}) empties the constraints: E less it {left_E.round(4).tolist()}, "
            f"V less it {left_V.min(axis=0).round(4).tolist()}"
        )
    return prs


def design_outer(params: PlantParameters, q_trim: np.ndarray, config: OuterConfig) -> OuterDesign:
    """Offline design.

    Raises
    ------
    LMIDesignError
        If the Lyapunov design (24)-(25) fails or its certificate does.
    SetComputationError
        If the terminal set (30) is empty, unbounded or fails its LP certificate.
    """
    lpv = build_outer_lpv(params, q_trim, config.Ts, config.accel_max, config.discretisation)
    # the response model (issue 31): the past commands as states, the design on the extension
    taps = np.array(config.response_taps) if config.prediction == "response" else None
    A, B = (lpv.A, lpv.B) if taps is None else extended_model(lpv.A, lpv.B, taps)
    n = A.shape[1]
    Q, R = planning_weights(config, n)
    ly = design_outer_lyapunov(list(A), list(B), Q, R)
    P = np.asarray(ly.P)
    K_v = np.array([mismatch_gain(A[i], B[i], P, R) for i in range(4)])
    closed = [A[i] + B[i] @ K_v[i] for i in range(4)]
    prs = None
    W = np.concatenate([config.W, np.zeros(n - N_ERROR)])
    if config.guarantee == "stochastic":
        # indirect feedback: the terminal set is the nominal one (W = 0) in the tightened set
        prs = _stochastic_prs(config, closed, K_v)
        W = np.zeros(N_ERROR)
    X = constraint_set(config, K_v, prs)
    try:
        omega = max_rpi(closed, Box.symmetric(W), X, max_iter=config.rpi_max_iter)
    except SetComputationError as exc:
        raise SetComputationError(
            f"terminal set (30) with outer.W, outer.rpi_max_iter = {config.rpi_max_iter} and "
            f"outer.discretisation = {config.discretisation!r}: {exc}"
        ) from exc
    if not omega.certified:
        raise SetComputationError(
            "terminal set (30) not certified: "
            f"invariance slack {omega.worst_slack:.3g}, containment slack "
            f"{omega.containment_slack:.3g}, interior margin {omega.interior_margin:.3g}, "
            f"Chebyshev radius {omega.chebyshev_radius:.3g} (check 'terminal_set')"
        )
    return OuterDesign(
        config=config,
        lpv=lpv,
        P=P,
        K_vertices=K_v,
        lyapunov=ly,
        omega=omega,
        q_trim=np.array(q_trim, dtype=float),
        prs=prs,
        taps=taps,
    )


class AttitudeInversion:
    """Eq. (13): the roll and pitch that realise a desired planar force Upsilon (inertial, [N]).

    ``inversion(ups, x, u)`` -> (phi_d, theta_d, saturated) with the known terms n_x, n_y and
    f_z^B of (11)-(12) evaluated at the state x (20,) and the applied input u (4,): the
    function the tube MPC's own step uses (:func:`~tiltrotor.control.outer_step.attitude_inversion`),
    compiled. Any outer loop can use it.
    """

    _BUILT: dict = {}  # by the parameters' fingerprint

    def __init__(self, params: PlantParameters):
        key = params.fingerprint()
        if key not in self._BUILT:
            ups, x, u = ca.SX.sym("ups", 2), ca.SX.sym("x", NX), ca.SX.sym("u", NU)
            known = known_terms_function(params)(x[Q_SLICE], x[DQ_SLICE], u)
            phi, theta, sat = attitude_inversion(ups, known, x[PSI])
            fun = ca.Function("tr_attitude_inversion", [ups, x, u], [ca.vertcat(phi, theta, sat)])
            (self._BUILT[key],) = compile_functions("tr_gen_inversion", [fun])
        self._fn = self._BUILT[key]

    def __call__(self, ups, x, u) -> tuple[float, float, bool]:
        phi, theta, sat = self._fn(ups, x, u)
        return float(phi), float(theta), bool(sat)


@dataclass
class OuterStats:
    steps: int = 0
    qp_status: list[int] = field(default_factory=list)
    fallbacks: int = 0
    zeta_clipped: int = 0
    attitude_saturated: int = 0
    rate_dropped: int = 0
    soft_steps: int = 0  # infeasible QPs solved by the soft problem
    recoveries: int = 0  # stochastic tube: steps planned from z (the QP from the error infeasible)
    feasibility_lost: int = 0  # hard problem infeasible right after a feasible step
    compute_seconds: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class OuterMemory:
    """What the outer loop keeps between steps.

    Attributes
    ----------
    integral : ndarray (2,)
        Inertial integral of the planar position error [m s].
    ups : ndarray (2,) or None
        The inertial Upsilon in flight [N] (None before the first step: the trim is applied).
    delta_ups : ndarray (2,)
        The previous effective Delta Upsilon, heading frame [N] (0 at the start).
    prediction : ndarray (10,)
        The previous step's prediction of the error measured now (the disturbance estimate's
        residual refers to it).
    dhat : ndarray (2,)
        The disturbance estimate, inertial [N] (0 without ``disturbance_gain``).
    nominal : ndarray (10,)
        The stochastic tube's nominal state for the next step, z+ = A z + B g_0, in the
        heading frame of the step that predicted it (issue 34; kept, unused, by the other
        planners).
    history : ndarray (RESPONSE_TAPS_MAX - 2, 2)
        The inertial Upsilon of the steps before the one in flight, newest first [N] (0, the
        hover trim's, before them): the response model's past commands (kept, unused, by the
        delay model).
    """

    integral: np.ndarray = field(default_factory=lambda: np.zeros(2))
    ups: np.ndarray | None = None
    delta_ups: np.ndarray = field(default_factory=lambda: np.zeros(2))
    prediction: np.ndarray = field(default_factory=lambda: np.zeros(N_ERROR))
    dhat: np.ndarray = field(default_factory=lambda: np.zeros(2))
    nominal: np.ndarray = field(default_factory=lambda: np.zeros(N_ERROR))
    history: np.ndarray = field(default_factory=lambda: np.zeros((RESPONSE_TAPS_MAX - 2, 2)))

    def vector(self) -> np.ndarray:
        """The ``mem`` argument of ``tr_outer_pre`` (:data:`~tiltrotor.model.layout.MEMORY_SIZE`)."""
        mem = np.zeros(MEMORY_SIZE)
        mem[MEM_INTEGRAL] = self.integral
        if self.ups is not None:
            mem[MEM_UPSILON] = self.ups
            mem[MEM_HAS_UPSILON] = 1.0
        mem[MEM_DELTA_UPSILON] = self.delta_ups
        mem[MEM_PREDICTION] = self.prediction
        mem[MEM_DHAT] = self.dhat
        mem[MEM_NOMINAL] = self.nominal
        mem[MEM_HISTORY] = np.ravel(self.history)
        return mem

    def shifted_history(self) -> np.ndarray:
        """The history after a step: the Upsilon in flight now becomes the newest entry."""
        newest = np.zeros(2) if self.ups is None else self.ups
        return np.vstack([newest[None, :], self.history[:-1]])


@dataclass(frozen=True)
class OuterOutput:
    phi_d: float
    theta_d: float
    upsilon: np.ndarray  # inertial [Upsilon_1, Upsilon_2] [N]
    delta_upsilon: np.ndarray  # heading-frame K e_hat + g_0 (the effective input, in V) [N]
    error: np.ndarray  # (N,) the planning state the plan starts from: the heading-frame error
    # (delay-predicted), with the response model the error measured now and the past commands
    solution: MPCSolution
    K: np.ndarray
    error_measured: np.ndarray  # (10,) the error measured now (before the delay prediction)
    prediction: np.ndarray  # (10,) the model's prediction of the next measured error
    demand: np.ndarray  # (2,) K e_hat + g_0 before the V clip [N]
    disturbance: np.ndarray  # (2,) the disturbance estimate d_hat, inertial [N]
    rate_dropped: bool = False  # the QP was solved without its rate rows this step
    recovery: bool = False  # stochastic tube: planned from z, the QP from the error infeasible


#: The compiled step functions by what they are built from (a campaign builds a controller per
#: flight: generating the step's C again for each costs seconds); most recent last.
_STEPS: dict = {}
_MAX_STEPS = 16


def _step_functions(outer: OuterController, params: PlantParameters):
    """(output names of tr_outer_pre, its sizes, (pre, post) compiled) of ``outer``, built once
    per design, planner, parameters and configuration in this process."""
    d = outer.design
    h = hashlib.sha256()
    planner = outer.mpc
    arrays = [d.P, d.lpv.A, d.lpv.B, d.q_trim, outer.S_gamma]
    arrays += [] if d.taps is None else [d.taps]
    arrays += [
        getattr(planner, k)
        for k in ("W", "F", "fo", "Q", "R", "P", "prs_E", "prs_S")
        if hasattr(planner, k)
    ]
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    kinds = (type(outer).__module__, type(outer).__qualname__, type(planner).__qualname__)
    h.update(repr((d.config, params.fingerprint(), kinds)).encode())
    key = h.hexdigest()
    built = _STEPS.pop(key, None)
    if built is None:
        pre, dims = pre_function(outer)
        post = post_function(outer, params)
        # the file the C library compiles too (tr_gen_outer.c, straight-line code: -O1 compiles
        # in seconds and runs as fast)
        fns = compile_functions("tr_gen_outer", [pre, post], optimize="-O1")
        built = (pre.name_out(), dims, tuple(fns))
    _STEPS[key] = built
    while len(_STEPS) > _MAX_STEPS:
        _STEPS.pop(next(iter(_STEPS)))
    return built


class OuterController:
    """The tube MPC outer loop running every T_so.

    Parameters
    ----------
    params : PlantParameters
        Nominal parameters.
    design : OuterDesign
    """

    def __init__(self, params: PlantParameters, design: OuterDesign):
        self.design = design
        cfg = design.config
        self.cfg = cfg
        self.lpv = design.lpv
        self.R = np.diag(cfg.R)
        self.mpc = self._make_mpc(design)
        self.q_trim = design.q_trim
        self.rope_length = params.rope_length
        self.stats = OuterStats()
        # Steady state under a constant reference acceleration zeta (outer model at hover): the
        # load trails at gamma_eq + S_gamma zeta (about -zeta/g). With load_reference = "hover"
        # the loop counts that natural swing as an error and its gamma gains fight the
        # feed-forward (half of the x tracking error of the paper scenario, issue 9).
        Ac, Bc = self.lpv.Ac.mean(0), self.lpv.Bc.mean(0)
        # unknowns [gamma (2), Upsilon (2)]: the accelerations of q2 are [zeta, 0, 0]
        ss = np.linalg.solve(
            np.hstack([Ac[E_DQ2, E_LOAD], Bc[E_DQ2]]), np.vstack([np.eye(2), np.zeros((2, 2))])
        )
        self.S_gamma = ss[0:2] if cfg.load_reference == "accelerated" else np.zeros((2, 2))
        self._params = params
        # built at the first Python step: a flight of the compiled loop lowers this controller
        # to C (native.sources) and never calls them (their C: 2.2 CPU-s per design at -O0)
        self._steps = None
        self.reset()

    def _step_parts(self):
        """(output names of tr_outer_pre, its sizes, (pre, post) compiled), built once."""
        if self._steps is None:
            self._steps = _step_functions(self, self._params)
        return self._steps

    @property
    def pre_dims(self) -> dict:
        """The sizes of ``tr_outer_pre`` (``nv``, ``ncon``, ``nF``, ``nafw``, ``F``)."""
        return self._step_parts()[1]

    def _make_mpc(self, design: OuterDesign) -> TubeMPC:
        """The online MPC: the tube MPC of (32)-(34), tightened by W, with the terminal set; with
        a PRS (``guarantee = "stochastic"``) tightened by it, the terminal set nominal."""
        om = design.omega.polytope
        if design.prs is not None:
            prs = design.prs
            return self._mpc(
                design, np.zeros(N_ERROR), om.A, om.b, prs.tight_E, prs.factor**2 * prs.sigma
            )
        return self._mpc(design, design.disturbance_box(), om.A, om.b)

    def _mpc(self, design: OuterDesign, W, Omega_A, Omega_b, prs_E=None, prs_S=None) -> TubeMPC:
        """The design's QP with the disturbance box W and the terminal set {Omega_A x <= b}
        (with ``prs_E``, ``prs_S`` the stochastic tube's, :class:`TubeMPC`)."""
        cfg = design.config
        A, B = design.model()
        Q, R = design.weights()
        return TubeMPC(
            A,
            B,
            Q,
            R,
            design.P,
            cfg.E,
            cfg.V,
            W,
            Omega_A,
            Omega_b,
            cfg.Np,
            cfg.Nc,
            cfg.beyond_Nc,
            cfg.soft_penalty,
            prs_E,
            prs_S,
        )

    def reset(self) -> None:
        """Back to the start: integrals zero, no command in flight, no plan, counters zero."""
        self.memory = OuterMemory()
        self.mpc.reset()
        self.stats = OuterStats()

    def snapshot(self) -> OuterMemory:
        """A copy of what the loop keeps between steps (:class:`OuterMemory`), for
        :meth:`restore` or :meth:`step_from` (analyses that evaluate the step elsewhere)."""
        m = self.memory
        return OuterMemory(
            integral=np.array(m.integral, dtype=float),
            ups=None if m.ups is None else np.array(m.ups, dtype=float),
            delta_ups=np.array(m.delta_ups, dtype=float),
            prediction=np.array(m.prediction, dtype=float),
            dhat=np.array(m.dhat, dtype=float),
            nominal=np.array(m.nominal, dtype=float),
            history=np.array(m.history, dtype=float),
        )

    def restore(self, memory: OuterMemory) -> None:
        """Continue from ``memory`` (a :meth:`snapshot`)."""
        self.memory = memory

    def step_from(
        self, memory: OuterMemory, x: np.ndarray, ref: np.ndarray, u: np.ndarray
    ) -> tuple[OuterOutput, OuterMemory]:
        """One :meth:`step` from ``memory`` instead of the loop's own, and the memory it leaves;
        the loop's own memory is as it was afterwards (the step as a map, for linearisation)."""
        saved = self.memory
        try:
            self.memory = memory
            out = self.step(x, ref, u)
            return out, self.memory
        finally:
            self.memory = saved

    def feasible_at(self, x: np.ndarray, ref: np.ndarray) -> bool | None:
        """Whether the error at the measured state x (20,) and the planar reference ref (2, 3)
        lies in the MPC's feasible set X_N: the QP of a first step (the memory of
        :meth:`reset`; no rate rows, as :meth:`TubeMPC.feasible_set` has none) from the
        measured error has a solution. None for a planner without a QP; the loop's memory and
        plan are untouched."""
        m_in = OuterMemory().vector()
        names, _, (pre, _) = self._step_parts()
        o = dict(zip(names, pre(x, np.ravel(ref), m_in), strict=True))
        if "H" not in o:
            return None
        return self.mpc.has_solution(o)

    def step(self, x: np.ndarray, ref: np.ndarray, u: np.ndarray) -> OuterOutput:
        """One outer step: ``tr_outer_pre``, the planner's QP, ``tr_outer_post``
        (:mod:`~tiltrotor.control.outer_step`). Nothing changes if it raises.

        Parameters
        ----------
        x : ndarray (20,)
            Measured plant state.
        ref : ndarray (2, 3)
            [x_tr, dx_tr, d2x_tr] and [y_tr, dy_tr, d2y_tr] (inertial).
        u : ndarray (4,)
            The input currently applied (for f^B in (13)).

        Raises
        ------
        ControllerInputError
            A non-finite input, or a non-finite command computed (not applied).
        """
        names, _, (pre, post) = self._step_parts()  # built before the step's clock starts
        t0 = time.perf_counter()
        require_finite("outer loop", x=x, reference=ref, u=u)
        mem, st = self.memory, self.stats
        planar = np.ravel(ref)
        m_in = mem.vector()
        o = dict(zip(names, pre(x, planar, m_in), strict=True))
        err = o["err"]
        # Rate constraint on the command: the shaper turns each change of Delta Upsilon into an
        # attitude transition of fixed duration whose servo torque grows with its size, so the
        # QP bounds the change per outer step (a fallback is clipped to V only).
        rate = None
        if self.cfg.rate_limit > 0:
            rate = (mem.delta_ups, np.full(2, self.cfg.rate_limit))
        recovery = False
        if getattr(self.mpc, "stochastic", False):
            sol, recovery = self._solve_stochastic(o, rate)
        else:
            sol = self.mpc.solve_pre(o, o["x0"], rate)
        rate_dropped = bool(self.mpc.rate_dropped)
        # a fallback, or a plan found only without the rate rows, respects the rate limit too:
        # no command jump the inner loop cannot fly
        clip_rate = float(self.cfg.rate_limit > 0 and (bool(sol.fallback) or rate_dropped))
        K = o["K"]
        att, ups, d_ups, integral, sat, prediction, demand, nominal = post(
            x,
            planar,
            u,
            err,
            sol.x_nom_now,
            sol.g[0],
            K,
            mem.delta_ups,
            clip_rate,
            mem.integral,
            o["A"],
            o["B"],
            o["dhat"],
        )
        require_finite(
            "outer loop output",
            attitude=att,
            upsilon=ups,
            delta_upsilon=d_ups,
            integral=integral,
            disturbance=o["dhat"],
        )
        self.memory = OuterMemory(
            integral=integral,
            ups=ups,
            delta_ups=d_ups,
            prediction=np.asarray(prediction, dtype=float).ravel(),
            dhat=np.asarray(o["dhat"], dtype=float).ravel(),
            nominal=np.asarray(nominal, dtype=float).ravel(),
            history=mem.shifted_history(),
        )
        st.steps += 1
        st.qp_status.append(sol.status)
        st.fallbacks += int(bool(sol.fallback))
        st.rate_dropped += int(rate_dropped)
        st.recoveries += int(recovery)
        st.soft_steps += int(sol.slack > 0)
        st.feasibility_lost += int(sol.feasibility_lost)
        st.zeta_clipped += int(o["clipped"][0] != 0)
        st.attitude_saturated += int(sat[0] != 0)
        st.compute_seconds.append(time.perf_counter() - t0)
        return OuterOutput(
            float(att[0]),
            float(att[1]),
            ups,
            d_ups,
            err,
            sol,
            K,
            o["err_meas"],
            prediction,
            demand,
            o["dhat"],
            rate_dropped,
            recovery,
        )

    def _solve_stochastic(self, o: dict, rate) -> tuple[MPCSolution, bool]:
        """The stochastic tube's recovery initialisation (Hewing & Zeilinger, CDC 2018; ampyc's
        ``RecoveryInitializationSMPC``): the QP from the measured error with its rate rows,
        and only when that is infeasible the indirect-feedback QP from the nominal state z
        (:data:`~tiltrotor.control.outer_step.NOMINAL_OUTPUTS`), which the shifted plan keeps
        feasible, with the usual drop of the rate rows and soft problem. Returns (solution,
        whether z was used)."""
        sol = self.mpc.solve_hard(o, o["x0"], rate)
        if sol is not None:
            return sol, False
        oz = {**o, **{k: o[f"{k}_z"] for k in ("f", "lower", "upper", "PhiX")}}
        z = o["x0_z"]
        if rate is not None:
            # the applied K(zeta) (e - z) + g_0 is what the rate limit bounds
            rate = (rate[0] - o["K"] @ (o["err"] - z), rate[1])
        return self.mpc.solve_pre(oz, z, rate), True
