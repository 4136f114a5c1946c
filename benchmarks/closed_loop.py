"""Closed-loop benchmark: the full paper scenario (design cached) flown by the compiled loop and
by the Python loop (the reference implementation) back to back, their real-time factors, the
ratio, the largest difference between their logged states, and the split of wall time (and the
real-time factor the plant and the inner loop alone allow).

The outer step in the loop: its median and p99 over the flight's outer steps [us], and against
cvxpy + OSQP on the condensed QP of each of those steps (rebuilt from the logged error state and
the reference's acceleration, as ``benchmarks/outer.py`` builds it, rate rows included), each
solved once; our C solver on the same rebuilt QPs checks them.

With ``--baseline SRC`` (a source tree such as ``/work/main/src``), that tree's compiled loop
flies in a child process between our flights (same machine load): its real-time factor, ours
over it, and the largest difference between the two flights' states (0: bit-identical).

Usage: python benchmarks/closed_loop.py [--json] [--out results/bench_closed_loop.json]
[--baseline SRC]
"""

from __future__ import annotations

import platform
import time

import numpy as np
from _baseline import Baseline
from _common import bench_main

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.control.outer import OuterController
from tiltrotor.model import load_parameters
from tiltrotor.native.library import solve_qp
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop

REPEATS = 3


def _split(t: dict) -> dict:
    wall = t["wall_seconds"]
    parts = ("plant", "inner", "outer", "logging")
    out = {f"{p}_fraction": t[f"{p}_seconds"] / wall for p in parts}
    out["other_fraction"] = 1.0 - sum(out.values())
    return out


def _cvxpy_in_loop(result, scenario, params, config, design) -> dict:
    """cvxpy + OSQP on the condensed QP of every outer step of ``result`` (one call each), the
    largest difference of its first input from our C solver's on the same QP, and the median
    of the flight's own outer steps over it."""
    from outer import CvxpyMPC  # benchmarks/outer.py: imports cvxpy

    outer = design.outer
    py = OuterController(params, outer)
    ratio, Ts = config.inner_steps_per_outer, config.inner.Ts
    reference = scenario.reference(config.outer.accel_max)
    err, dups = np.asarray(result["outer_error"]), np.asarray(result["outer_delta_upsilon"])
    x = np.asarray(result["x"])
    lim = config.outer.rate_limit
    solver, times, diffs = None, [], []
    for j in range(err.shape[0]):
        k = j * ratio
        ref = np.asarray(reference.sample(np.array([k * Ts]))).reshape(4, 5)
        psi = x[k, 5]
        Rt = np.array([[np.cos(psi), np.sin(psi)], [-np.sin(psi), np.cos(psi)]])
        iota, _ = outer.lpv.weights(Rt @ ref[0:2, 2])
        qp, _ = py.mpc.problem_at(iota, err[j])
        nv = qp.H.shape[0]
        prev = dups[j - 1] if j > 0 else np.zeros(2)
        C = np.vstack([qp.C, np.eye(2, nv)])
        lo = np.concatenate([qp.lower, prev - lim])
        up = np.concatenate([qp.upper, prev + lim])
        g_c, status, _, _ = solve_qp(qp.H, qp.f, C, lo, up)
        if status != 1:
            continue  # ours dropped the rate rows or fell back: not the same QP
        solver = solver or CvxpyMPC(nv, C.shape[0])
        t = time.perf_counter()
        g = solver.solve(qp.H, qp.f, C, lo, up)
        times.append(time.perf_counter() - t)
        diffs.append(float(np.abs(g[:2] - g_c[:2]).max()))
    ours = np.asarray(result["t_outer"], dtype=float)
    return {
        "cvxpy_osqp_in_loop_us_median": float(np.median(times) * 1e6),
        "outer_speedup_vs_cvxpy_in_loop": float(np.median(times) / np.median(ours)),
        "cvxpy_in_loop_max_abs_difference_g0": float(np.max(diffs)),
        "cvxpy_in_loop_steps": len(times),
    }


