"""The nominal MPC (32)-(34) of the tube controller as a condensed dense QP solved by DAQP.

Decision variables: g = [g_0, ..., g_{Nc-1}] (2 Nc). Prediction from x_nom_0 (the measured error by
default, 0 for the literal eq. (33)); beyond the control horizon the nominal input follows
``beyond_Nc``:

``"terminal"`` (default)
    g_{k+i} = K(zeta_k) x_nom_{k+i}: the terminal controller whose cost-to-go is the terminal
    weight P and for which the terminal set Omega is invariant (the standard dual-mode choice;
    those inputs are also constrained to V minus K R_i).
``"zero"``
    g_{k+i} = 0.
``"hold"``
    g_{k+i} = g_{Nc-1}.

Constraints, all tightened online by the support functions of the reachable sets R_i of (27):
(28) x_nom_i in E minus R_i for i = 1..Np-1, (29) g_i in V minus K R_i for i = 0..Nc-1, and (31)
x_nom_Np in Omega minus R_Np.

Soft constraints (``soft_penalty`` > 0, a departure from the paper, issue 21): when the QP is
infeasible, with and without the rate rows, the rows that depend on the state (E, the terminal
controller's inputs, Omega) are relaxed by one slack sigma >= 0, each by sigma times its own
scale (its half-width in E or V, its facet's offset in Omega), and ``soft_penalty * sigma`` (plus
a small quadratic for strict convexity) is added to the cost; the inputs g stay in V and the rate
rows stay hard. With a penalty above the dual norm sum_i |lambda_i| s_i of the hard problem's
multipliers this is an exact penalty: the hard solution whenever one exists. It is asked only
when none exists, and replaces the shifted-plan and feedback fallbacks. A step whose
hard problem is infeasible right after a feasible one is counted as a loss of recursive
feasibility (``feasibility_lost``).
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np

from ..build.compiler import compile_native
from .outer_step import mismatch_gain_expr

__all__ = ["MPCProblem", "MPCSolution", "TubeMPC", "symbolic_qp"]

#: The QP functions of the designs flown last, by the hash of everything they depend on (most
#: recently used last): a function of CasADi's is immutable, so controllers share it.
_QP_FUNCTIONS: dict[str, ca.Function] = {}
_MAX_QP_FUNCTIONS = 8

_INF = 1e30
_POLICIES = ("terminal", "zero", "hold")


@dataclass(frozen=True)
class MPCProblem:
    """One condensed QP: minimize 0.5 g'Hg + f'g subject to lower <= C g <= upper."""

    H: np.ndarray
    f: np.ndarray
    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    Gam: np.ndarray  # (Np+1, n, 2Nc): x_i = Phi_i x0 + Gam_i g
    tightened_E: np.ndarray  # (Np+1, 4): half-widths of E minus R_i
    tightened_V: np.ndarray  # (Np, 2): half-widths of V minus K R_i
    terminal_rhs: np.ndarray  # (n_omega,): f - h_{R_Np}


@dataclass(frozen=True)
class MPCSolution:
    g: np.ndarray  # (Nc, 2)
    x_nom: np.ndarray  # (Np+1, n)
    status: int  # DAQP exit flag (1 = optimal)
    fallback: str  # "", "shifted" or "feedback"
    problem: MPCProblem
    x_nom_now: np.ndarray  # nominal state the mismatch e_hat = x - x_nom_now refers to
    n_active: int = 0  # constraints active at the QP's optimum (0 when a fallback acts)
    slack: float = 0.0  # sigma of the soft problem (0: the hard problem was solved)
    feasibility_lost: bool = False  # the hard problem infeasible after a feasible step


class TubeMPC:
    """The tube MPC: its QP is built by one compiled call and solved by DAQP every outer step.

    Parameters
    ----------
    A_list, B_list : ndarray, shapes (4, n, n), (4, n, 2)
        Vertex models of the polytopic LPV model.
    Q, R, P : ndarray
        Stage, input and terminal weights (10x10, 2x2, 10x10).
    E, V : array_like
        Half-widths of E (on the first 4 error states) and V.
    W : array_like, shape (10,)
        Half-widths of the disturbance box.
    Omega_A, Omega_b : ndarray
        Terminal set {F x <= f}.
    Np, Nc : int
    beyond_Nc : str
    soft_penalty : float
        Penalty of the soft problem's slack (0: no soft problem; an infeasible QP falls back).
    prs_E, prs_S : array_like, optional
        The stochastic tube (issue 34, :mod:`~tiltrotor.control.prs`): the tightening of E
        (nE,) and c^2 Sigma (n, n), whose K(zeta) c^2 Sigma K(zeta)' diagonal tightens V, in
        place of the reachable sets of W (then 0) at every step; x0 is the nominal state and
        the cost follows the prediction from the measured state (output ``Fd``).
    """

    #: weight of sigma^2 in the soft problem relative to the penalty (strict convexity only)
    SOFT_QUADRATIC = 1e-3
    #: the stochastic tube's QP from the nominal state z: E, V and Omega widened by this
    #: fraction (each row by it times :attr:`row_scale`, :func:`~.outer_step.pre_function`).
    #: The terminal set is designed with the vertex gains K_i while the QP's terminal-controller
    #: rows use K(zeta): over Omega, K(zeta) x exceeds its V row by up to 1.7e-6 N (LPs at four
    #: zeta, issue 34), which breaks the shifted plan's feasibility at the 1e-9 level. Widened
    #: so, (1 + eps) Omega is invariant, inside the widened E and, as eps (V - tightened V) >
    #: 1.7e-6 N, inside the widened V rows: the shifted plan stays feasible.
    NOMINAL_RELAX = 1e-5

    def __init__(
        self,
        A_list,
        B_list,
        Q,
        R,
        P,
        E,
        V,
        W,
        Omega_A,
        Omega_b,
        Np,
        Nc,
        beyond_Nc="terminal",
        soft_penalty=0.0,
        prs_E=None,
        prs_S=None,
    ):
        if beyond_Nc not in _POLICIES:
            raise ValueError(f"beyond_Nc: expected one of {_POLICIES}, got {beyond_Nc!r}")
        self.Q, self.R, self.P = (np.asarray(a, dtype=float) for a in (Q, R, P))
        self.E = np.asarray(E, dtype=float)
        self.V = np.asarray(V, dtype=float)
        self.W = np.asarray(W, dtype=float)
        self.F = np.asarray(Omega_A, dtype=float)
        self.fo = np.asarray(Omega_b, dtype=float)
        self.Np, self.Nc = int(Np), int(Nc)
        self.policy = beyond_Nc
        self.n = self.Q.shape[0]
        self.m = self.R.shape[0]
        self.nE = self.E.size
        self._prev: np.ndarray | None = None
        self.rate_dropped = False  # the last solve_at dropped its rate constraint
        self.soft_penalty = float(soft_penalty)
        self._hard_ok = True  # the previous step's hard problem was feasible
        self.A_list = np.asarray(A_list, dtype=float)
        self.B_list = np.asarray(B_list, dtype=float)
        self.stochastic = prs_E is not None
        self.prs_E = np.zeros(0) if prs_E is None else np.asarray(prs_E, dtype=float)
        self.prs_S = np.zeros((0, 0)) if prs_S is None else np.asarray(prs_S, dtype=float)
        key = hashlib.sha256()
        for a in (
            self.A_list,
            self.B_list,
            self.P,
            self.Q,
            self.R,
            self.E,
            self.V,
            self.W,
            self.F,
            self.fo,
            self.prs_E,
            self.prs_S,
        ):
            key.update(np.ascontiguousarray(a).tobytes())
        key.update(f"{self.Np},{self.Nc},{self.policy}".encode())
        # the same design's QP function for every controller built on it (a campaign builds
        # one per flight: the symbolic QP took 25 ms of each 50 s flight's 120 ms)
        fun = _QP_FUNCTIONS.pop(key.hexdigest(), None)
        if fun is None:
            iota, x0, outs = self.qp_expressions()
            fun = ca.Function(
                f"tube_mpc_{key.hexdigest()[:12]}",
                [iota, x0],
                list(outs.values()),
                ["iota", "x0"],
                list(outs),
            )
        _QP_FUNCTIONS[key.hexdigest()] = fun
        while len(_QP_FUNCTIONS) > _MAX_QP_FUNCTIONS:
            _QP_FUNCTIONS.pop(next(iter(_QP_FUNCTIONS)))
        self._fun, self._fn = fun, None  # compiled on first use (the C cascade never needs it)
        self._names = fun.name_out()

    def reset(self) -> None:
        self._prev = None
        self._hard_ok = True

    @property
    def soft_scale(self) -> np.ndarray:
        """The scale of each QP row in the soft problem (ncon,): the half-width of E for the
        state rows, of V for the terminal controller's inputs beyond Nc, the facet's offset for
        the terminal rows, 0 (hard) for the inputs g_0 .. g_{Nc-1}, whose rows do not depend on
        the state (in the row order of :func:`symbolic_qp`)."""
        s = self.row_scale
        nE = self.nE * (self.Np - 1)
        s[nE : nE + self.m * self.Nc] = 0.0  # the inputs g themselves stay in V (free of x0)
        return s

    @property
    def row_scale(self) -> np.ndarray:
        """The scale of each QP row (ncon,): the half-width of E for the state rows, of V for
        the input rows, the facet's offset for the terminal rows (in the row order of
        :func:`symbolic_qp`)."""
        n_v = self.Nc if self.policy != "terminal" else self.Np
        return np.concatenate(
            [np.tile(self.E, self.Np - 1), np.tile(self.V, n_v), np.maximum(self.fo, 1e-9)]
        )

    def evaluate(self, iota, x0, compiled: bool = True) -> dict:
        """All outputs of the step as numpy arrays, by name (see :func:`symbolic_qp`); with
        ``compiled=False`` from the CasADi function itself (a few evaluations: no compile)."""
        if not compiled:  # shaped as the compiled wrapper returns them: a column is 1-D
            out = self._fun(iota=iota, x0=x0)
            return {
                k: np.asarray(v, dtype=float).ravel()
                if v.size2() == 1
                else np.asarray(v, dtype=float)
                for k, v in out.items()
            }
        if self._fn is None:  # analysis and tests only (flight uses tr_outer_pre): -O1
            self._fn = compile_native(self._fun, optimize="-O1")
        return dict(zip(self._names, self._fn(iota, x0), strict=True))

    def qp_expressions(self):
        """(iota, x0, outputs): the CasADi expressions of the condensed QP (:func:`symbolic_qp`),
        which ``tr_outer_pre`` embeds."""
        return symbolic_qp(self, self.A_list, self.B_list)

    def problem_at(self, iota, x0, compiled: bool = True) -> tuple[MPCProblem, dict]:
        """The condensed QP at vertex weights iota and initial nominal state x0 (no solve);
        also returns the raw outputs (``compiled`` as in :meth:`evaluate`)."""
        o = self.evaluate(iota, x0, compiled)
        return self.problem_from(o), o

    def problem_from(self, o: dict) -> MPCProblem:
        """The condensed QP from the outputs ``o`` of :func:`symbolic_qp` (or of
        ``tr_outer_pre``, which embeds it), with the terminal rows tightened."""
        n, Np = self.n, self.Np
        nv = self.m * self.Nc
        gam = o["Gam"].reshape(Np + 1, n, nv)
        # Terminal rows (31): Omega minus R_Np by the closed-form support on every facet, one
        # BLAS product over the non-zero directions of W.
        h_term = np.abs(self.F @ o["AfW"]).sum(axis=1)
        upper = o["upper"].copy()
        upper[upper.size - h_term.size :] -= h_term  # (no rows without a terminal set)
        return MPCProblem(
            H=o["H"],
            f=o["f"],
            C=o["C"],
            lower=o["lower"],
            upper=upper,
            Gam=gam,
            tightened_E=o["tE"].reshape(Np + 1, self.nE),
            tightened_V=o["tV"].reshape(Np, self.m),
            terminal_rhs=self.fo - h_term,
        )

    def solve_at(
        self, iota, x0, rate=None
    ) -> tuple[MPCSolution, np.ndarray, np.ndarray, np.ndarray]:
        """Solve at vertex weights iota; returns (solution, K, A, B) (see :meth:`solve_pre`)."""
        o = self.evaluate(iota, x0)
        return self.solve_pre(o, x0, rate), o["K"], o["A"], o["B"]

    def solve_pre(self, o: dict, x0, rate=None) -> MPCSolution:
        """Solve the QP whose data ``o`` (the outputs of ``tr_outer_pre`` or of
        :meth:`evaluate`) were computed at the initial nominal state x0.

        ``rate = (u_prev, du)`` adds the rate constraint |g_0 - u_prev| <= du. With the measured
        initial condition the applied Delta Upsilon is g_0, so this bounds the change of the
        command per outer step. If it makes the QP infeasible it is dropped (``rate_dropped``,
        counted) and the problem without it is solved (falling back as usual if that fails)."""
        prob = self.problem_from(o)
        px = o["PhiX"].reshape(self.Np + 1, self.n)
        self.rate_dropped = False
        if rate is not None:
            sol = self._solve_problem(self._with_rate(prob, rate), px, x0, fall_back=False)
            if sol is not None:
                self._hard_ok = True
                return sol
            self.rate_dropped = True
        soft = self.soft_penalty > 0
        sol = self._solve_problem(prob, px, x0, fall_back=not soft)
        lost = False
        if sol is None or sol.fallback:
            lost = self._hard_ok
            self._hard_ok = False
        else:
            self._hard_ok = True
        if sol is None:
            sol = self._solve_soft(prob, px, x0, rate)
        return dataclasses.replace(sol, feasibility_lost=lost)

    def _with_rate(self, prob, rate):
        """``prob`` with the rate rows of ``rate = (u_prev, du)`` appended."""
        Cr, lo_r, up_r = self._rate_rows(rate, prob.C.shape[1])
        return dataclasses.replace(
            prob,
            C=np.vstack([prob.C, Cr]),
            lower=np.concatenate([prob.lower, lo_r]),
            upper=np.concatenate([prob.upper, up_r]),
        )

    def solve_hard(self, o: dict, x0, rate=None) -> MPCSolution | None:
        """The QP of ``o`` at x0 with its rate rows ``rate`` (see :meth:`solve_pre`) as it
        is, nothing dropped, relaxed or fallen back: None when it is infeasible (the plan and
        the feasibility record then as they were). The stochastic tube's recovery
        initialisation asks it from the measured error first."""
        prob = self.problem_from(o)
        if rate is not None:
            prob = self._with_rate(prob, rate)
        px = o["PhiX"].reshape(self.Np + 1, self.n)
        sol = self._solve_problem(prob, px, x0, fall_back=False)
        self.rate_dropped = False
        if sol is not None:
            self._hard_ok = True
        return sol

    def has_solution(self, o: dict) -> bool:
        """Whether the QP of ``o`` (as :meth:`solve_pre` takes it, without rate rows) is
        feasible, by DAQP; nothing enters the plan or the feasibility record."""
        return self._daqp(self.problem_from(o))[1] == 1

    def _rate_rows(self, rate, n_cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows |g_0 - u_prev| <= du of ``rate = (u_prev, du)`` over ``n_cols`` variables
        (g first): (C, lower, upper)."""
        u_prev, du = (np.asarray(a, dtype=float) for a in rate)
        return np.eye(self.m, n_cols), u_prev - du, u_prev + du

    def soft_problem(self, prob: MPCProblem, rate=None) -> MPCProblem:
        """The soft problem of ``prob`` in [g; sigma]: each row relaxed by sigma times its
        :attr:`soft_scale` (a two-sided row becomes two one-sided ones), sigma >= 0, the rate
        rows ``rate = (u_prev, du)`` on g_0 hard."""
        nc, nv = prob.C.shape
        s = self.soft_scale
        two = prob.lower > -_INF / 2
        z = np.zeros((1, nv + 1))
        z[0, nv] = 1.0
        C = [np.hstack([prob.C, -s[:, None]]), np.hstack([prob.C[two], s[two, None]]), z]
        lo = [np.full(nc, -_INF), prob.lower[two], [0.0]]
        up = [prob.upper, np.full(int(two.sum()), _INF), [_INF]]
        if rate is not None:
            for rows, part in zip((C, lo, up), self._rate_rows(rate, nv + 1), strict=True):
                rows.append(part)
        H = np.zeros((nv + 1, nv + 1))
        H[:nv, :nv] = prob.H
        H[nv, nv] = 2 * self.SOFT_QUADRATIC * self.soft_penalty
        return dataclasses.replace(
            prob,
            H=H,
            f=np.concatenate([prob.f, [self.soft_penalty]]),
            C=np.vstack(C),
            lower=np.concatenate(lo),
            upper=np.concatenate(up),
        )

    def _solve_soft(self, prob: MPCProblem, px, x0, rate) -> MPCSolution:
        """The soft problem (feasible whenever V's tightening is not empty: only the rows of
        the inputs g and the rate rows stay hard); a numerical failure falls back as usual."""
        z, status, info = self._daqp(self.soft_problem(prob, rate))
        if status != 1:
            return self._fall_back(prob, px, status)
        nv = self.m * self.Nc
        return self._solution(prob, px, x0, z[:nv], status, info, slack=max(z[nv], 0.0))

    def feasible_set(self, iota) -> tuple[np.ndarray, np.ndarray]:
        """The MPC's feasible set X_N at iota as ``{(g, x0) : G [g; x0] <= h}``: the measured
        errors x0 (10,) from which the QP has a solution g (2 Nc,). The constraint bounds are
        affine in x0 (exactly), so they are read off at x0 = 0 and the unit vectors."""
        p0, _ = self.problem_at(iota, np.zeros(self.n))
        Ju, Jl = [], []
        for j in range(self.n):
            pj, _ = self.problem_at(iota, np.eye(self.n)[j])
            Ju.append(pj.upper - p0.upper)
            Jl.append(pj.lower - p0.lower)
        Ju, Jl = np.array(Ju).T, np.array(Jl).T
        finite = p0.lower > -_INF / 2
        G = np.vstack([np.hstack([p0.C, -Ju]), np.hstack([-p0.C[finite], Jl[finite]])])
        h = np.concatenate([p0.upper, -p0.lower[finite]])
        return G, h

    def _solve_problem(
        self, prob: MPCProblem, px: np.ndarray, x0: np.ndarray, fall_back: bool = True
    ) -> MPCSolution | None:
        """DAQP on a condensed problem; px[i] = Phi_i x0 (the free response). With
        ``fall_back=False`` an infeasible problem returns None (and leaves the stored plan)."""
        g, status, info = self._daqp(prob)
        if status != 1:
            return self._fall_back(prob, px, status) if fall_back else None
        return self._solution(prob, px, x0, g, status, info)

    def _daqp(self, prob: MPCProblem) -> tuple[np.ndarray | None, int, dict]:
        """DAQP on ``prob``: (solution, exit flag, info); a non-finite solution is flag -3."""
        if np.any(prob.lower > prob.upper):
            return None, -1, {}  # a tightened set is empty: infeasible before solving
        nc = prob.C.shape[0]
        if getattr(self, "_sense", None) is None or self._sense.size != nc:
            self._sense = np.zeros(nc, dtype=np.int32)
        else:
            self._sense[:] = 0
        z, _, status, info = daqp.solve(
            np.ascontiguousarray(prob.H),
            np.ascontiguousarray(prob.f),
            np.ascontiguousarray(prob.C),
            np.ascontiguousarray(prob.upper),
            np.ascontiguousarray(prob.lower),
            self._sense,
        )
        if status == 1 and (z is None or not np.all(np.isfinite(z))):
            status = -3
        return (np.asarray(z, dtype=float) if status == 1 else None), int(status), info

    def _solution(self, prob, px, x0, g, status, info, slack=0.0) -> MPCSolution:
        """The plan g (2 Nc,) of ``prob`` from the measured x0; it becomes the plan a fallback
        shifts."""
        x_nom = px + np.einsum("ijk,k->ij", prob.Gam, g)
        self._prev = (g.copy(), x_nom)
        return MPCSolution(
            g=g.reshape(self.Nc, self.m),
            x_nom=x_nom,
            status=status,
            fallback="",
            problem=prob,
            x_nom_now=x0,
            n_active=int(np.count_nonzero(info["lam"])),
            slack=float(slack),
        )

    def _fall_back(self, prob: MPCProblem, px: np.ndarray, status: int) -> MPCSolution:
        """No QP solution: the previous plan shifted, else K(zeta) e alone."""
        if self._prev is not None:
            # Shifted previous plan; the mismatch then refers to the nominal state that plan
            # predicted for now, so K(zeta) e_hat still acts.
            g_prev, x_prev = self._prev
            g = np.concatenate([g_prev[self.m :], g_prev[-self.m :]])
            x_now = x_prev[1]
            x_nom = np.vstack([x_prev[1:], x_prev[-1:]])  # the previous prediction, shifted
            fallback = "shifted"
        else:
            # No plan: nominal at the origin, the whole error is fed back by K(zeta).
            g = np.zeros(self.m * self.Nc)
            x_now = np.zeros(self.n)
            x_nom = np.zeros_like(px)
            fallback = "feedback"
        self._prev = None  # a second failure in a row falls back to K e alone
        return MPCSolution(
            g=g.reshape(self.Nc, self.m),
            x_nom=x_nom,
            status=status,
            fallback=fallback,
            problem=prob,
            x_nom_now=x_now,
        )


