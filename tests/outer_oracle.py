"""Test oracle: the outer step written out in numpy (the implementation before the step became
the generated ``tr_outer_pre`` and ``tr_outer_post``), around the planner's own compiled QP and
an independent numpy eq. (13) and load-angle transformation."""

import numpy as np

from tiltrotor.control.outer_step import known_terms_function


class NumpyOuterStep:
    """The reference outer step of an :class:`~tiltrotor.control.outer.OuterController`: same
    design, planner and memory semantics, plain numpy logic.

    ``step(x, ref, u)`` -> (phi_d, theta_d, upsilon, delta_upsilon, error, solution, K).
    """

    def __init__(self, outer, params):
        self.outer = outer
        self.cfg, self.lpv = outer.cfg, outer.lpv
        self._known = known_terms_function(params)
        self.reset()

    def reset(self):
        self.integral = np.zeros(2)
        self.ups_prev = None
        self.dups_prev = np.zeros(2)
        self.prediction = np.zeros(10)
        self.dhat = np.zeros(2)  # inertial
        self.outer.mpc.reset()

    def step(self, x, ref, u):
        cfg, lpv, outer = self.cfg, self.lpv, self.outer
        psi = x[5]
        c, s = np.cos(psi), np.sin(psi)
        Rt = np.array([[c, s], [-s, c]])  # inertial -> heading frame
        e_pos = Rt @ (x[0:2] - ref[:, 0])
        e_vel = Rt @ (x[10:12] - ref[:, 1])
        zeta = Rt @ ref[:, 2]
        gam, dgam = equivalent_load_angles(x[:10], x[10:], outer.q_trim, outer.rope_length)
        g_ref = lpv.gamma_eq + outer.S_gamma @ zeta
        err = np.concatenate([e_pos, gam - g_ref, e_vel, dgam, Rt @ self.integral])
        iota, _ = lpv.weights(zeta)
        A_, B_, _ = lpv.at(zeta)
        self._measured = err.copy()
        d_h = Rt @ self.dhat
        if cfg.disturbance_gain > 0 and self.ups_prev is not None:
            # offset-free estimate: the force that explains the last residual, least squares
            r = err - self.prediction
            d_h = d_h + cfg.disturbance_gain * np.linalg.lstsq(B_, r, rcond=None)[0]
        self.dhat = Rt.T @ d_h
        if cfg.delay_steps:
            ups_tr = lpv.upsilon_gain @ zeta
            u_fl = ups_tr if self.ups_prev is None else Rt @ self.ups_prev
            err = A_ @ err + B_ @ (u_fl - ups_tr + d_h)
        x0 = err if cfg.initial_condition == "measured" else np.zeros(10)
        rate = None
        if cfg.rate_limit > 0:
            rate = (self.dups_prev, np.full(2, cfg.rate_limit))
        planner = outer.mpc
        has_qp = hasattr(planner, "qp_expressions")
        err_meas = self._measured
        if has_qp:
            # the QP's CasADi function itself (the numbers of its compiled wrapper, which
            # test_outer checks; no compile of a wrapper per design for an oracle's steps)
            o = planner.evaluate(iota, x0, compiled=False)
            w = np.asarray(cfg.rate_weight, dtype=float)
            if np.any(w > 0):  # the cost on the command's change: + sum_j w_j (g_0,j - prev_j)^2
                o["H"] = o["H"] + np.diag(np.concatenate([2 * w, np.zeros(o["H"].shape[0] - 2)]))
                o["f"] = o["f"] - np.concatenate(
                    [2 * w * self.dups_prev, np.zeros(o["f"].size - 2)]
                )
            sol, K = planner.solve_pre(o, x0, rate), o["K"]
            dropped = planner.rate_dropped
        else:  # the gain-only planner: K(zeta) by (26) directly
            P, R = outer.design.P, outer.R
            K = -np.linalg.solve(R + B_.T @ P @ B_, B_.T @ P @ A_)
            o = {"tE": np.tile(cfg.E, cfg.Np + 1), "tV": np.tile(cfg.V, cfg.Np)}
            sol, dropped = planner.solve_pre(o, x0), False
        demand = K @ (err - sol.x_nom_now) + sol.g[0]
        V = np.asarray(cfg.V)
        d_ups = np.clip(demand, -V, V)
        # the rate limit: the QP's rate rows, else (a fallback, rows dropped, no QP) a clip
        if cfg.rate_limit > 0 and (sol.fallback or dropped or not has_qp):
            lim = cfg.rate_limit
            d_ups = np.clip(d_ups, self.dups_prev - lim, self.dups_prev + lim)
        self.dups_prev = d_ups
        ups = Rt.T @ (lpv.upsilon_gain @ zeta + d_ups - d_h)
        self.ups_prev = ups
        known = np.array(self._known(x[:10], x[10:], u)).ravel()
        phi_d, theta_d, _ = upsilon_to_attitude(ups, known[0:2], known[2], psi)
        lim = cfg.tilt_max
        phi_d, theta_d = min(max(phi_d, -lim), lim), min(max(theta_d, -lim), lim)
        self.integral = self.integral + lpv.Ts * (x[0:2] - ref[:, 0])
        prediction = err if cfg.delay_steps else A_ @ err + B_ @ d_ups
        self.prediction = prediction
        self.extra = {
            "error_measured": err_meas,
            "prediction": prediction,
            "demand": demand,
            "disturbance": self.dhat.copy(),
        }
        return phi_d, theta_d, ups, d_ups, err, sol, K


