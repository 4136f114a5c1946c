"""Campaign benchmark: throughput of the Dask engine at 1 and at 2 workers, measured in one run on
the same flights (the shipped montecarlo campaign: 50 s paper-scenario flights with sampled
vehicle, gusts and wind), its parallel efficiency and the per-run overhead of Dask and storage.

``runs_per_hour`` counts flights over the execution phase (tasks submitted to the last row
stored; the designs are prepared, the cluster started and its workers warmed up before, and
reported apart: ``cluster_start_seconds``, ``warm_up_seconds``, the latter the workers given
the compiled libraries and the designs and each flying a short flight that builds its
controller and loads what a flight loads on first use).
``overhead_seconds_per_run`` is, at 1 worker, the execution time minus the flights' own wall time
(measured inside the workers), per flight: scheduling, transfer and the Parquet writes.
``outside_loop_seconds_per_run`` is a flight's wall time in the worker minus its loop's, the
mean (a worker's first flight included), ``outside_loop_seconds_median`` the median flight's.
``throughput_over_single_flight`` is one worker's throughput in simulated seconds per second
over the real-time factor of the same flights (runs 0 to RUNS - 1) flown one after another in
this process by the worker's own function (total simulated time over the total time of their
loops), right before and right after the 1-worker campaign (both sums together: a load that
drifts during the measurement weighs on both sides; ``single_flight_real_time_factor_before``
and ``_after`` give each). The flights differ in cost (their vehicles, gusts and wind are drawn): a single run's best
of 3, the reference before, compared one flight with the campaign's mix.
``throughput_over_worker_flights`` divides the same throughput by the real-time factor of the
worker's own flights (their loops, timed in the worker while it ran the campaign, aggregated the
same way): the share of the worker's time its loops take, which a shared machine's load changes
far less than it changes a flight timed at another moment.
``outside_loop_cpu_seconds_per_run`` (the mean) and ``outside_loop_cpu_seconds_median`` are
the same figure on the CPU clock of the thread that flies: the first CPU_RUNS of those flights
flown again in this process by the worker's function, the flight and its loop timed by
``time.thread_time`` (another process's load, which stretches every wall time on a shared
machine, leaves them nearly unchanged).
``throughput_over_single_flight_with_warm_up`` counts the warm-up as flying time (a source tree
without the warm-up phase does that work in each worker's first flight, inside the execution
phase: this figure compares the two trees on the same terms).

With ``--baseline SRC`` (a source tree, e.g. an archive of main's ``src``) every measurement
runs in a child process, ours and the baseline's alternating ``--repeat`` times on the same
machine load; the table gives each figure's median and range for both.

Usage: python benchmarks/campaign.py [--json] [--out results/bench_campaign.json]
[--baseline SRC] [--repeat N] (RUNS env var: flights per measurement, default 200)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import bench_main

RUNS = int(os.environ.get("RUNS", "200"))  # the issue asks the efficiency on >= 200 flights
CPU_RUNS = 50  # flights timed on the thread's CPU clock (outside_loop_cpu_*)
#: the figures compared between our tree and the baseline (median and range of the repeats)
COMPARED = (
    "throughput_over_single_flight",
    "throughput_over_worker_flights",
    "throughput_over_single_flight_with_warm_up",
    "parallel_efficiency",
    "runs_per_hour_1_worker",
    "runs_per_hour_2_workers",
    "single_flight_real_time_factor",
    "worker_flights_real_time_factor",
    "overhead_seconds_per_run",
    "outside_loop_seconds_per_run",
    "outside_loop_seconds_median",
    "outside_loop_cpu_seconds_per_run",
    "outside_loop_cpu_seconds_median",
    "warm_up_seconds",
)


def _measure(workers: int, root: Path) -> dict:
    from tiltrotor.campaign import Plan, load_campaign, run_campaign

    campaign, base = load_campaign("montecarlo")
    plan = Plan(campaign, base, runs=RUNS)
    df = run_campaign(
        plan, root / f"w{workers}", workers=workers, progress=False, log=lambda m: None
    )
    t = df.attrs["timing"]
    duration = float(plan.base_scenario["simulation"]["duration"])
    rtf = df["real_time_factor"].to_numpy(dtype=float)
    return {
        "runs": len(df),
        "execute_seconds": t["execute_seconds"],
        "cluster_start_seconds": t["cluster_start_seconds"],
        # a tree without the phase warms its workers up in their first flights
        "warm_up_seconds": t.get("warm_up_seconds", 0.0),
        "flight_seconds": float(df["wall_seconds"].sum()),
        "loop_seconds": float(np.sum(duration / rtf)),
        # a flight's own work outside its loop, the median flight (not a worker's first)
        "outside_loop_median": float(
            np.median(df["wall_seconds"].to_numpy(float) - duration / rtf)
        ),
        # aggregate, as the single flights': total simulated time over total loop time
        "flights_real_time_factor": len(df) * duration / float(np.sum(duration / rtf)),
        "runs_per_hour": 3600.0 * len(df) / t["execute_seconds"],
        "completed": int((df["status"] == "completed").sum()),
    }


def _flights(runs: int) -> tuple[list[dict], float]:
    """The rows of the 1-worker measurement's first ``runs`` flights, flown one after another
    in this process by the worker's own function, and the simulated seconds per flight."""
    from tiltrotor.campaign import Plan, load_campaign
    from tiltrotor.campaign.runner import execute, prepare

    campaign, base = load_campaign("montecarlo")
    plan = Plan(campaign, base, runs=runs)
    prepared = prepare(plan, log=lambda m: None)
    name = plan.controller_names[0]
    rows = []
    for i in range(runs):
        task = plan.task(i, name, prepared.design_key(plan, name, plan.values(i)), None)
        design = prepared.designs[task.design_key]
        rows.append(execute(task, design, plan.params.to_dict(), prepared.metric_names))
    return rows, float(plan.base_scenario["simulation"]["duration"])


