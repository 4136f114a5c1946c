"""Closed-loop benchmark: real-time factor of the full paper scenario (design cached) and the split
of wall time between plant, inner loop, outer loop and logging.

Usage: python benchmarks/closed_loop.py [--json] [--out results/bench_closed_loop.json]
"""

from __future__ import annotations

import numpy as np
from _common import bench_main

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.sim.cascade import run_closed_loop
from tiltrotor.sim.scenario import load_scenario

REPEATS = 3


def run() -> dict:
    scenario = load_scenario()
    params = load_parameters()
    config = load_controller_config()
    design, _ = get_design(params, config)
    run_closed_loop(scenario.shortened(1.0), config, params, design=design)  # load compiled code
    runs = [run_closed_loop(scenario, config, params, design=design) for _ in range(REPEATS)]
    timings = [r.meta["timing"] for r in runs]
    best = max(range(REPEATS), key=lambda i: timings[i]["real_time_factor"])
    t = timings[best]
    wall = t["wall_seconds"]
    other = (
        wall - t["plant_seconds"] - t["inner_seconds"] - t["outer_seconds"] - t["logging_seconds"]
    )
    m = runs[best].meta["metrics"]
    return {
        "real_time_factor": t["real_time_factor"],
        "real_time_factor_median": float(np.median([x["real_time_factor"] for x in timings])),
        "simulated_seconds": scenario.simulation.duration,
        "wall_seconds": wall,
        "plant_fraction": t["plant_seconds"] / wall,
        "inner_fraction": t["inner_seconds"] / wall,
        "outer_fraction": t["outer_seconds"] / wall,
        "logging_fraction": t["logging_seconds"] / wall,
        "other_fraction": other / wall,
        "plant_dt": scenario.simulation.plant_dt,
        "inner_step_us_median": m["inner_step_us_median"],
        "outer_step_us_median": m["outer_step_us_median"],
        "repeats": REPEATS,
    }


if __name__ == "__main__":
    bench_main(run, "closed_loop", __doc__)
