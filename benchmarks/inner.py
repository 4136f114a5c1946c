"""Inner-loop benchmark: LMI design time, microseconds per inner step (the Python controller's
step around its one compiled call, and the C library's step through ctypes), cond(Delta) over a
hover run.

Usage: python benchmarks/inner.py [--json] [--out results/bench_inner.json]
"""

from __future__ import annotations

import time

import numpy as np
from _common import bench_main

from tiltrotor import load_plant
from tiltrotor.analysis.hover import hover_run
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.control.inner import InnerController, design_inner
from tiltrotor.control.inner_model import compiled_inner, extended_state
from tiltrotor.native.library import NativeCascade


def run() -> dict:
    plant = load_plant()
    tr = plant.trim()
    cfg = load_controller_config().inner
    t0 = time.perf_counter()
    design = design_inner(cfg)
    lmi_wall = time.perf_counter() - t0
    # z and yaw steps (the cases the inner loop passes; see the issue note for pitch).
    steps = [(0, 0.5, 1.5, 0.5), (3, 0.5, 1.5, np.deg2rad(30))]
    res = hover_run(plant, tr, design, steps, duration=4.0)
    lie = compiled_inner(plant.params, cfg.decoupling, "lie")
    conds = []
    for k in range(0, len(res.t) - 1, 5):
        xb = extended_state(res.x[k], res.u[k, :2], np.zeros(2), cfg.decoupling)
        d = lie(xb, res.x[k, 8:10])[1]
        d = d / np.linalg.norm(d, axis=0)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        conds.append(np.linalg.cond(d))
    ctl = InnerController(plant.params, design)
    ctl.reset(tr.u)
    ref = np.zeros((4, 5))
    ref[:, 0] = tr.q[2:6]
    samples = []
    for _ in range(3000):
        t = time.perf_counter()
        ctl.step(tr.x, ref)
        samples.append((time.perf_counter() - t) * 1e6)
    # The C library's inner step (shaper + fused IOFL step) through ctypes, same state.
    params = plant.params
    full = get_design(params, load_controller_config())[0]
    native = NativeCascade(params, full)
    lib, ctx = native.lib, native.context
    native._x[:] = tr.x
    flight_ref = np.zeros((4, 5))
    flight_ref[:, 0] = [tr.q[0], tr.q[1], tr.q[2], tr.q[5]]
    native._ref[:] = flight_ref.ravel()
    px, pr, pu, pa = native._ptr
    c_samples = []
    for _ in range(3000):
        t = time.perf_counter()
        lib.tiltrotor_inner_step(ctx, px, pr, pu, pa)
        c_samples.append((time.perf_counter() - t) * 1e6)
    s = design.summary()
    return {
        "native_inner_step_us": float(np.median(c_samples)),
        "native_inner_step_us_p99": float(np.percentile(c_samples, 99)),
        "lmi_seconds": s["lmi_seconds"],
        "lmi_wall_seconds": lmi_wall,
        "inner_step_us": float(np.median(samples)),
        "inner_step_us_p99": float(np.percentile(samples, 99)),
        "h2_bound": s["h2_bound"],
        "h2": s["h2"],
        "hinf_bound": s["hinf_bound"],
        "hinf": s["hinf"],
        "pole_radius": s["pole_radius"],
        "certificate_ok": s["certificate_ok"],
        "cond_delta_equilibrated_max": float(np.max(conds)),
        "cond_delta_equilibrated_median": float(np.median(conds)),
        "decoupling": cfg.decoupling,
    }


if __name__ == "__main__":
    bench_main(run, "inner", __doc__)