def _single_flights() -> tuple[float, float]:
    """(total loop seconds, simulated seconds per flight) of the same flights the 1-worker
    measurement flies (runs 0 to RUNS - 1), flown one after another in this process by the
    worker's own function."""
    rows, duration = _flights(RUNS)
    return sum(duration / row["real_time_factor"] for row in rows), duration


def _outside_loop_cpu() -> tuple[float, float]:
    """(mean, median) CPU seconds of this thread a flight spends outside its loop, over the
    first CPU_RUNS flights (:func:`_flights`, after one flown to warm up): the clocks of the
    worker's function and of the compiled loop (their modules' ``time.perf_counter``) are
    ``time.thread_time`` meanwhile, so a row's wall time and loop time are CPU times."""
    import types

    from tiltrotor.campaign import worker
    from tiltrotor.sim import compiled_loop

    clocks = worker.time, compiled_loop.time
    worker.time = compiled_loop.time = types.SimpleNamespace(perf_counter=time.thread_time)
    try:
        _flights(1)
        rows, duration = _flights(CPU_RUNS)
    finally:
        worker.time, compiled_loop.time = clocks
    outside = [row["wall_seconds"] - duration / row["real_time_factor"] for row in rows]
    return float(np.mean(outside)), float(np.median(outside))


def measure() -> dict:
    """One measurement in this process: 1 worker, the same flights alone, 2 workers."""
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        # the single flights flown right before and right after the 1-worker campaign, their
        # loops' times summed: a machine whose load drifts slows both sides alike
        before, duration = _single_flights()
        one = _measure(1, Path(tmp))
        after, _ = _single_flights()
        single = 2 * RUNS * duration / (before + after)
        cpu_mean, cpu_median = _outside_loop_cpu()
        two = _measure(2, Path(tmp))
    throughput = one["runs_per_hour"] * duration / 3600.0  # simulated s per s, one worker
    warm = one["runs"] * duration / (one["execute_seconds"] + one["warm_up_seconds"])
    return {
        "runs_per_measurement": RUNS,
        "runs_per_hour_1_worker": one["runs_per_hour"],
        "runs_per_hour_2_workers": two["runs_per_hour"],
        "runs_per_hour": {"1": one["runs_per_hour"], "2": two["runs_per_hour"]},
        "parallel_efficiency": two["runs_per_hour"] / (2.0 * one["runs_per_hour"]),
        "overhead_seconds_per_run": (one["execute_seconds"] - one["flight_seconds"]) / one["runs"],
        # a flight's own work outside its loop (setup, results, metrics), in the worker
        "outside_loop_seconds_per_run": (one["flight_seconds"] - one["loop_seconds"]) / one["runs"],
        "outside_loop_seconds_median": one["outside_loop_median"],
        "outside_loop_cpu_seconds_per_run": cpu_mean,
        "outside_loop_cpu_seconds_median": cpu_median,
        "flight_seconds_mean_1_worker": one["flight_seconds"] / one["runs"],
        "cluster_start_seconds": two["cluster_start_seconds"],
        "warm_up_seconds": one["warm_up_seconds"],
        "single_flight_real_time_factor": single,
        "single_flight_real_time_factor_before": RUNS * duration / before,
        "single_flight_real_time_factor_after": RUNS * duration / after,
        "worker_flights_real_time_factor": one["flights_real_time_factor"],
        "throughput_real_time_factor_1_worker": throughput,
        "throughput_over_single_flight": throughput / single,
        "throughput_over_worker_flights": throughput / one["flights_real_time_factor"],
        "throughput_over_single_flight_with_warm_up": warm / single,
        "completed": f"{one['completed']}/{one['runs']}, {two['completed']}/{two['runs']}",
        "load_average": [load_start, os.getloadavg()[0]],
    }