def upsilon_to_attitude(ups, n_xy, f_z: float, psi: float):
    """Eq. (13): desired roll and pitch from Upsilon (inertial), n_x, n_y, f_z^B and yaw.

    Returns (phi_d, theta_d, saturated) where saturated tells whether sigma clipped an argument.
    """
    s, c = np.sin(psi), np.cos(psi)
    a1 = ups[0] + n_xy[0]
    a2 = ups[1] + n_xy[1]
    if not (np.isfinite(f_z) and f_z > 1e-6):
        # No usable vertical thrust (free fall, or a non-finite measurement): level attitude,
        # reported as saturated; (13) is undefined there.
        return 0.0, 0.0, True
    arg_phi = (s * a1 - c * a2) / f_z
    phi = np.arcsin(np.clip(arg_phi, -1.0, 1.0))
    arg_theta = (c * a1 + s * a2) / (f_z * np.cos(phi))
    theta = np.arcsin(np.clip(arg_theta, -1.0, 1.0))
    return float(phi), float(theta), bool(abs(arg_phi) > 1 or abs(arg_theta) > 1)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def equivalent_load_angles(q, dq, q_trim, length: float):
    """Load angles and rates re-expressed as if roll and pitch were at the trim.

    The outer model (8) is linearized with the attitude frozen at the hover trim, but the load
    angles gamma are measured relative to the body, which rolls and pitches: a body pitch of
    d theta reads as a load swing of -d theta although the rope has not moved. Feeding that back
    closes a spurious loop (the cascade then goes unstable). So the rope direction is taken in
    the heading frame, d_H = Ry(theta) Rx(phi) d_C4(gamma), rotated into the trim attitude and
    converted back to angles: gamma' with d_C4(gamma') = (Ry(theta_tr) Rx(phi_tr))' d_H. At the
    trim attitude gamma' = gamma exactly.

    Returns
    -------
    (gamma', dgamma') : ndarray (2,), ndarray (2,)
    """
    phi, theta = q[3], q[4]
    g1, g2 = q[8], q[9]
    c1, s1, c2, s2 = np.cos(g1), np.sin(g1), np.cos(g2), np.sin(g2)
    l = length
    d_b = np.array([-l * c1 * s2, l * s1, -l * c1 * c2])
    L = l * np.array([[s1 * s2, -c1 * c2], [c1, 0.0], [s1 * c2, c1 * s2]])
    R_act = _ry(theta) @ _rx(phi)
    R_tr = _ry(q_trim[4]) @ _rx(q_trim[3])
    # Body rate relative to the heading frame: W_eta [dphi, dtheta, 0].
    w_rel = np.array([dq[3], np.cos(phi) * dq[4], -np.sin(phi) * dq[4]])
    e = R_tr.T @ (R_act @ d_b)
    de = R_tr.T @ (R_act @ (np.cross(w_rel, d_b) + L @ dq[8:10]))
    g1e = np.arcsin(np.clip(e[1] / l, -1.0, 1.0))
    g2e = np.arctan2(-e[0], -e[2])
    c1, s1, c2, s2 = np.cos(g1e), np.sin(g1e), np.cos(g2e), np.sin(g2e)
    Le = l * np.array([[s1 * s2, -c1 * c2], [c1, 0.0], [s1 * c2, c1 * s2]])
    # de is tangent to the sphere, so the normal equations are exact (and cheaper than lstsq).
    dg = np.linalg.solve(Le.T @ Le, Le.T @ de)
    return np.array([g1e, g2e]), dg


def equivalent_load_angle_series(q: np.ndarray, q_trim, length: float) -> np.ndarray:
    """The angles of :func:`equivalent_load_angles` for many states at once (no rates).

    Parameters
    ----------
    q : ndarray, shape (N, >= 10)
        Coordinates (rows of a logged state may be passed whole).

    Returns
    -------
    ndarray, shape (N, 2)
        gamma' [rad] per row.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    phi, theta, g1, g2 = q[:, 3], q[:, 4], q[:, 8], q[:, 9]
    c1, s1, c2, s2 = np.cos(g1), np.sin(g1), np.cos(g2), np.sin(g2)
    d_b = length * np.stack([-c1 * s2, s1, -c1 * c2], axis=1)
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    # rows of Ry(theta) Rx(phi) applied to d_b, row by row
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0] = np.stack([ct, st * sf, st * cf], axis=1)
    R[:, 1] = np.stack([np.zeros_like(cf), cf, -sf], axis=1)
    R[:, 2] = np.stack([-st, ct * sf, ct * cf], axis=1)
    R_tr = _ry(q_trim[4]) @ _rx(q_trim[3])
    e = np.einsum("ij,nj->ni", R_tr.T, np.einsum("nij,nj->ni", R, d_b))
    g1e = np.arcsin(np.clip(e[:, 1] / length, -1.0, 1.0))
    g2e = np.arctan2(-e[:, 0], -e[:, 2])
    return np.stack([g1e, g2e], axis=1)
