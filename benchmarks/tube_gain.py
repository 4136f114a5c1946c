"""Is there a tube gain for the identified W (issue 21)? Any tube MPC with a recursive-feasibility
guarantee needs E and V minus the reachable sets of its error loop non-empty, and that
requirement does not depend on the terminal set. The benchmark fits W from the loop's residuals
(the quick set of `tiltrotor identify-w`). Then, for the paper's K(zeta) and for LQR tube gains
over five decades of weights (heavier on the load angles and on the inputs), it gives the
support on gamma of the Np-step reachable set R_Np and on the inputs of K R_{Np-1}, at the mean
vertex. Each is compared with E (0.5 rad) and with the paper's V (13, 15 N).

Usage: python benchmarks/tube_gain.py [--json] [--out results/bench_tube_gain.json]
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.linalg
from _common import bench_main

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.sim.identify import fly_residuals, identification_flights, identify_w

PAPER_V = np.array([13.0, 15.0])


def supports(A, B, K, W, Np) -> tuple[np.ndarray, np.ndarray, float]:
    """(h of R_Np on the 4 E directions, h of K R_{Np-1} on the 2 inputs, spectral radius)."""
    Af = A + B @ K
    hE, hV, M = np.zeros(4), np.zeros(2), np.eye(A.shape[0])
    for j in range(Np):
        if j < Np - 1:
            hV += np.abs(K @ M) @ W
        hE += np.abs(M[:4]) @ W
        M = Af @ M
    return hE, hV, float(max(abs(np.linalg.eigvals(Af))))


def run() -> dict:
    params, cfg = load_parameters(), load_controller_config()
    design = get_design(params, cfg)[0]
    sets = fly_residuals(identification_flights(quick=True), cfg, params, design)
    W = np.asarray(identify_w(sets, 0.999, cfg.outer.W).W)
    o = design.outer
    A, B = o.lpv.A.mean(0), o.lpv.B.mean(0)
    E, Np = np.array(cfg.outer.E), cfg.outer.Np
    rows = []
    hE, hV, r = supports(A, B, o.K_vertices.mean(0), W, Np)
    rows.append(
        {"gain": "K(zeta) (26)", "h_gamma": float(hE[2:].max()), "h_V": hV.tolist(), "rho": r}
    )
    Q0, R0 = np.diag(cfg.outer.Q), np.diag(cfg.outer.R)
    for qs, rs, qg in itertools.product(
        [1, 10, 100, 1e3, 1e4], [1e-3, 1e-2, 1e-1, 1], [1, 10, 100]
    ):
        Q = Q0 * qs
        Q[2:4, 2:4] *= qg
        Q[6:8, 6:8] *= qg
        P = scipy.linalg.solve_discrete_are(A, B, Q, R0 * rs)
        K = -np.linalg.solve(R0 * rs + B.T @ P @ B, B.T @ P @ A)
        hE, hV, r = supports(A, B, K, W, Np)
        rows.append(
            {
                "gain": f"LQR Q x {qs:g} (load x {qg:g}), R x {rs:g}",
                "h_gamma": float(hE[2:].max()),
                "h_V": hV.tolist(),
                "rho": r,
                "fits": bool(np.all(hE < E) and np.all(hV < PAPER_V)),
            }
        )
    lqr = rows[1:]
    return {
        "W": W.tolist(),
        "E_gamma": float(E[2]),
        "paper_V": PAPER_V.tolist(),
        "rows": rows,
        "least_h_gamma": min(r["h_gamma"] for r in lqr),
        "any_gain_fits": any(r["fits"] for r in lqr),
    }


def _table(res: dict) -> str:
    rows = sorted(res["rows"][1:], key=lambda r: r["h_gamma"])[:8]
    lines = [f"W = {np.round(res['W'], 3).tolist()}"]
    lines.append(f"{'tube gain':<36} {'h_gamma(R_Np)':>13} {'h_V(K R)':>16} {'rho':>6}")
    for r in [res["rows"][0], *rows]:
        hv = "/".join(f"{v:.1f}" for v in r["h_V"])
        lines.append(f"{r['gain']:<36} {r['h_gamma']:13.3f} {hv:>16} {r['rho']:6.3f}")
    lines.append(
        f"least h_gamma over {len(res['rows']) - 1} LQR gains: {res['least_h_gamma']:.3f} rad "
        f"(E_gamma {res['E_gamma']} rad); a gain that fits E and V = 13/15 N: "
        f"{res['any_gain_fits']}"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    bench_main(run, "tube_gain", __doc__, table=_table)
