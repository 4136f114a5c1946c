"""Campaign benchmark: throughput of the Dask engine at 1 and at 2 workers, measured in one run on
the same flights (the shipped montecarlo campaign: 50 s paper-scenario flights with sampled
vehicle, gusts and wind), its parallel efficiency and the per-run overhead of Dask and storage.

``runs_per_hour`` counts flights over the execution phase (tasks submitted to the last row
stored; the designs are prepared and the cluster started before, and reported apart).
``overhead_seconds_per_run`` is, at 1 worker, the execution time minus the flights' own wall time
(measured inside the workers), per flight: scheduling, transfer and the Parquet writes.
``throughput_over_single_flight`` is one worker's throughput in simulated seconds per second
over the real-time factor of one compiled flight of the campaign's first run flown in this
process (the same run of the campaign, its setup outside the timing, best of 3).

Usage: python benchmarks/campaign.py [--json] [--out results/bench_campaign.json] (RUNS env var:
flights per measurement, default 16)
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from _common import bench_main

from tiltrotor._config import from_table
from tiltrotor.campaign import Plan, load_campaign, run_campaign
from tiltrotor.campaign.runner import build_controller, prepare
from tiltrotor.model.params import PlantParameters
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.sim.closed_loop import run_closed_loop

RUNS = int(os.environ.get("RUNS", "16"))


def _measure(workers: int, root: Path) -> dict:
    campaign, base = load_campaign("montecarlo")
    plan = Plan(campaign, base, runs=RUNS)
    df = run_campaign(
        plan, root / f"w{workers}", workers=workers, progress=False, log=lambda m: None
    )
    t = df.attrs["timing"]
    return {
        "runs": len(df),
        "execute_seconds": t["execute_seconds"],
        "cluster_start_seconds": t["cluster_start_seconds"],
        "flight_seconds": float(df["wall_seconds"].sum()),
        "runs_per_hour": 3600.0 * len(df) / t["execute_seconds"],
        "completed": int((df["status"] == "completed").sum()),
    }


def _single_flight() -> tuple[float, float]:
    """(real-time factor, simulated seconds) of the campaign's run 0 flown alone, best of 3."""
    campaign, base = load_campaign("montecarlo")
    plan = Plan(campaign, base, runs=1)
    prepared = prepare(plan, log=lambda m: None)
    name = plan.controller_names[0]
    task = plan.task(0, name, prepared.design_key(plan, name, plan.values(0)), None)
    design = prepared.designs[task.design_key]
    config = plan.config_table(name, task.values)
    ctl = build_controller(name, task.factory, plan.params, design, config)
    params = PlantParameters.from_dict(plan.params.to_dict())
    rtf = []
    for _ in range(3):
        scenario = from_table(Scenario, task.scenario)
        res = run_closed_loop(scenario, config, params, controller=ctl, design=design)
        rtf.append(res.meta["timing"]["real_time_factor"])
    return max(rtf), scenario.simulation.duration


def run() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        one = _measure(1, Path(tmp))
        single, duration = _single_flight()
        two = _measure(2, Path(tmp))
    throughput = one["runs_per_hour"] * duration / 3600.0  # simulated s per s, one worker
    return {
        "machine_cores": os.cpu_count(),
        "runs_per_measurement": RUNS,
        "runs_per_hour_1_worker": one["runs_per_hour"],
        "runs_per_hour_2_workers": two["runs_per_hour"],
        "runs_per_hour": {"1": one["runs_per_hour"], "2": two["runs_per_hour"]},
        "parallel_efficiency": two["runs_per_hour"] / (2.0 * one["runs_per_hour"]),
        "overhead_seconds_per_run": (one["execute_seconds"] - one["flight_seconds"]) / one["runs"],
        "flight_seconds_mean_1_worker": one["flight_seconds"] / one["runs"],
        "cluster_start_seconds": two["cluster_start_seconds"],
        "single_flight_real_time_factor": single,
        "throughput_real_time_factor_1_worker": throughput,
        "throughput_over_single_flight": throughput / single,
        "completed": f"{one['completed']}/{one['runs']}, {two['completed']}/{two['runs']}",
    }


if __name__ == "__main__":
    bench_main(run, "campaign", __doc__)
