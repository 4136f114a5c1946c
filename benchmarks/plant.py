"""Plant benchmark: forward dynamics, one 12 ms interval, open-loop real-time factor.

Usage: python benchmarks/plant.py [--json] [--out results/bench_plant.json]
"""

from __future__ import annotations

import platform
import time

import numpy as np
from _common import bench_main

from tiltrotor import load_plant
from tiltrotor.control.config import load_controller_config
from tiltrotor.model.simulate import _native_xdot


def _median_us(fn, n: int, repeat: int = 7) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t) / n * 1e6)
    return float(np.median(times))


def run() -> dict:
    Ts = load_controller_config().inner.Ts  # the inner period the loop holds inputs over
    plant = load_plant()
    tr = plant.trim()
    sim = plant.simulator(dt=1e-3)
    x = tr.x.copy()
    x[18] = 0.3
    u, d = tr.u, np.zeros(6)  # forces on the vehicle and on the load [N]
    sim.step(x, u, d, Ts)  # compile/load outside the timing
    xdot = _native_xdot()
    fd_us = _median_us(lambda: xdot(x, u, d, plant.p), 5000)
    fd_vm_us = _median_us(lambda: plant.accelerations(x[:10], x[10:], u, d), 200)
    step_samples = []
    for _ in range(2000):
        t = time.perf_counter()
        sim.step(x, u, d, Ts)
        step_samples.append((time.perf_counter() - t) * 1e6)
    interval_us = float(np.median(step_samples))
    # Open-loop real-time factor: 10 s of simulated flight in 12 ms intervals.
    t0 = time.perf_counter()
    xs = tr.x.copy()
    for _ in range(int(round(10.0 / Ts))):
        xs = sim.step(xs, u, d, Ts)
    wall = time.perf_counter() - t0
    return {
        "fd_eval_us": fd_us,
        "fd_eval_casadi_vm_us": fd_vm_us,
        "fd_speedup_vs_casadi_vm": fd_vm_us / fd_us,
        "interval_12ms_us": interval_us,
        "interval_12ms_us_p99": float(np.percentile(step_samples, 99)),
        "rk4_substeps_per_interval": sim.substeps(Ts),
        "open_loop_rtf": 10.0 / wall,
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    }


if __name__ == "__main__":
    bench_main(run, "plant", __doc__)
