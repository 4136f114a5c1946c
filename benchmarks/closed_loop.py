"""Closed-loop benchmark: the full paper scenario (design cached) flown by the compiled loop and
by the Python loop (the reference implementation) back to back, their real-time factors, the
ratio, the largest difference between their logged states, and the split of wall time.

Usage: python benchmarks/closed_loop.py [--json] [--out results/bench_closed_loop.json]
"""

from __future__ import annotations

import platform

import numpy as np
from _common import bench_main

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop

REPEATS = 3


def _split(t: dict) -> dict:
    wall = t["wall_seconds"]
    parts = ("plant", "inner", "outer", "logging")
    out = {f"{p}_fraction": t[f"{p}_seconds"] / wall for p in parts}
    out["other_fraction"] = 1.0 - sum(out.values())
    return out


def run() -> dict:
    scenario = load_scenario()
    params = load_parameters()
    config = load_controller_config()
    design, _ = get_design(params, config)
    for loop in ("compiled", "python"):  # compile and load everything outside the timing
        run_closed_loop(scenario.shortened(1.0), config, params, design=design, loop=loop)
    runs = {"compiled": [], "python": []}
    for _ in range(REPEATS):  # interleaved, so that both see the same machine load
        for loop in runs:
            runs[loop].append(run_closed_loop(scenario, config, params, design=design, loop=loop))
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


if __name__ == "__main__":
    bench_main(run, "closed_loop", __doc__)