def symbolic_qp(mpc: TubeMPC, A_list, B_list):
    """CasADi expressions of the whole online step, in the vertex weights iota (4) and x0 (n).

    The QP is built here only: A(iota), B(iota) and K(iota) of (26) are computed inside, so that
    one compiled call does interpolation, gain, tightening and condensation. (The tests check it
    against an independent, uncondensed formulation.)
    """
    n, m, Np, Nc = mpc.n, mpc.m, mpc.Np, mpc.Nc
    nv = m * Nc
    iota = ca.SX.sym("iota", len(A_list))
    x0 = ca.SX.sym("x0", n)
    A = sum(iota[i] * ca.DM(A_list[i]) for i in range(len(A_list)))
    B = sum(iota[i] * ca.DM(B_list[i]) for i in range(len(B_list)))
    P, Q, R = ca.DM(mpc.P), ca.DM(mpc.Q), ca.DM(mpc.R)
    K = mismatch_gain_expr(A, B, P, R)
    Af = A + B @ K
    w = ca.DM(mpc.W)
    # The terminal-set rows are tightened outside (one BLAS product per step is faster than
    # unrolled scalar code for ~200 rows); here only the E and V directions.
    D = ca.vertcat(ca.DM(np.eye(n)[: mpc.nE]), K)
    if mpc.stochastic:  # the PRS, the same at every step (it bounds the error from time 0)
        cV = ca.sqrt(ca.diag(K @ ca.DM(mpc.prs_S) @ K.T))
        h = [ca.vertcat(ca.DM(mpc.prs_E), cV)] * (Np + 1)
    else:
        h = [ca.SX.zeros(D.shape[0], 1)]
        Mj = D
        for _ in range(Np):
            h.append(h[-1] + ca.fabs(Mj) @ w)
            Mj = Mj @ Af
    nE = mpc.nE
    # Columns of Af^j scaled by the non-zero half-widths of W: h_{R_Np}(F_k) = sum |F AfW|_k.
    nz = np.flatnonzero(mpc.W)
    AfW, Pj = [], ca.SX.eye(n)
    for _ in range(Np):
        AfW.append(Pj[:, nz.tolist()] @ ca.diag(ca.DM(mpc.W[nz])))
        Pj = Pj @ Af
    Phi = [ca.SX.eye(n)]
    Gam = [ca.SX.zeros(n, nv)]
    ux_l, ug_l = [], []
    for i in range(Np):
        if i < Nc:
            ux = ca.SX.zeros(m, n)
            ug = ca.SX.zeros(m, nv)
            ug[:, i * m : (i + 1) * m] = ca.SX.eye(m)
        elif mpc.policy == "terminal":
            ux = K @ Phi[i]
            ug = K @ Gam[i]
        elif mpc.policy == "zero":
            ux = ca.SX.zeros(m, n)
            ug = ca.SX.zeros(m, nv)
        else:
            ux = ca.SX.zeros(m, n)
            ug = ca.SX.zeros(m, nv)
            ug[:, (Nc - 1) * m : Nc * m] = ca.SX.eye(m)
        ux_l.append(ux)
        ug_l.append(ug)
        Phi.append(A @ Phi[i] + B @ ux)
        Gam.append(A @ Gam[i] + B @ ug)
    Hm = ca.SX.zeros(nv, nv)
    fv = ca.SX.zeros(nv, 1)
    Fd = ca.SX.zeros(nv, n)
    Afi = ca.SX.eye(n)
    px = [x0] + [Phi[i] @ x0 for i in range(1, Np + 1)]
    for i in range(1, Np + 1):
        Wt = P if i == Np else Q
        GW = Gam[i].T @ Wt
        Hm += GW @ Gam[i]
        fv += GW @ px[i]
        # indirect feedback: the cost is on the prediction from the measured state, z_i +
        # Af^i (x - z), so f gains 2 Fd (x - z)
        Afi = Afi @ Af
        Fd += GW @ Afi
    for j in range(Nc):
        Hm[j * m : (j + 1) * m, j * m : (j + 1) * m] += R
    Hm, fv = 2 * Hm, 2 * fv
    E = ca.DM(mpc.E)
    V = ca.DM(mpc.V)
    rows, lo, up = [], [], []
    tE = [E - h[i][:nE] for i in range(Np + 1)]
    for i in range(1, Np):
        rows.append(Gam[i][:nE, :])
        off = px[i][:nE]
        up.append(tE[i] - off)
        lo.append(-tE[i] - off)
    tV = [V - h[i][nE : nE + m] for i in range(Np)]
    for i in range(Np):
        if i >= Nc and mpc.policy != "terminal":
            continue
        off = ux_l[i] @ x0
        rows.append(ug_l[i])
        up.append(tV[i] - off)
        lo.append(-tV[i] - off)
    F = ca.DM(mpc.F)
    rows.append(F @ Gam[Np])
    lo.append(ca.DM.ones(mpc.F.shape[0]) * -_INF)
    up.append(ca.DM(mpc.fo) - F @ px[Np])  # the support of R_Np is subtracted outside
    outs = {
        "H": Hm,
        "f": fv,
        "C": ca.vertcat(*rows),
        "lower": ca.vertcat(*lo),
        "upper": ca.vertcat(*up),
        "PhiX": ca.vertcat(*px),
        "Gam": ca.vertcat(*Gam),
        "tE": ca.vertcat(*tE),
        "tV": ca.vertcat(*tV),
        "AfW": ca.horzcat(*AfW),
        "K": K,
        "A": A,
        "B": B,
    }
    if mpc.stochastic:
        outs["Fd"] = 2 * Fd
    return iota, x0, outs
