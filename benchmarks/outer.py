"""Outer-loop benchmark: one whole tube-MPC step in one compiled call (errors, interpolation,
K(zeta), tightening, condensed QP with its rate rows solved in C, fallbacks, eq. (13)) against the
identical QP (the same matrices) in a parameterized cvxpy + OSQP formulation and against the
Python reference step (numpy glue + DAQP), in the same run; plus the offline design times and
the size of the terminal set.

With ``--baseline SRC`` (a source tree such as ``/work/main/src``), the same library built with
that tree's hand-written C files (``native/csrc``; the generated files are this tree's, with
the terminal rows generated for a tree whose C does not compute them) steps
the same cases alternately with ours: its median and p99, ours over it, and whether every
output of every case is bit-identical.

Usage: python benchmarks/outer.py [--json] [--out results/bench_outer.json] [--baseline SRC]
"""

from __future__ import annotations

import ctypes
import platform
import time
from pathlib import Path

import cvxpy as cp
import numpy as np
from _common import bench_main

from tiltrotor import load_plant
from tiltrotor.build.compiler import dense_function, generate_group, load_library
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.control.outer import OuterController
from tiltrotor.control.outer_step import post_function, pre_function
from tiltrotor.native import abi
from tiltrotor.native.library import NativeCascade, solve_qp
from tiltrotor.native.sources import GLUE_FILES

N_SAMPLES = 1000
REPEATS = 5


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

    def solve(self, H, f, C, lo, up) -> np.ndarray:
        self.Hs.value = np.linalg.cholesky(H).T
        self.f.value = f
        self.C.value = C
        self.lo.value = np.maximum(lo, -1e6)
        self.up.value = up
        self.prob.solve(solver=cp.OSQP, eps_abs=1e-7, eps_rel=1e-7, warm_start=True)
        return self.g.value


def _states(design, outer, rng, n):
    """Measured states around the hover trim in flight-like ranges (position errors up to
    0.3 m, speeds up to 0.3 m/s, any heading, small swings) and references with accelerations
    in the LPV box; some make rows of the QP active."""
    cases = []
    amax = outer.config.accel_max
    for _ in range(n):
        x = design.trim.x.copy()
        x[0:2] += rng.uniform(-0.3, 0.3, 2)
        x[2] += rng.uniform(-0.05, 0.05)
        x[5] += rng.uniform(-np.pi, np.pi)
        x[8:10] += rng.uniform(-0.05, 0.05, 2)
        x[10:12] += rng.uniform(-0.3, 0.3, 2)
        x[18:20] += rng.uniform(-0.1, 0.1, 2)
        ref = np.zeros((4, 5))
        ref[0:2, 2] = rng.uniform(-amax, amax, 2)
        ref[0:2, 1] = rng.uniform(-0.3, 0.3, 2)
        cases.append((x, ref))
    return cases


def _whole_outer_file(py: OuterController, params) -> dict:
    """``tr_gen_outer.c`` and ``.h`` with the terminal rows generated (as trees before the
    library computed them, ``terminal_rows`` in ``tiltrotor.c``, built it)."""
    pre, post = pre_function(py)[0], post_function(py, params)
    return generate_group(
        "tr_gen_outer",
        [dense_function(pre, "tr_outer_pre"), dense_function(post, "tr_outer_post")],
    )


def _against_baseline(native, cases, src: str, py: OuterController, params) -> dict:
    """Our outer step and the baseline's (its C glue) on every case, alternating, fastest of
    REPEATS calls each from a fresh context; whether their outputs are bit-identical."""
    files = dict(native.sources.files)
    glue = {n: Path(src, "tiltrotor", "native", "csrc", n).read_text() for n in GLUE_FILES}
    files.update(glue)
    if "terminal_rows" not in glue["tiltrotor.c"]:
        files.update(_whole_outer_file(py, params))
    base = load_library(
        "tiltrotor_cascade",
        files,
        {"tr_gen_outer.c": "-O1"},
        ("tiltrotor_init", "tiltrotor_outer_step"),
    )
    d = ctypes.POINTER(ctypes.c_double)
    base.tiltrotor_init.argtypes = [ctypes.c_void_p]
    base.tiltrotor_outer_step.argtypes = [ctypes.c_void_p, d, d, ctypes.c_void_p]
    libs = {"ours": native.lib, "baseline": base}
    ctx = {k: ctypes.create_string_buffer(native.lib.tiltrotor_ctx_size()) for k in libs}
    out_t = abi.OUTER_OUT.ctypes_class(native.dims)
    x, r = np.zeros(20), np.zeros(20)
    px, pr = x.ctypes.data_as(d), r.ctypes.data_as(d)
    times = {k: [] for k in libs}
    same = True
    for xc, ref in cases:
        x[:], r[:] = xc, ref.ravel()
        outs = {}
        for k, lib in libs.items():
            out, best = out_t(), np.inf
            for _ in range(REPEATS):
                lib.tiltrotor_init(ctx[k])
                t = time.perf_counter()
                lib.tiltrotor_outer_step(ctx[k], px, pr, ctypes.byref(out))
                best = min(best, time.perf_counter() - t)
            times[k].append(best * 1e6)
            outs[k] = bytes(out)
        same &= outs["ours"] == outs["baseline"]
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {
        "baseline_src": str(Path(src).resolve()),
        "baseline_mpc_step_us_median": med["baseline"],
        "baseline_mpc_step_us_p99": float(np.percentile(times["baseline"], 99)),
        "ours_alternating_us_median": med["ours"],
        "ours_alternating_us_p99": float(np.percentile(times["ours"], 99)),
        "speedup_vs_baseline": med["baseline"] / med["ours"],
        "outputs_bit_identical_to_baseline": bool(same),
    }


