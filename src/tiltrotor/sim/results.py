"""Results of a closed-loop run: named time series with units, metadata, metrics, HDF5 files.

A results file holds every logged array plus, as JSON attributes, the scenario, the controller
configuration, the nominal and the plant parameters, the seed, package versions and the git
revision, so that figures and metrics can be regenerated from the file alone.
"""

from __future__ import annotations

import json
import platform
import subprocess
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

__all__ = ["Results", "UNITS", "high_frequency_rms", "HF_CUTOFF"]

#: Names and units of the logged series (first axis is time).
UNITS = {
    "t": "s",
    "x": "[m, m, m, rad x7, m/s x3, rad/s x7] (q, dq)",
    "u": "[N, N, N m, N m]",
    "d": "N",
    "ref": "[m, m, m, rad, rad, rad] (x, y, z, phi, theta, psi references)",
    "saturated": "bool",
    "t_inner": "s",
    "t_plant": "s",
    "t_outer_log": "s",
    "outer_error": "heading frame [m, m, rad, rad, m/s, m/s, rad/s, rad/s, m s, m s]",
    "outer_x_nom": "nominal prediction, as outer_error",
    "outer_tight_E": "tightened half-widths of E per prediction step [m, m, rad, rad]",
    "outer_tight_V": "tightened half-widths of V per prediction step [N]",
    "outer_upsilon": "N (inertial)",
    "outer_delta_upsilon": "N (heading frame)",
    "outer_cmd": "rad (phi_d, theta_d)",
    "outer_status": "DAQP exit flag (1 = optimal)",
    "outer_fallback": "0 none, 1 shifted plan, 2 K e only",
    "outer_active": "number of QP constraints active at the optimum",
    "t_outer": "s",
}


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("tiltrotor", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "daqp", "h5py"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _git_revision() -> str:
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
        return r.stdout.strip() if r.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


#: Frequency above which servo-torque and tilt-angle content counts as chatter [Hz].
HF_CUTOFF = 5.0


def high_frequency_rms(signals: np.ndarray, dt: float, cutoff: float = HF_CUTOFF) -> float:
    """RMS of the content above ``cutoff`` [Hz] of each column (mean removed, FFT), worst column.

    Parameters
    ----------
    signals : ndarray, shape (n, c)
        Uniformly sampled signals.
    dt : float
        Sampling interval [s].
    """
    if signals.shape[0] < 4 or dt <= 0:
        return float("nan")
    s = signals - signals.mean(axis=0)
    F = np.fft.rfft(s, axis=0)
    F[np.fft.rfftfreq(s.shape[0], dt) < cutoff] = 0.0
    hf = np.fft.irfft(F, s.shape[0], axis=0)
    return float(np.sqrt(np.mean(hf**2, axis=0)).max())


@dataclass
class Results:
    """Arrays by name (see :data:`UNITS`) and metadata (JSON-serialisable)."""

    arrays: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_run(
        cls,
        log,
        scenario,
        config,
        params,
        plant_params,
        design,
        timing,
        counters,
        status="completed",
        message="",
    ):
        meta = {
            "status": status,
            "status_message": message,
            "scenario": scenario.to_dict(),
            "controller_config": config.to_dict(),
            "nominal_parameters": params.to_dict(),
            "plant_parameters": plant_params.to_dict(),
            "seed": scenario.simulation.seed,
            "versions": _versions(),
            "git_revision": _git_revision(),
            "design_key": design.key,
            "design_summary": design.summary(),
            "trim": design.trim.as_dict(),
            "gamma_eq": design.outer.lpv.gamma_eq.tolist(),
            "E": list(config.outer.E),
            "V": list(config.outer.V),
            "thrust_limits": [plant_params.thrust_min, plant_params.thrust_max],
            "tilt_torque_max": plant_params.tilt_torque_max,
            "timing": timing,
            "counters": counters,
        }
        res = cls(arrays=dict(log), meta=meta)
        res.meta["metrics"] = res.metrics()
        return res

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def metrics(self) -> dict:
        """Tracking, constraint and timing metrics of the run."""
        a, m = self.arrays, self.meta
        t, x, ref, u = a["t"], a["x"], a["ref"], a["u"]
        ex = x[:, 0] - ref[:, 0]
        ey = x[:, 1] - ref[:, 1]
        ez = x[:, 2] - ref[:, 2]
        epsi = x[:, 5] - ref[:, 5]
        g_eq = np.array(m["gamma_eq"])
        gdev = np.abs(x[:, 8:10] - g_eq)  # gamma as defined: relative to the (pitching) body
        # The rope's swing itself: the load angles re-expressed at the trim attitude.
        from ..control.outer_model import equivalent_load_angles

        q_trim = np.zeros(10)
        q_trim[3], q_trim[4] = m["trim"]["phi"], m["trim"]["theta"]
        rope = m["plant_parameters"]["geometry"]["rope_length"]
        swing = np.array([equivalent_load_angles(xk[:10], xk[10:], q_trim, rope)[0] for xk in x])
        swing_dev = np.abs(swing - g_eq)
        E = np.array(m["E"])
        V = np.array(m["V"])
        # a plug-in controller may log no outer-loop data
        err = a.get("outer_error", np.zeros((0, 10)))
        dups = a.get("outer_delta_upsilon", np.zeros((0, 2)))
        status = a.get("outer_status", np.zeros(0, dtype=np.int32))
        fallback = a.get("outer_fallback", np.zeros(0, dtype=np.int32))
        lo, hi = m["thrust_limits"]
        tau_max = m["tilt_torque_max"]
        dt = float(t[1] - t[0]) if t.size > 1 else 0.0
        at_limit = (
            (u[:-1, :2] <= lo + 1e-9).any(axis=1)
            | (u[:-1, :2] >= hi - 1e-9).any(axis=1)
            | (np.abs(u[:-1, 2:]) >= tau_max - 1e-12).any(axis=1)
            | a["saturated"][:-1]
        )
        finite = bool(np.isfinite(x).all() and np.isfinite(u).all())
        timing = m.get("timing", {})
        t_out = a["t_outer"] if a["t_outer"].size else np.full(1, np.nan)
        t_in = a["t_inner"] if a["t_inner"].size else np.full(1, np.nan)
        return {
            "status": m.get("status", "completed"),
            "rms_x": float(np.sqrt(np.mean(ex**2))),
            "rms_y": float(np.sqrt(np.mean(ey**2))),
            "rms_xy": float(np.sqrt(np.mean(ex**2 + ey**2))),
            "max_xy": float(np.max(np.hypot(ex, ey))),
            "rms_z": float(np.sqrt(np.mean(ez**2))),
            "max_z": float(np.max(np.abs(ez))),
            "rms_psi": float(np.sqrt(np.mean(epsi**2))),
            "max_psi": float(np.max(np.abs(epsi))),
            "max_gamma_dev": float(gdev.max()),
            "max_load_swing": float(swing_dev.max()),
            "max_thrust": float(u[:, :2].max()),
            "min_thrust": float(u[:, :2].min()),
            "max_abs_tilt_torque": float(np.abs(u[:, 2:]).max()),
            "saturation_seconds": float(at_limit.sum() * dt),
            "qp_optimal": int((status == 1).sum()),
            "qp_steps": int(status.size),
            "qp_fallbacks": int((fallback != 0).sum()),
            "qp_active_fraction": float(np.mean(a["outer_active"] > 0))
            if "outer_active" in a and a["outer_active"].size
            else 0.0,
            "E_violations": int((np.abs(err[:, :4]) > E[None, :] + 1e-12).any(axis=1).sum()),
            "V_violations": int((np.abs(dups) > V[None, :] + 1e-12).any(axis=1).sum()),
            "no_nan": finite,
            "outer_step_us_median": float(np.median(t_out) * 1e6),
            "outer_step_us_max": float(np.max(t_out) * 1e6),
            "inner_step_us_median": float(np.median(t_in) * 1e6),
            "inner_step_us_max": float(np.max(t_in) * 1e6),
            "real_time_factor": float(timing.get("real_time_factor", float("nan"))),
            # servo chatter: content above HF_CUTOFF of the inner-rate samples, worst servo
            "tilt_torque_hf_rms": high_frequency_rms(u[:-1, 2:4], dt),
            "tilt_angle_hf_rms": high_frequency_rms(x[:, 6:8], dt),
        }

    def save(self, path: str | Path) -> Path:
        """Write an HDF5 file (arrays as datasets with a ``units`` attribute, metadata as JSON)."""
        import h5py

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        with h5py.File(tmp, "w") as f:
            for name, arr in self.arrays.items():
                ds = f.create_dataset(name, data=arr, compression="gzip", compression_opts=4)
                ds.attrs["units"] = UNITS.get(name, "")
            f.attrs["meta"] = json.dumps(self.meta)
            f.attrs["format"] = "tiltrotor-results-1"
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Results:
        """Read a file written by :meth:`save`; a ValueError names the file otherwise."""
        import h5py

        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("format") != "tiltrotor-results-1":
                    raise ValueError(f"{path}: not a tiltrotor results file")
                arrays = {name: f[name][()] for name in f.keys()}
                meta = json.loads(f.attrs["meta"])
        except FileNotFoundError:
            raise ValueError(f"{path}: no such results file") from None
        except (OSError, KeyError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a readable tiltrotor results file ({exc})") from None
        return cls(arrays=arrays, meta=meta)