def _machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "machine": cpu,
        "machine_cores": os.cpu_count(),
        "python": platform.python_version(),
    }


def _child(src: str) -> dict:
    """:func:`measure` in a child process importing the package from ``src``."""
    env = {**os.environ, "PYTHONPATH": os.path.abspath(src)}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp, "one.json")
        cmd = [sys.executable, __file__, "--measure-only", "--json", "--out", str(out)]
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())


def _spread(values: list) -> dict:
    return {"median": float(np.median(values)), "min": min(values), "max": max(values)}


def run(args) -> dict:
    if args.measure_only:
        return measure()
    if args.baseline is None and args.repeat == 1:
        return {**_machine(), **measure()}
    import tiltrotor

    ours_src = str(Path(tiltrotor.__file__).resolve().parents[1])
    trees = {"ours": ours_src}
    if args.baseline is not None:
        trees["baseline"] = args.baseline
    measured: dict[str, list] = {k: [] for k in trees}
    for _ in range(args.repeat):  # alternating: each tree sees the same machine load
        for name, src in trees.items():
            measured[name].append(_child(src))
    out = {**_machine(), "runs_per_measurement": RUNS, "repeats": args.repeat}
    for name, src in trees.items():
        out[f"{name}_src"] = os.path.abspath(src)
        for key in COMPARED:
            out[f"{name}_{key}"] = _spread([m[key] for m in measured[name]])
        out[f"{name}_completed"] = [m["completed"] for m in measured[name]]
        out[f"{name}_load_average"] = [m["load_average"] for m in measured[name]]
    if "baseline" in trees:
        for key in (
            "throughput_over_single_flight",
            "throughput_over_single_flight_with_warm_up",
            "runs_per_hour_1_worker",
        ):
            ratios = [
                a[key] / b[key] for a, b in zip(measured["ours"], measured["baseline"], strict=True)
            ]
            out[f"{key}_ours_over_baseline"] = _spread(ratios)
    return out


def _table(res: dict) -> str:
    if "ours_src" not in res:
        lines = [f"{'quantity':<44} {'value':>14}"]
        for k, v in res.items():
            lines.append(f"{k:<44} {v:>14.4f}" if isinstance(v, float) else f"{k:<44} {v!s:>14}")
        return "\n".join(lines)
    trees = [t for t in ("ours", "baseline") if f"{t}_src" in res]
    lines = [
        f"{res['machine']}, {res['machine_cores']} cores; {res['runs_per_measurement']} flights "
        f"per measurement, {res['repeats']} repeats (median [min, max])",
        f"{'quantity':<44}" + "".join(f"{t:>30}" for t in trees),
    ]
    for key in COMPARED:
        cells = []
        for t in trees:
            s = res[f"{t}_{key}"]
            cells.append(f"{s['median']:.4g} [{s['min']:.4g}, {s['max']:.4g}]")
        lines.append(f"{key:<44}" + "".join(f"{c:>30}" for c in cells))
    for t in trees:
        lines.append(f"{t}: {res[f'{t}_src']}, load {res[f'{t}_load_average']}")
    for key in (
        "throughput_over_single_flight",
        "throughput_over_single_flight_with_warm_up",
        "runs_per_hour_1_worker",
    ):
        if f"{key}_ours_over_baseline" in res:
            s = res[f"{key}_ours_over_baseline"]
            lines.append(
                f"{key} ours / baseline: {s['median']:.3f} [{s['min']:.3f}, {s['max']:.3f}]"
            )
    return "\n".join(lines)


def _arguments(ap) -> None:
    ap.add_argument("--baseline", default=None, help="a source tree measured in the same run")
    ap.add_argument("--repeat", type=int, default=1, help="measurements per tree, alternating")
    ap.add_argument("--measure-only", action="store_true", help=argparse.SUPPRESS)


if __name__ == "__main__":
    bench_main(run, "campaign", __doc__, table=_table, arguments=_arguments)
