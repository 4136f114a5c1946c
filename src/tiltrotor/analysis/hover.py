"""Hover test harness: the inner loop alone on the full plant (outer loop absent, x/y free)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.inner import InnerDesign, InnerStats, inner_controller
from ..model.layout import INNER_OUTPUTS, NU, NX
from ..scenario.references import StepReference

__all__ = ["HoverResult", "hover_run"]


@dataclass(frozen=True)
class HoverResult:
    t: np.ndarray  # (n,) [s]
    x: np.ndarray  # (n, 20) plant state
    u: np.ndarray  # (n, 4) applied input
    y: np.ndarray  # (n, 4) outputs z, phi, theta, psi
    r: np.ndarray  # (n, 4) references
    stats: InnerStats

    def save(self, path) -> Path:
        """NetCDF4 with named coordinates and units (the format of closed-loop results)."""
        from ..sim.results import run_dataset

        ds = run_dataset(self.t, self.x, self.u, "hover", {"description": "inner loop alone"})
        ds["y"] = (("time", "output"), self.y, {"long_name": "outputs"})
        ds["r"] = (("time", "output"), self.r, {"long_name": "references"})
        ds = ds.assign_coords(
            output=["z", "phi", "theta", "psi"], output_units=("output", ["m", "rad", "rad", "rad"])
        )
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        ds.to_netcdf(path, engine="netcdf4", format="NETCDF4")
        return path


def hover_run(plant, trim, design: InnerDesign, steps, duration=5.0, d=None, dt=1e-3):
    """Track smooth steps ``[(channel, t0, duration, amplitude)]`` around the trim from rest."""
    ctl = inner_controller(plant.params, design)
    ctl.reset(trim.u)
    sim = plant.simulator(dt=dt)
    ref = StepReference(trim.q[INNER_OUTPUTS], steps)
    T = design.config.Ts
    n = int(round(duration / T))
    d = np.zeros(3) if d is None else np.asarray(d, dtype=float)
    X = np.empty((n + 1, NX))
    U = np.empty((n, NU))
    Rr = np.empty((n + 1, INNER_OUTPUTS.stop - INNER_OUTPUTS.start))
    X[0] = trim.x
    for k in range(n):
        r = ref(k * T)
        Rr[k] = r[:, 0]
        U[k] = ctl.step(X[k], r)
        X[k + 1] = sim.step(X[k], U[k], d, T)
    Rr[n] = ref(n * T)[:, 0]
    t = np.arange(n + 1) * T
    return HoverResult(
        t=t, x=X, u=np.vstack([U, U[-1:]]), y=X[:, INNER_OUTPUTS], r=Rr, stats=ctl.stats
    )
