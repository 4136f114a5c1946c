"""The region-of-attraction figure of the envelope, drawn from its JSON results (never simulates)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_roa"]


def plot_roa(envelope: dict | str | Path, out_dir: str | Path) -> list[Path]:
    """ROA in the (Delta x, Delta gamma_2) plane: recovered and failed grid points over the slice
    of the MPC's feasible set X_N and the box E. Writes ``roa.png`` and ``roa.pdf``."""
    if not isinstance(envelope, dict):
        envelope = json.loads(Path(envelope).read_text())
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    poly = np.array(envelope["feasible_slice_dx_dgamma_2"])
    closed = np.vstack([poly, poly[:1]])
    ax.fill(
        closed[:, 0], closed[:, 1], color="tab:blue", alpha=0.15, label="X_N slice (MPC feasible)"
    )
    ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=1)
    ex, eg = envelope["E"][0], envelope["E"][3]
    ax.plot([-ex, ex, ex, -ex, -ex], [-eg, -eg, eg, eg, -eg], "k--", lw=1, label="E")
    pts = envelope["roa"]["points"]
    ok = np.array([[p["dx"], p["dgamma_2"]] for p in pts if p["recovered"]]).reshape(-1, 2)
    bad = np.array([[p["dx"], p["dgamma_2"]] for p in pts if not p["recovered"]]).reshape(-1, 2)
    ax.plot(ok[:, 0], ok[:, 1], "o", color="tab:green", label="recovered")
    ax.plot(bad[:, 0], bad[:, 1], "x", color="tab:red", ms=8, label="not recovered")
    ax.set_xlabel("initial Delta x [m]")
    ax.set_ylabel("initial Delta gamma_2 [rad]")
    ax.set_title("Region of attraction from hover (20 s recoveries)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    ax.grid(alpha=0.3)
    paths = [out_dir / "roa.png", out_dir / "roa.pdf"]
    for p in paths:
        fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return paths
