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
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np

from .sets import reach_support

__all__ = ["MPCProblem", "MPCSolution", "TubeMPC"]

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
    Phi: np.ndarray  # (Np+1, n, n): x_i = Phi_i x0 + Gam_i g
    Gam: np.ndarray  # (Np+1, n, 2Nc)
    const: float  # cost terms independent of g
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


class TubeMPC:
    """Builds and solves the tube MPC QP each outer step.

    Parameters
    ----------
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
    """

    def __init__(self, Q, R, P, E, V, W, Omega_A, Omega_b, Np, Nc, beyond_Nc="terminal"):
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

    def reset(self) -> None:
        self._prev = None

    def build(self, A, B, K, x0) -> MPCProblem:
        """Condense the QP for the model (A, B), mismatch gain K and initial nominal state x0."""
        n, m, Np, Nc = self.n, self.m, self.Np, self.Nc
        nv = m * Nc
        Af = A + B @ K
        # Tightening: one support-function pass for all directions.
        dirs = np.vstack([np.eye(n)[: self.nE], K, self.F])
        h = reach_support(Af, self.W, dirs, Np)  # (Np+1, ndirs)
        hE = h[:, : self.nE]
        hV = h[:, self.nE : self.nE + m]
        hO = h[Np, self.nE + m :]
        Phi = np.empty((Np + 1, n, n))
        Gam = np.zeros((Np + 1, n, nv))
        Phi[0] = np.eye(n)
        in_rows_x, in_rows_g = [], []  # input u_i = Ux_i x0 + Ug_i g
        for i in range(Np):
            if i < Nc:
                ux = np.zeros((m, n))
                ug = np.zeros((m, nv))
                ug[:, i * m : (i + 1) * m] = np.eye(m)
            elif self.policy == "terminal":
                ux = K @ Phi[i]
                ug = K @ Gam[i]
            elif self.policy == "zero":
                ux = np.zeros((m, n))
                ug = np.zeros((m, nv))
            else:  # hold
                ux = np.zeros((m, n))
                ug = np.zeros((m, nv))
                ug[:, (Nc - 1) * m : Nc * m] = np.eye(m)
            in_rows_x.append(ux)
            in_rows_g.append(ug)
            Phi[i + 1] = A @ Phi[i] + B @ ux
            Gam[i + 1] = A @ Gam[i] + B @ ug
        # Cost (32): stage i = 1..Np-1 (i = 0 is constant), Nc input terms, terminal P.
        H = np.zeros((nv, nv))
        f = np.zeros(nv)
        const = float(x0 @ self.Q @ x0)
        for i in range(1, Np + 1):
            W_ = self.P if i == Np else self.Q
            GW = Gam[i].T @ W_
            H += GW @ Gam[i]
            px = Phi[i] @ x0
            f += GW @ px
            const += float(px @ W_ @ px)
        for j in range(Nc):
            H[j * m : (j + 1) * m, j * m : (j + 1) * m] += self.R
        H = 2.0 * H
        f = 2.0 * f
        rows, lo, up = [], [], []
        tE = self.E[None, :] - hE
        for i in range(1, Np):
            rows.append(Gam[i][: self.nE])
            off = Phi[i][: self.nE] @ x0
            up.append(tE[i] - off)
            lo.append(-tE[i] - off)
        tV = self.V[None, :] - hV[:Np]
        for i in range(Np):
            if i >= Nc and self.policy != "terminal":
                continue  # zero/hold inputs are fixed by the earlier g: nothing new to bound
            off = in_rows_x[i] @ x0
            rows.append(in_rows_g[i])
            up.append(tV[i] - off)
            lo.append(-tV[i] - off)
        t_rhs = self.fo - hO
        rows.append(self.F @ Gam[Np])
        up.append(t_rhs - self.F @ (Phi[Np] @ x0))
        lo.append(np.full(self.F.shape[0], -_INF))
        C = np.vstack(rows)
        return MPCProblem(
            H=H,
            f=f,
            C=C,
            lower=np.concatenate(lo),
            upper=np.concatenate(up),
            Phi=Phi,
            Gam=Gam,
            const=const,
            tightened_E=tE,
            tightened_V=tV,
            terminal_rhs=t_rhs,
        )

    def solve(self, A, B, K, x0) -> MPCSolution:
        """Build and solve; on failure use the shifted previous plan, then g = 0 (K e alone)."""
        prob = self.build(A, B, K, x0)
        nv = self.m * self.Nc
        if np.any(prob.lower > prob.upper):
            status = -1  # a tightened set is empty: infeasible before solving
            g = None
        else:
            g, _, status, _ = daqp.solve(
                np.ascontiguousarray(prob.H),
                np.ascontiguousarray(prob.f),
                np.ascontiguousarray(prob.C),
                np.ascontiguousarray(prob.upper),
                np.ascontiguousarray(prob.lower),
                np.zeros(prob.C.shape[0], dtype=np.int32),
            )
        fallback = ""
        if status != 1 or g is None or not np.all(np.isfinite(g)):
            if self._prev is not None:
                g = np.concatenate([self._prev[self.m :], self._prev[-self.m :]])
                fallback = "shifted"
            else:
                g = np.zeros(nv)
                fallback = "feedback"
            self._prev = None  # a second failure in a row falls back to K e alone
        else:
            g = np.asarray(g, dtype=float)
            self._prev = g.copy()
        x_nom = np.einsum("ijk,k->ij", prob.Phi, x0) + np.einsum("ijk,k->ij", prob.Gam, g)
        return MPCSolution(
            g=g.reshape(self.Nc, self.m),
            x_nom=x_nom,
            status=int(status),
            fallback=fallback,
            problem=prob,
        )
