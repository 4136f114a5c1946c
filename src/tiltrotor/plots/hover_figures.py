"""Figure of a hover run read from its results file (never re-simulates)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["plot_hover"]


def plot_hover(results_file: str | Path, out_dir: str | Path) -> list[Path]:
    """Outputs z, phi, theta, psi against references and the inputs, as PNG and PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import xarray as xr

    with xr.open_dataset(results_file, engine="netcdf4") as ds:
        t, y, r, u = (ds[k].values for k in ("time", "y", "r", "u"))
    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    labels = [("z", "m"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad")]
    for i, (name, unit) in enumerate(labels):
        ax = axes.flat[i]
        ax.plot(t, y[:, i], label=name)
        ax.plot(t, r[:, i], "--", label=f"{name} reference")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(loc="best", fontsize=8)
    axes.flat[4].plot(t, u[:, 0], label="f_R")
    axes.flat[4].plot(t, u[:, 1], label="f_L")
    axes.flat[4].set_ylabel("thrust [N]")
    axes.flat[4].legend(fontsize=8)
    axes.flat[5].plot(t, u[:, 2], label="tau_alpha_R")
    axes.flat[5].plot(t, u[:, 3], label="tau_alpha_L")
    axes.flat[5].set_ylabel("servo torque [N m]")
    axes.flat[5].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Inner loop alone on the full plant: smooth steps (x, y free)")
    fig.tight_layout()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "hover_steps.png", out / "hover_steps.pdf"]
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths
