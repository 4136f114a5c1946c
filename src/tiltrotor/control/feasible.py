"""The feasible set X_N of the tube MPC (measured errors from which its QP has a solution):
extents along the error axes and planar slices, by HiGHS linear programs on the exact
H-representation from :meth:`~tiltrotor.control.mpc.TubeMPC.feasible_set`."""

from __future__ import annotations

import numpy as np

from .mpc import TubeMPC
from .polytope import LP_OPTIMAL, SetComputationError, lp_max

__all__ = ["feasible_extent", "feasible_slice"]


def _support_in_plane(G, h, n_g, axes, direction) -> tuple[float, np.ndarray]:
    """max direction . (x0[axes]) over X_N with the other error coordinates at 0."""
    k = len(axes)
    # variables [g, t] with x0 = sum_i t_i e_axes[i]
    Gx = G[:, n_g:]
    A = np.hstack([G[:, :n_g], Gx[:, list(axes)]])
    c = np.concatenate([np.zeros(n_g), np.asarray(direction, dtype=float)])
    status, val, z = lp_max(c, A, h)
    if status != LP_OPTIMAL:
        raise SetComputationError(f"feasible set LP along {direction}: status {status}")
    return val, z[n_g : n_g + k]


def feasible_extent(mpc: TubeMPC, iota, axes=(0, 1, 2, 3)) -> np.ndarray:
    """Half-widths of X_N along each error axis (the others at 0): min(max, -min) [m or rad]."""
    G, h = mpc.feasible_set(iota)
    n_g = mpc.m * mpc.Nc
    out = []
    for j in axes:
        hi, _ = _support_in_plane(G, h, n_g, (j,), (1.0,))
        lo, _ = _support_in_plane(G, h, n_g, (j,), (-1.0,))
        out.append(min(hi, lo))
    return np.array(out)


def feasible_slice(mpc: TubeMPC, iota, axes=(0, 3), n_directions: int = 72) -> np.ndarray:
    """Vertices (k, 2), counter-clockwise, of the slice of X_N in the plane of two error axes
    (the other coordinates at 0), from the LP maximisers along ``n_directions`` directions."""
    G, h = mpc.feasible_set(iota)
    n_g = mpc.m * mpc.Nc
    pts = []
    for a in np.linspace(0, 2 * np.pi, n_directions, endpoint=False):
        _, p = _support_in_plane(G, h, n_g, axes, (np.cos(a), np.sin(a)))
        pts.append(p)
    pts = np.array(pts)
    c = pts.mean(axis=0)
    order = np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))
    return pts[order]
