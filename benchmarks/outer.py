"""Outer-loop benchmark: one tube-MPC step (model interpolation + K(zeta) + tightening + condensed
QP build in one compiled call + DAQP) against the identical QP (the same matrices) in a
parameterized cvxpy + OSQP formulation, in the same run; plus the offline design times and the
size of the terminal set.

Usage: python benchmarks/outer.py [--json] [--out results/bench_outer.json]
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np
from _common import bench_main

from tiltrotor import load_plant
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.outer import OuterController, design_outer

N_SAMPLES = 1000


class CvxpyMPC:
    """The same condensed QP as a DPP-parameterized cvxpy problem solved by OSQP."""

    def __init__(self, n_var: int, n_con: int):
        self.Hs = cp.Parameter((n_var, n_var))  # square root of H (DPP needs H as L'L)
        self.f = cp.Parameter(n_var)
        self.C = cp.Parameter((n_con, n_var))
        self.lo = cp.Parameter(n_con)
        self.up = cp.Parameter(n_con)
        self.g = cp.Variable(n_var)
        obj = 0.5 * cp.sum_squares(self.Hs @ self.g) + self.f @ self.g
        cons = [self.C @ self.g <= self.up, self.C @ self.g >= self.lo]
        self.prob = cp.Problem(cp.Minimize(obj), cons)

    def solve(self, qp) -> np.ndarray:
        self.Hs.value = np.linalg.cholesky(qp.H).T
        self.f.value = qp.f
        self.C.value = qp.C
        self.lo.value = np.maximum(qp.lower, -1e6)
        self.up.value = qp.upper
        self.prob.solve(solver=cp.OSQP, eps_abs=1e-7, eps_rel=1e-7, warm_start=True)
        return self.g.value


def run() -> dict:
    plant = load_plant()
    tr = plant.trim()
    cfg = load_controller_config().outer
    t0 = time.perf_counter()
    design = design_outer(plant.params, tr.q, cfg)
    design_s = time.perf_counter() - t0
    ctl = OuterController(plant.params, design)
    mpc = ctl.mpc
    rng = np.random.default_rng(1)
    scale = np.array([0.1, 0.1, 0.03, 0.03, 0.1, 0.1, 0.05, 0.05, 0.05, 0.05])
    cases = [(rng.uniform(-1, 1, 2), rng.normal(0, 1, 10) * scale) for _ in range(N_SAMPLES)]
    # Each implementation runs over all cases in its own loop (steady state, no cache
    # interference between them), on the same cases in the same process.
    ours, sols = [], []
    for zeta, x0 in cases:
        mpc.reset()
        t = time.perf_counter()
        iota, _ = design.lpv.weights(zeta)
        sol, _, _, _ = mpc.solve_at(iota, x0)
        ours.append(time.perf_counter() - t)
        sols.append(sol)
    ref = CvxpyMPC(sols[0].problem.H.shape[0], sols[0].problem.C.shape[0])
    theirs, diffs = [], []
    for sol in sols:
        if sol.fallback:
            continue
        qp = sol.problem  # the QP data are given to cvxpy: only its own work is timed
        t = time.perf_counter()
        g = ref.solve(qp)
        theirs.append(time.perf_counter() - t)
        diffs.append(float(np.abs(g - sol.g.ravel()).max()))
    ours_us = np.array(ours) * 1e6
    theirs_us = np.array(theirs) * 1e6
    return {
        "mpc_step_us_median": float(np.median(ours_us)),
        "mpc_step_us_p99": float(np.percentile(ours_us, 99)),
        "cvxpy_osqp_step_us_median": float(np.median(theirs_us)),
        "cvxpy_osqp_step_us_p99": float(np.percentile(theirs_us, 99)),
        "speedup": float(np.median(theirs_us) / np.median(ours_us)),
        "max_abs_difference_g": float(np.max(diffs)),
        "compared_cases": len(diffs),
        "qp_variables": int(qp.H.shape[0]),
        "qp_constraints": int(qp.C.shape[0]),
        "design_seconds": design_s,
        "lmi_seconds": float(design.lyapunov.solve_time),
        "terminal_seconds": float(design.omega.time_s),
        "terminal_halfspaces": int(design.omega.polytope.A.shape[0]),
    }


if __name__ == "__main__":
    bench_main(run, "outer", __doc__)
