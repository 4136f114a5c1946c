"""Generic linear sampled-data loop: a plant (Ac, Bc; nX states, 4 inputs, the first 20 states
measured) held for T, and a periodic controller given per step type as affine maps
    u = Dy y + Dz Zc,   Zc+ = Ey y + Ez Zc
(step type 0 on outer steps, 1 otherwise; ratio steps per period).  Sensor delay (exact,
fractional part through the plant's own step), loop-at-a-time disk margins on the lifted loop,
delay margins by a closed-loop eigenvalue sweep (same method as tiltrotor.analysis.margins,
re-derived for any plant size)."""

from __future__ import annotations

import math

import numpy as np

from hw import zoh

NM = 20  # measured plant states


def _split(tau, T):
    m = int(math.floor(tau / T + 1e-12))
    fr = tau - m * T
    if fr < 1e-12 * T:
        fr = 0.0
    return m, fr


class Loop:
    def __init__(self, Ac, Bc, maps, T, ratio, keep=None):
        """maps: [(Dy, Dz, Ey, Ez) for the outer step, (...) for the others]; keep: plant state
        indices kept (inner-only analysis drops the unobserved x, y, dx, dy)."""
        self.T, self.ratio = T, ratio
        nX = Ac.shape[0]
        keep = np.arange(nX) if keep is None else np.asarray(keep)
        self.keep = keep
        self.Ac, self.Bc = Ac[np.ix_(keep, keep)], Bc[keep]
        # measured rows: which kept states are the measured ones (y index -> kept index)
        self.meas = [(j, int(np.flatnonzero(keep == j)[0])) for j in range(NM) if j in keep]
        self.maps = maps
        self.nc = maps[0][1].shape[1]

    def step_mats(self, breaks=(), meas_delay=0.0, groups=None):
        """[(A, B, C)] per step of the period over the augmented state
        [X, Zc, X buffers, u buffers]."""
        T = self.T
        nX, nc = self.Ac.shape[0], self.nc
        Ad, Bd = zoh(self.Ac, self.Bc, T)
        m, fr = _split(meas_delay, T)
        nxb = (m + (1 if fr > 0 else 0)) if meas_delay > 0 else 0
        nub = nxb if fr > 0 else 0
        n0 = nX + nc
        N = n0 + nX * nxb + 4 * nub
        ox, ou = n0, n0 + nX * nxb
        # measured state (kept coordinates) over the augmented state
        Yk = np.zeros((nX, N))
        if meas_delay <= 0:
            Yk[:, 0:nX] = np.eye(nX)
        elif fr == 0:
            Yk[:, ox + nX * (m - 1) : ox + nX * m] = np.eye(nX)
        else:
            Af, Bf = zoh(self.Ac, self.Bc, T - fr)
            Yk[:, ox + nX * m : ox + nX * (m + 1)] = Af
            Yk[:, ou + 4 * m : ou + 4 * (m + 1)] = Bf
        if groups is not None and meas_delay > 0:
            now = [k for k in range(nX) if self.keep[k] not in groups]
            Yk[now] = 0.0
            Yk[now, now] = 1.0
        Y = np.zeros((NM, N))
        for j, k in self.meas:
            Y[j] = Yk[k]
        out = []
        for Dy, Dz, Ey, Ez in self.maps:
            U = Dy @ Y
            U[:, nX:n0] += Dz
            A = np.zeros((N, N))
            A[nX:n0] = Ey @ Y
            A[nX:n0, nX:n0] += Ez
            Upl = U.copy()
            Upl[list(breaks)] = 0.0
            A[0:nX, 0:nX] += Ad
            A[0:nX] += Bd @ Upl
            B = np.zeros((N, len(breaks)))
            for j, ch in enumerate(breaks):
                B[0:nX, j] = Bd[:, ch]
            if nxb:
                A[ox : ox + nX, 0:nX] = np.eye(nX)
                for i in range(1, nxb):
                    A[ox + nX * i : ox + nX * (i + 1), ox + nX * (i - 1) : ox + nX * i] = np.eye(nX)
            if nub:
                A[ou : ou + 4] = Upl
                for j, ch in enumerate(breaks):
                    B[ou + ch, j] = 1.0
                for i in range(1, nub):
                    A[ou + 4 * i : ou + 4 * (i + 1), ou + 4 * (i - 1) : ou + 4 * i] = np.eye(4)
            C = U[list(breaks)] if breaks else np.zeros((0, N))
            out.append((A, B, C))
        return [out[0]] + [out[1]] * (self.ratio - 1)

    def monodromy(self, **kw):
        mats = self.step_mats(**kw)
        P = np.eye(mats[0][0].shape[0])
        for A, B, C in mats:
            P = (A + B @ C) @ P
        return P

    def rho(self, **kw):
        return float(np.abs(np.linalg.eigvals(self.monodromy(**kw))).max())

    def lifted(self, breaks):
        mats = self.step_mats(breaks=breaks)
        N = mats[0][0].shape[0]
        nb, r = len(breaks), self.ratio
        Phi, Gam = np.eye(N), np.zeros((N, nb * r))
        Psi, D = np.zeros((nb * r, N)), np.zeros((nb * r, nb * r))
        for p, (A, B, C) in enumerate(mats):
            Psi[p * nb : (p + 1) * nb] = C @ Phi
            D[p * nb : (p + 1) * nb] = C @ Gam
            Gam = A @ Gam
            Gam[:, p * nb : (p + 1) * nb] += B
            Phi = A @ Phi
        return Phi, Gam, Psi, D

    def disk(self, ch, n_freq=600):
        Phi, Gam, Psi, D = self.lifted((ch,))
        m = D.shape[0]
        I = np.eye(m)
        th = np.concatenate(
            [np.logspace(-4, 0, n_freq // 2) * math.pi, np.linspace(1e-3, 1, n_freq // 2) * math.pi]
        )
        N = Phi.shape[0]
        # diagonalise Phi once for speed
        w, V = np.linalg.eig(Phi)
        Gv = np.linalg.solve(V, Gam)
        Pv = Psi @ V
        worst, at = 0.0, 0.0
        for t in th:
            z = np.exp(1j * t)
            G = Pv @ (Gv / (z - w)[:, None]) + D
            S = np.linalg.inv(I - G)
            val = np.abs(np.linalg.eigvals(S - 0.5 * I)).max()
            if val > worst:
                worst, at = val, t / (self.ratio * self.T)
        a = 1.0 / worst / 2
        gain = math.inf if a >= 1 else 20 * math.log10((1 + a) / (1 - a))
        return {"gain_db": gain, "phase_deg": math.degrees(2 * math.atan(a)), "w": at}

    def delay_margin(self, step=0.003, tmax=0.12, groups=None):
        def unstable(t):
            return self.rho(meas_delay=t, groups=groups) >= 1.0

        if self.rho() >= 1.0:
            return 0.0
        lo = 0.0
        t = step
        while t <= tmax + 1e-12:
            if unstable(t):
                hi = t
                for _ in range(7):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if not unstable(mid) else (lo, mid)
                return 0.5 * (lo + hi)
            lo = t
            t += step
        return math.inf