def run(args) -> dict:
    plant = load_plant()
    params = plant.params
    config = load_controller_config()
    t0 = time.perf_counter()
    design = get_design(params, config)[0]
    design_s = time.perf_counter() - t0
    outer = design.outer
    native = NativeCascade(params, design, config)
    lib, ctx = native.lib, native.context
    py = OuterController(params, outer)
    rng = np.random.default_rng(1)
    cases = _states(design, outer, rng, N_SAMPLES)
    # Our step: the whole online outer step in one compiled call (errors, load angles, weights,
    # delay prediction, K(zeta), tightening, condensation, the QP with its rate rows and
    # fallbacks, eq. (13)), from a fresh context each time (no previous plan), timed alone.
    # Each case is timed REPEATS times (fresh context each time) and its fastest time kept:
    # what the step costs on these data without the preemptions of a shared machine (the
    # slowest single call is reported too).
    ours, raw, first, results = [], [], [], []
    out = native._out
    x_buf, r_buf = native._x, native._ref
    px, pr = native._ptr[0], native._ptr[1]
    for x, ref in cases:
        x_buf[:] = x
        r_buf[:] = ref.ravel()
        times = []
        for _ in range(REPEATS):
            lib.tiltrotor_init(ctx)
            t = time.perf_counter()
            ev = lib.tiltrotor_outer_step(ctx, px, pr, ctypes.byref(out))
            times.append(time.perf_counter() - t)
        ours.append(min(times))
        raw.append(max(times))
        first.append(times[0])
        results.append((ev, np.ctypeslib.as_array(out.delta_upsilon).copy(), out.error[:]))
    # The Python reference step (numpy glue, the compiled QP build, DAQP) on the same cases.
    python = []
    for x, ref in cases:
        py.reset()
        t = time.perf_counter()
        py.step(x, ref[0:2, 0:3], design.trim.u)
        python.append(time.perf_counter() - t)
    # cvxpy + OSQP on the very QP our step solved (rate rows included), timed alone.
    lim = config.outer.rate_limit
    theirs, diffs, active = [], [], 0
    ref_solver = None
    for (x, ref), (ev, _dups, err) in zip(cases, results, strict=True):
        if ev < 0 or ev & 7:
            continue  # a fallback or a dropped rate row: not the same QP
        psi = x[5]
        Rt = np.array([[np.cos(psi), np.sin(psi)], [-np.sin(psi), np.cos(psi)]])
        iota, _ = outer.lpv.weights(Rt @ ref[0:2, 2])
        qp, _ = py.mpc.problem_at(iota, np.array(err))
        nv = qp.H.shape[0]
        C = np.vstack([qp.C, np.eye(2, nv)])
        lo = np.concatenate([qp.lower, -np.full(2, lim)])
        up = np.concatenate([qp.upper, np.full(2, lim)])
        if ref_solver is None:
            ref_solver = CvxpyMPC(nv, C.shape[0])
        t = time.perf_counter()
        g = ref_solver.solve(qp.H, qp.f, C, lo, up)
        theirs.append(time.perf_counter() - t)
        # against our C solver on this very QP (Delta Upsilon adds K(zeta) e_hat to g_0)
        g_c = solve_qp(qp.H, qp.f, C, lo, up)[0]
        diffs.append(float(np.abs(g[:2] - g_c[:2]).max()))
        active += int(np.any(C @ g >= up - 1e-6) or np.any(C @ g <= lo + 1e-6))
    ours_us = np.array(ours) * 1e6
    first_us = np.array(first) * 1e6
    theirs_us = np.array(theirs) * 1e6
    py_us = np.array(python) * 1e6
    extra = _against_baseline(native, cases, args.baseline, py, params) if args.baseline else {}
    return {
        **extra,
        "mpc_step_us_median": float(np.median(ours_us)),
        "mpc_step_us_p99": float(np.percentile(ours_us, 99)),
        "mpc_step_us_max": float(np.max(ours_us)),
        "mpc_step_us_max_raw": float(np.max(raw) * 1e6),
        "timing": f"fastest of {REPEATS} calls per case",
        "python_step_us_median": float(np.median(py_us)),
        "python_step_us_p99": float(np.percentile(py_us, 99)),
        "cvxpy_osqp_step_us_median": float(np.median(theirs_us)),
        "cvxpy_osqp_step_us_p99": float(np.percentile(theirs_us, 99)),
        # like for like: one call each (the median of single calls, as cvxpy's)
        "speedup": float(np.median(theirs_us) / np.median(first_us)),
        "mpc_step_us_median_single_call": float(np.median(first_us)),
        "speedup_vs_python_step": float(np.median(py_us) / np.median(first_us)),
        "max_abs_difference_g0": float(np.max(diffs)),
        "compared_cases": len(diffs),
        "cases_with_active_rows": active,
        "qp_variables": int(qp.H.shape[0]),
        "qp_constraints": int(C.shape[0]),
        "design_seconds": design_s,
        "lmi_seconds": float(outer.lyapunov.solve_time),
        "terminal_seconds": float(outer.omega.time_s),
        "terminal_halfspaces": int(outer.omega.polytope.A.shape[0]),
        "machine": f"{platform.machine()} {platform.processor()}".strip(),
    }


def _arguments(ap) -> None:
    ap.add_argument("--baseline", default=None, help="a source tree whose C glue is compared")


if __name__ == "__main__":
    bench_main(run, "outer", __doc__, arguments=_arguments)
