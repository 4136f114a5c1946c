"""The figure of ``tiltrotor describe --plot``: a scenario's reference path in 3-D (waypoints
marked) and its speed and yaw-rate profiles. Drawn from the reference alone (never flies)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_trajectory"]


def plot_trajectory(scenario, path: str | Path, dt: float = 0.02) -> Path:
    """Draw the reference of ``scenario`` to ``path`` (PNG, PDF or SVG by its suffix).

    Parameters
    ----------
    scenario : Scenario
    path : str or Path
        The file written.
    dt : float
        Sampling step [s].

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..scenario.reference_checks import sample_reference

    ref = scenario.reference()
    t_end = max(float(ref.duration), scenario.simulation.duration)
    t = np.arange(0.0, t_end + dt / 2, dt)
    R = sample_reference(ref, t)
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(R[:, 0, 0], R[:, 1, 0], R[:, 2, 0], lw=1.5, label="reference")
    pts = getattr(ref, "points", None)
    if pts is not None:
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "o--", color="0.5", lw=0.8, label="waypoints")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{scenario.trajectory.type}: {ref.duration:.1f} s")
    ax2 = fig.add_subplot(2, 2, 2)
    ax2.plot(t, np.linalg.norm(R[:, 0:3, 1], axis=1), label="speed [m/s]")
    ax2.plot(t, np.abs(R[:, 0:3, 2]).max(axis=1), label="largest |acceleration| [m/s^2]")
    for tk in getattr(ref, "waypoint_times", []):
        ax2.axvline(tk, color="0.8", lw=0.7)
    ax2.legend(fontsize=8)
    ax2.set_ylabel("speed, acceleration")
    ax3 = fig.add_subplot(2, 2, 4, sharex=ax2)
    ax3.plot(t, R[:, 3, 0], label="yaw [rad]")
    ax3.plot(t, R[:, 3, 1], label="yaw rate [rad/s]")
    ax3.set_xlabel("t [s]")
    ax3.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
