"""Test oracle: the inner controller's step written out in Python around the compiled IOFL law
(the implementation before the whole step became one compiled function)."""

import numpy as np

from tiltrotor.control.inner_model import N_OUT, Q1, compiled_inner


class PythonInnerStep:
    """The reference step: same inputs and state as InnerController, plain Python logic."""

    def __init__(self, params, design):
        cfg = design.config
        self.cfg, self.T = cfg, cfg.Ts
        self._law = compiled_inner(params, cfg.decoupling, "step")
        self.K = np.asarray(design.K, dtype=float)
        self.lo, self.hi, self.tmax = params.thrust_min, params.thrust_max, params.tilt_torque_max
        self.meas = (
            np.arange(20) if cfg.decoupling == "full" else np.array(list(Q1) + [10 + i for i in Q1])
        )
        self.counts = np.zeros(4, dtype=int)  # singular, non-finite, thrust sat, torque sat

    def reset(self, u_trim):
        self.f = np.array(u_trim[0:2], dtype=float)
        self.df = np.zeros(2)
        self.ie = np.zeros(N_OUT)
        self.u = np.array(u_trim, dtype=float)

    def step(self, x, ref):
        xb = np.concatenate([x[self.meas], [self.f[0], self.df[0], self.f[1], self.df[1]]])
        u_bar, e_bar, delta, b, det_n = self._law(xb, x[8:10], ref.ravel(), self.ie, self.K)
        if not abs(det_n[0]) > self.cfg.singular_det:
            self.counts[0] += 1
            v = ref[:, 4] + self.K @ e_bar
            lam = self.cfg.singular_damping * float(np.sum(delta * delta))
            u_bar = np.linalg.solve(delta.T @ delta + lam * np.eye(4), delta.T @ (v - b))
        if not np.isfinite(u_bar).all():
            self.counts[1] += 1
            return self.u.copy()
        T, lo, hi = self.T, self.lo, self.hi
        clamped = thrust_sat = False
        f_out, f_new, df_new = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        for i in (0, 1):
            a = float(u_bar[i])
            f_mean = self.f[i] + self.df[i] * (T / 2) + a * (T * T / 6)
            fn = self.f[i] + self.df[i] * T + a * (T * T / 2)
            dfn = self.df[i] + a * T
            if fn < lo or fn > hi:
                thrust_sat = True
                fn = min(max(fn, lo), hi)
                dfn = 0.0
            fa = min(max(f_mean, lo), hi)
            clamped = clamped or thrust_sat or fa != f_mean
            f_out[i], f_new[i], df_new[i] = fa, fn, dfn
        self.counts[2] += thrust_sat
        tau0, tau1 = float(u_bar[2]), float(u_bar[3])
        if abs(tau0) > self.tmax or abs(tau1) > self.tmax:
            self.counts[3] += 1
            clamped = True
            tau0 = min(max(tau0, -self.tmax), self.tmax)
            tau1 = min(max(tau1, -self.tmax), self.tmax)
        if not clamped:
            e4 = self.K @ e_bar
            self.ie = self.ie + (
                e_bar[1::5] * T
                + e_bar[2::5] * (T**2 / 2)
                + e_bar[3::5] * (T**3 / 6)
                + e_bar[4::5] * (T**4 / 24)
                + e4 * (T**5 / 120)
            )
        self.f, self.df = np.array(f_new), np.array(df_new)
        self.u = np.array([f_out[0], f_out[1], tau0, tau1])
        return self.u.copy()
