"""Figures of a closed-loop run, read from a :class:`~tiltrotor.sim.results.Results` (file or
object). Plotting never simulates.

Fig. 2: 3-D flight with the load; Fig. 3: disturbance forces; Fig. 4: x, y, z, psi against the
references; Fig. 5: phi, theta, alpha_R, alpha_L, gamma_1, gamma_2; Fig. 6: inputs with limits;
tube: the actual outer error, the nominal prediction and the tightened bounds of E;
estimation (a run flown through an estimator): the estimation error with its 3-sigma band.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sim.results import Results, drawable
from .estimate_error import SIGMAS, estimation_error, has_estimate

__all__ = ["plot_all", "FIGURES", "ESTIMATION_FIGURE", "figure_paths"]

FIGURES = (
    "fig2_flight3d",
    "fig3_disturbances",
    "fig4_regulated",
    "fig5_other_dof",
    "fig6_inputs",
    "tube",
)

#: Written too when the run flew through an estimator.
ESTIMATION_FIGURE = "estimation"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_paths(out_dir: str | Path, formats=("png", "pdf"), estimate: bool = False) -> list[Path]:
    """The files :func:`plot_all` writes into ``out_dir`` (``estimate``: for a run flown
    through an estimator, which adds :data:`ESTIMATION_FIGURE`)."""
    names = (*FIGURES, ESTIMATION_FIGURE) if estimate else FIGURES
    return [Path(out_dir) / f"{name}.{ext}" for name in names for ext in formats]


def plot_all(
    results: Results | str | Path, out_dir: str | Path, formats=("png", "pdf")
) -> list[Path]:
    """Write every figure to ``out_dir``; returns the paths."""
    res = drawable(results)
    plt = _plt()
    a, m = res.arrays, res.meta
    t, x, u, d, ref = a["t"], a["x"], a["u"], a["d"], a["ref"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig, name):
        fig.tight_layout()
        for ext in formats:
            p = out / f"{name}.{ext}"
            fig.savefig(p, dpi=120)
            paths.append(p)
        plt.close(fig)

    from ..model.params import PlantParameters
    from ..model.plant import Plant

    load = Plant(PlantParameters.from_dict(m["plant_parameters"])).geometry(x)["load"]
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(111, projection="3d")
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1, label="reference")
    ax.plot(x[:, 0], x[:, 1], x[:, 2], lw=1.5, label="vehicle")
    ax.plot(load[:, 0], load[:, 1], load[:, 2], lw=1, label="load")
    for k in np.linspace(0, len(t) - 1, 12).astype(int):
        ax.plot([x[k, 0], load[k, 0]], [x[k, 1], load[k, 1]], [x[k, 2], load[k, 2]], "0.6", lw=0.8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend()
    ax.set_title("Fig. 2: trajectory tracking with the suspended load")
    save(fig, "fig2_flight3d")

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, name in enumerate(("d_x", "d_y", "d_z")):
        ax.plot(t, d[:, i], label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("force [N]")
    ax.legend()
    ax.set_title("Fig. 3: disturbance forces (inertial frame)")
    save(fig, "fig3_disturbances")

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, i, j, name, unit in zip(
        axes,
        (0, 1, 2, 5),
        (0, 1, 2, 5),
        ("x", "y", "z", "psi"),
        ("m", "m", "m", "rad"),
        strict=True,
    ):
        ax.plot(t, x[:, i], label=name)
        ax.plot(t, ref[:, j], "--", label=f"{name} reference")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title("Fig. 4: regulated variables")
    save(fig, "fig4_regulated")

    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    names = (
        ("phi", 3),
        ("theta", 4),
        ("alpha_R", 6),
        ("alpha_L", 7),
        ("gamma_1", 8),
        ("gamma_2", 9),
    )
    for ax, (name, i) in zip(axes.flat, names, strict=True):
        ax.plot(t, x[:, i])
        if name in ("phi", "theta"):
            ax.plot(t, ref[:, i], "--", lw=0.8, label="reference (filtered command)")
            ax.legend(fontsize=7)
        ax.set_ylabel(f"{name} [rad]")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Fig. 5: remaining degrees of freedom")
    save(fig, "fig5_other_dof")

    lo, hi = m["thrust_limits"]
    tau = m["tilt_torque_max"]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for ax, i, name, unit, lim in zip(
        axes.flat,
        range(4),
        ("f_R", "f_L", "tau_alpha_R", "tau_alpha_L"),
        ("N", "N", "N m", "N m"),
        ((lo, hi), (lo, hi), (-tau, tau), (-tau, tau)),
        strict=True,
    ):
        ax.plot(t, u[:, i])
        for v in lim:
            ax.axhline(v, color="r", ls=":", lw=1)
        ax.set_ylabel(f"{name} [{unit}]")
        if unit == "N m":
            span = max(np.abs(u[:, i]).max() * 1.5, 1e-6)
            ax.set_ylim(-span, span)
            ax.text(
                0.01, 0.9, f"limits +-{tau:g} N m (off scale)", transform=ax.transAxes, fontsize=7
            )
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Fig. 6: inputs and actuator limits (red)")
    save(fig, "fig6_inputs")

    to = a["t_outer_log"]
    err = a["outer_error"]
    xn = a["outer_x_nom"]
    tE = a["outer_tight_E"]
    Ts_o = float(to[1] - to[0]) if to.size > 1 else 0.12
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    labels = ("x error [m]", "y error [m]", "gamma_1 error [rad]", "gamma_2 error [rad]")
    E = m["E"]
    for c, ax in enumerate(axes):
        ax.plot(to, err[:, c], lw=1.2, label="actual error (heading frame)")
        ax.plot(to + Ts_o, xn[:, 1, c], ".", ms=2, label="nominal prediction, 1 step ahead")
        ax.fill_between(to, -tE[:, 1, c], tE[:, 1, c], color="0.85", label="E minus R_1")
        ax.plot(to, tE[:, -1, c], "k:", lw=0.8, label="E minus R_Np")
        ax.plot(to, -tE[:, -1, c], "k:", lw=0.8)
        ax.axhline(E[c], color="r", lw=0.8)
        ax.axhline(-E[c], color="r", lw=0.8)
        ax.set_ylabel(labels[c])
        ax.set_ylim(-1.05 * E[c], 1.05 * E[c])
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Tube: actual error, nominal prediction and tightened bounds (E in red)")
    save(fig, "tube")
    if has_estimate(res):
        save(_estimation_figure(plt, res), ESTIMATION_FIGURE)
    return paths


def _estimation_figure(plt, res: Results):
    """The estimation error of the position, the yaw and the load's angles, each with the
    estimator's own 3-sigma band and the fraction of samples inside it."""
    e = estimation_error(res)
    inside = e.inside_fraction()
    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    for c, ax in enumerate(axes.T.flat):
        ax.fill_between(e.t, -e.band[:, c], e.band[:, c], color="0.85", label=f"+-{SIGMAS:g} sigma")
        ax.plot(e.t, e.error[:, c], lw=0.8, label="estimate - truth")
        ax.set_ylabel(f"{e.names[c]} error [{e.units[c]}]")
        ax.text(0.01, 0.9, f"{100 * inside[c]:.1f} % inside", transform=ax.transAxes, fontsize=7)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Estimation error and the estimator's {SIGMAS:g}-sigma band")
    return fig
