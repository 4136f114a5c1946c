"""Is there a tube gain for the identified W (issue 21)? Any tube MPC with a recursive-feasibility
guarantee needs E and V minus the reachable sets of its error loop non-empty, and that
requirement does not depend on the terminal set. The benchmark fits W from the loop's residuals
(the quick set of `tiltrotor identify-w`). Then, for the paper's K(zeta) and for LQR tube gains
over five decades of weights (heavier on the load angles and on the inputs), it gives the
support on gamma of the Np-step reachable set R_Np and on the inputs of K R_{Np-1}, at the mean
vertex. Each is compared with E (0.5 rad) and with the paper's V (13, 15 N). It also gives the
supports of the minimal RPI set R_inf (the limit of R_N, summed until the terms vanish): a tube
with a fixed gain can only be recursively feasible for every w in W if R_inf fits E and K R_inf
fits V, whatever its terminal set. Beyond LQR, a direct search (Nelder-Mead over the 20
entries of K, from the best gains found) minimises the largest ratio of R_inf's supports to E
and of K R_inf's to V: a ratio below 1 is a fixed tube gain that fits.

Usage: python benchmarks/tube_gain.py [--controller TOML] [--json] [--out results/bench_tube_gain.json]
(``--controller``: the loop flown and its outer model, e.g. one with the zero-order hold and the
disturbance estimate.)
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.linalg
from _common import bench_main, controller_argument

from tiltrotor.analysis.identify import fly_residuals, identification_flights, identify_w
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters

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


def mrpi_supports(A, B, K, W, tol=1e-9, max_terms=20000) -> tuple[np.ndarray, np.ndarray]:
    """(h of R_inf on the 4 E directions, h of K R_inf on the inputs): sum_j |M_j| W with
    M_j = (A + B K)^j until a term is below ``tol`` of the sum (inf for an unstable loop)."""
    Af = A + B @ K
    if max(abs(np.linalg.eigvals(Af))) >= 1:
        return np.full(4, np.inf), np.full(2, np.inf)
    hE, hV, M = np.zeros(4), np.zeros(2), np.eye(A.shape[0])
    for _ in range(max_terms):
        tE, tV = np.abs(M[:4]) @ W, np.abs(K @ M) @ W
        hE, hV = hE + tE, hV + tV
        if max(tE.max() / max(hE.max(), 1e-300), tV.max() / max(hV.max(), 1e-300)) < tol:
            break
        M = Af @ M
    return hE, hV


def fit_ratio(A, B, K, W, E, V) -> float:
    """max(h_E(R_inf) / E, h_V(K R_inf) / V): below 1 the minimal RPI set of the error loop
    under K fits E and V (inf for an unstable loop)."""
    iE, iV = mrpi_supports(A, B, K, W, tol=1e-7)
    return float(max((iE / E).max(), (iV / V).max()))


def direct_search(A, B, W, E, V, starts, iterations=4000) -> tuple[float, np.ndarray]:
    """The least :func:`fit_ratio` Nelder-Mead finds from each gain of ``starts``."""
    import scipy.optimize

    best = (np.inf, None)
    for K0 in starts:
        res = scipy.optimize.minimize(
            lambda k, shape=K0.shape: fit_ratio(A, B, k.reshape(shape), W, E, V),
            K0.ravel(),
            method="Nelder-Mead",
            options={"maxiter": iterations, "maxfev": iterations, "xatol": 1e-6, "fatol": 1e-6},
        )
        if res.fun < best[0]:
            best = (float(res.fun), res.x.reshape(K0.shape))
    return best


def run(args) -> dict:
    params, cfg = load_parameters(), load_controller_config(args.controller)
    design = get_design(params, cfg)[0]
    sets = fly_residuals(identification_flights(quick=True), cfg, params, design)
    W = np.asarray(identify_w(sets, 0.999, cfg.outer.W).W)
    o = design.outer
    A, B = o.lpv.A.mean(0), o.lpv.B.mean(0)
    E, Np = np.array(cfg.outer.E), cfg.outer.Np
    rows = []
    K0 = o.K_vertices.mean(0)
    hE, hV, r = supports(A, B, K0, W, Np)
    iE, iV = mrpi_supports(A, B, K0, W)
    rows.append(
        {
            "gain": "K(zeta) (26)",
            "h_gamma": float(hE[2:].max()),
            "h_V": hV.tolist(),
            "rho": r,
            "inf_gamma": float(iE[2:].max()),
            "inf_V": iV.tolist(),
            "fits_inf": bool(np.all(iE < E) and np.all(iV < PAPER_V)),
        }
    )
    Q0, R0 = np.diag(cfg.outer.Q), np.diag(cfg.outer.R)
    gains = [K0]
    for qs, rs, qg in itertools.product(
        [1, 10, 100, 1e3, 1e4], [1e-3, 1e-2, 1e-1, 1], [1, 10, 100]
    ):
        Q = Q0 * qs
        Q[2:4, 2:4] *= qg
        Q[6:8, 6:8] *= qg
        P = scipy.linalg.solve_discrete_are(A, B, Q, R0 * rs)
        K = -np.linalg.solve(R0 * rs + B.T @ P @ B, B.T @ P @ A)
        gains.append(K)
        hE, hV, r = supports(A, B, K, W, Np)
        iE, iV = mrpi_supports(A, B, K, W)
        rows.append(
            {
                "gain": f"LQR Q x {qs:g} (load x {qg:g}), R x {rs:g}",
                "h_gamma": float(hE[2:].max()),
                "h_V": hV.tolist(),
                "rho": r,
                "fits": bool(np.all(hE < E) and np.all(hV < PAPER_V)),
                "inf_gamma": float(iE[2:].max()),
                "inf_V": iV.tolist(),
                "fits_inf": bool(np.all(iE < E) and np.all(iV < PAPER_V)),
            }
        )
    lqr = rows[1:]
    ratios = [fit_ratio(A, B, K, W, E, PAPER_V) for K in gains]
    starts = [gains[i] for i in np.argsort(ratios)[:3]]
    searched, K_best = direct_search(A, B, W, E, PAPER_V, starts)
    iE, iV = mrpi_supports(A, B, K_best, W)
    return {
        "controller": args.controller or "shipped",
        "discretisation": cfg.outer.discretisation,
        "disturbance_gain": cfg.outer.disturbance_gain,
        "W": W.tolist(),
        "E_gamma": float(E[2]),
        "paper_V": PAPER_V.tolist(),
        "rows": rows,
        "least_h_gamma": min(r["h_gamma"] for r in lqr),
        "any_gain_fits": any(r["fits"] for r in lqr),
        "least_inf_gamma": min(r["inf_gamma"] for r in lqr),
        "any_gain_fits_inf": any(r["fits_inf"] for r in lqr),
        "least_lqr_ratio": float(min(ratios[1:])),
        "search_ratio": searched,
        "search_inf_E": iE.tolist(),
        "search_inf_V": iV.tolist(),
        "search_rho": float(max(abs(np.linalg.eigvals(A + B @ K_best)))),
    }


def _table(res: dict) -> str:
    rows = sorted(res["rows"][1:], key=lambda r: r["h_gamma"])[:8]
    lines = [
        f"controller {res['controller']} ({res['discretisation']}, disturbance_gain "
        f"{res['disturbance_gain']:g}); W = {np.round(res['W'], 3).tolist()}"
    ]
    lines.append(
        f"{'tube gain':<36} {'h_gamma(R_Np)':>13} {'h_V(K R)':>16} {'rho':>6} "
        f"{'h_gamma(R_inf)':>14} {'h_V(K R_inf)':>14}"
    )
    for r in [res["rows"][0], *rows]:
        hv = "/".join(f"{v:.1f}" for v in r["h_V"])
        iv = "/".join(f"{v:.1f}" for v in r["inf_V"])
        lines.append(
            f"{r['gain']:<36} {r['h_gamma']:13.3f} {hv:>16} {r['rho']:6.3f} "
            f"{r['inf_gamma']:14.3f} {iv:>14}"
        )
    lines.append(
        f"least h_gamma over {len(res['rows']) - 1} LQR gains: {res['least_h_gamma']:.3f} rad "
        f"(E_gamma {res['E_gamma']} rad); a gain that fits E and V = 13/15 N: "
        f"{res['any_gain_fits']}"
    )
    lines.append(
        f"least h_gamma(R_inf): {res['least_inf_gamma']:.3f} rad; a gain whose R_inf fits E "
        f"and V: {res['any_gain_fits_inf']}"
    )
    lines.append(
        f"max(R_inf / E, K R_inf / V): least LQR {res['least_lqr_ratio']:.3f}; direct search "
        f"over K {res['search_ratio']:.3f} (R_inf {np.round(res['search_inf_E'], 3).tolist()}, "
        f"K R_inf {np.round(res['search_inf_V'], 2).tolist()} N, rho {res['search_rho']:.3f}); "
        "below 1 a fixed tube gain fits"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    bench_main(
        run,
        "tube_gain",
        __doc__,
        table=_table,
        arguments=controller_argument,
    )
