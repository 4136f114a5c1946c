"""Why the inner loop cannot hold a 36 ms delay margin (issue 20): the margin of each output's
linear loop of the IOFL against the speed the cascade needs.

After the input-output linearisation each output is a chain of four integrators (plus the
integral of its error) closed by the row of K that acts on it, sampled at T_si with a zero-order
hold. Broken at that output's input v, the loop is L(z) = -K_j (zI - A_j)^-1 B_j; a delay tau
adds the phase -w tau, so the delay margin is min over the crossovers |L| = 1 of (phase margin /
w). The loop's high-frequency gain is the sum of its closed-loop pole speeds, so a margin of 36 ms
needs pole speeds that sum to about 35 rad/s.

Two families of phi/theta gains are flown on the paper scenario (the shipped z and psi rows kept):
the LMI design (39)-(42) at attitude bandwidths w, and pole placement with all five poles at one
speed w (the loop with the least high-frequency gain for its low-frequency gain, by Maclaurin's
inequality on the characteristic polynomial's coefficients). Each row: the phi/theta chain's
delay margin, 1/||S||_inf, and the flight (rms_xy or where it was lost).

Usage: python benchmarks/inner_bandwidth.py [--json] [--out results/bench_inner_bandwidth.json]
"""

from __future__ import annotations

import dataclasses

import control as ct
import numpy as np
from _common import bench_main

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.control.inner import design_inner
from tiltrotor.control.lmi import LMIDesignError, pid_chain_error_model
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop

LMI_BANDWIDTHS = (5.0, 8.0, 10.0, 12.0, 15.0, 20.0)
POLE_SPEEDS = (7.0, 10.0, 14.0, 18.0, 25.0)
PITCH = 2  # theta's row of K (phi's is the same design)


def chain_margins(K_row: np.ndarray, Ts: float, j: int) -> dict:
    """Delay margin [ms], the crossover [rad/s] where it binds, 1/||S||_inf and the sum of the
    closed-loop pole speeds [rad/s] of output j's loop with the gain row K_row (20,)."""
    A, B, _ = pid_chain_error_model(4, 4, Ts)
    idx = slice(5 * j, 5 * j + 5)
    Aj, Bj, Kj = A[idx, idx], B[idx, j : j + 1], np.atleast_2d(K_row[idx])
    w = np.linspace(1e-3, np.pi / Ts, 40000)
    L = np.array(
        [(-Kj @ np.linalg.solve(np.exp(1j * x * Ts) * np.eye(5) - Aj, Bj))[0, 0] for x in w]
    )
    cross = np.flatnonzero(np.diff(np.sign(np.abs(L) - 1.0)))
    lag = np.mod(np.angle(L[cross]) - np.pi, 2 * np.pi)  # phase that a delay may still add
    dm = lag / w[cross]
    k = int(np.argmin(dm)) if dm.size else None
    S = ct.ss(Aj, Bj, -Kj, 0, Ts)
    _, _, sm, _, _, _ = ct.stability_margins(S)
    speeds = -np.log(np.abs(np.linalg.eigvals(Aj + Bj @ Kj))) / Ts
    return {
        "delay_margin_ms": float(1e3 * dm[k]) if k is not None else float("inf"),
        "crossover_rad_s": float(w[cross][k]) if k is not None else float("nan"),
        "inverse_peak_sensitivity": float(sm),
        "pole_speed_sum_rad_s": float(speeds.sum()),
    }


def _fly(design, config) -> dict:
    try:
        res = run_closed_loop(load_scenario(), config, design=design)
    except IncompleteRun as exc:
        res = exc.results
    lost = res.meta["status"] != "completed"
    return {
        "status": res.meta["status"],
        "rms_xy": res.metrics["rms_xy"],
        "lost_at": float(res["t"][-1]) if lost else None,
        "fallbacks": res.metrics["qp_fallbacks"] + res.metrics["qp_soft_steps"],
    }


def run() -> dict:
    params, cfg = load_parameters(), load_controller_config()
    shipped = get_design(params, cfg)[0]
    Ts = cfg.inner.Ts
    rows = []
    for w in LMI_BANDWIDTHS:
        bw = list(cfg.inner.bandwidths)
        bw[1] = bw[2] = w
        inner_cfg = dataclasses.replace(cfg.inner, bandwidths=tuple(bw))
        conf = dataclasses.replace(cfg, inner=inner_cfg)
        row = {"family": "LMI (39)-(42)", "w_rad_s": w}
        try:
            inner = design_inner(inner_cfg)
        except LMIDesignError as exc:
            rows.append({**row, "design": f"infeasible: {exc.value}"})
            continue
        row |= chain_margins(np.asarray(inner.K)[PITCH], Ts, PITCH)
        row |= _fly(dataclasses.replace(shipped, config=conf, inner=inner), conf)
        rows.append(row)
    A, B, _ = pid_chain_error_model(4, 4, Ts)
    for w in POLE_SPEEDS:
        K = np.array(shipped.inner.K)
        for j in (1, 2):
            idx = slice(5 * j, 5 * j + 5)
            K[j, :] = 0.0
            K[j, idx] = -np.ravel(ct.acker(A[idx, idx], B[idx, j : j + 1], [np.exp(-w * Ts)] * 5))
        K.setflags(write=False)
        inner = dataclasses.replace(shipped.inner, K=K)
        row = {"family": "5 poles at w", "w_rad_s": w}
        row |= chain_margins(K[PITCH], Ts, PITCH)
        row |= _fly(dataclasses.replace(shipped, inner=inner), cfg)
        rows.append(row)
    flown = [r for r in rows if r.get("status") == "completed"]
    return {
        "rows": rows,
        "target_delay_margin_ms": 36.0,
        "largest_delay_margin_that_flies_ms": max(r["delay_margin_ms"] for r in flown)
        if flown
        else None,
    }


def _table(res: dict) -> str:
    lines = [
        f"{'family':<14} {'w':>5} {'DM ms':>7} {'w_c':>6} {'1/|S|':>6} {'sum p':>6}  paper scenario"
    ]
    for r in res["rows"]:
        if "design" in r:
            lines.append(f"{r['family']:<14} {r['w_rad_s']:5.1f}  {r['design']}")
            continue
        flight = (
            f"rms_xy {r['rms_xy']:.3f} m, {r['fallbacks']} infeasible QPs"
            if r["lost_at"] is None
            else f"lost at {r['lost_at']:.1f} s"
        )
        lines.append(
            f"{r['family']:<14} {r['w_rad_s']:5.1f} {r['delay_margin_ms']:7.1f} "
            f"{r['crossover_rad_s']:6.1f} {r['inverse_peak_sensitivity']:6.2f} "
            f"{r['pole_speed_sum_rad_s']:6.1f}  {flight}"
        )
    lines.append(
        f"largest phi/theta delay margin that flies: {res['largest_delay_margin_that_flies_ms']} ms"
        f" (target {res['target_delay_margin_ms']} ms)"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    bench_main(run, "inner_bandwidth", __doc__, table=_table)