def run(args) -> dict:
    scenario = load_scenario()
    params = load_parameters()
    config = load_controller_config()
    design, _ = get_design(params, config)
    for loop in ("compiled", "python"):  # compile and load everything outside the timing
        run_closed_loop(scenario.shortened(1.0), config, params, design=design, loop=loop)
    base = Baseline(args.baseline) if args.baseline else None
    runs = {"compiled": [], "python": []}
    based = []
    for _ in range(REPEATS):  # interleaved, so that all see the same machine load
        for loop in runs:
            runs[loop].append(run_closed_loop(scenario, config, params, design=design, loop=loop))
        if base is not None:
            based.append(base.fly())
    if base is not None:
        base.close()
    rtf = {k: [r.meta["timing"]["real_time_factor"] for r in v] for k, v in runs.items()}
    best = {k: int(np.argmax(v)) for k, v in rtf.items()}
    c, p = runs["compiled"][best["compiled"]], runs["python"][best["python"]]
    diff = max(float(np.abs(c[k] - p[k]).max()) for k in ("x", "u"))
    m = c.meta["metrics"]
    out = {
        "real_time_factor": rtf["compiled"][best["compiled"]],
        "python_loop_real_time_factor": rtf["python"][best["python"]],
        "speedup": rtf["compiled"][best["compiled"]] / rtf["python"][best["python"]],
        "real_time_factor_median": float(np.median(rtf["compiled"])),
        "python_loop_real_time_factor_median": float(np.median(rtf["python"])),
        "max_abs_difference": diff,
        "simulated_seconds": scenario.simulation.duration,
        "wall_seconds": c.meta["timing"]["wall_seconds"],
        "python_loop_wall_seconds": p.meta["timing"]["wall_seconds"],
    }
    t_outer = np.asarray(c["t_outer"], dtype=float) * 1e6
    pooled = np.concatenate([np.asarray(r["t_outer"], dtype=float) for r in runs["compiled"]])
    out["outer_step_us_p99"] = float(np.percentile(t_outer, 99))
    out["outer_step_us_p99_all_runs"] = float(np.percentile(pooled * 1e6, 99))
    out.update(_cvxpy_in_loop(c, scenario, params, config, design))
    if based:
        b_rtf = [b["real_time_factor"] for b in based]
        out["baseline_src"] = base.src
        out["baseline_real_time_factor"] = max(b_rtf)
        out["baseline_real_time_factor_median"] = float(np.median(b_rtf))
        out["speedup_vs_baseline"] = out["real_time_factor"] / max(b_rtf)
        out["speedup_vs_baseline_median"] = out["real_time_factor_median"] / float(np.median(b_rtf))
        out["baseline_outer_step_us_median"] = float(
            np.median([b["outer_step_us_median"] for b in based])
        )
        out["baseline_outer_step_us_p99"] = float(
            np.median([b["outer_step_us_p99"] for b in based])
        )
        out["max_abs_difference_vs_baseline"] = float(
            np.abs(np.asarray(based[0]["x"]) - np.asarray(c["x"])).max()
        )
    # what the plant and the inner loop alone allow: the real-time factor were the outer step,
    # the logging and the Python between chunks free
    t = c.meta["timing"]
    out["real_time_factor_plant_and_inner_only"] = scenario.simulation.duration / (
        t["plant_seconds"] + t["inner_seconds"]
    )
    out.update(_split(c.meta["timing"]))
    out.update({f"python_loop_{k}": v for k, v in _split(p.meta["timing"]).items()})
    out.update(
        {
            "plant_dt": scenario.simulation.plant_dt,
            "inner_step_us_median": m["inner_step_us_median"],
            "outer_step_us_median": m["outer_step_us_median"],
            "outer_step_us_max": m["outer_step_us_max"],
            "repeats": REPEATS,
            "machine": f"{platform.machine()} {platform.processor()}".strip(),
            "python": platform.python_version(),
        }
    )
    return out


def _arguments(ap) -> None:
    ap.add_argument("--baseline", default=None, help="a source tree timed in the same run")


if __name__ == "__main__":
    bench_main(run, "closed_loop", __doc__, arguments=_arguments)
