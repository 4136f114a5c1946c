"""How well the EKF estimates, in flight (issue 32's acceptance, measured on seeded runs).

The paper scenario flown on a sensor profile, per seed: the tracking metrics (rms_xy, rms_psi,
soft steps), the estimation error's rms (position, yaw, load angles) and the normalised
estimation error squared NEES_k = e_k^T P_k^-1 e_k over the plant state (20) and over the whole
augmented state (29: the true IMU biases and force on the vehicle too), with the fraction of
samples inside the 95 % two-sided chi-square bounds of one run. ``--outage T`` silences the
position fix (and the attitude) for one second from T; ``--glitch P`` makes position-fix
glitches of 5 m/s with probability P per sample.

``--speed R`` measures instead the compiled loop's speed with the EKF in it (the paper scenario
on the profile) against the compiled loop without an estimator (the paper scenario), R flights
of each, alternated in one process: the real-time factors (median, min, max) and their ratio.

Usage: python benchmarks/estimation.py [--profile mocap-lab] [--seeds 0 1 2] [--duration 50]
       [--outage T] [--glitch P] [--load-encoder] [--speed R] [--json] [--out F]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
import scipy.stats
from _common import bench_main

from tiltrotor._config import from_table, to_table
from tiltrotor.model.estimation import NE
from tiltrotor.model.layout import LOAD, NX, PLANAR, POSITION, PSI
from tiltrotor.model.params import load_parameters
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.scenario.sensors import sensor_profiles
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop
from tiltrotor.sim.estimator import ExtendedKalmanFilter


class Recorded(ExtendedKalmanFilter):
    """The EKF, keeping every step's full covariance (for the NEES)."""

    def reset(self, trim):
        super().reset(trim)
        self.covariances, self.states = [], []

    def step(self, t, y, u):
        out = super().step(t, y, u)
        x, P = self.posterior()
        self.states.append(x)
        self.covariances.append(P)
        return out


def scenario(args, seed: int) -> Scenario:
    d = load_scenario().to_dict()
    d["simulation"].update(duration=args.duration, seed=seed)
    d["estimator"] = {"type": "ekf", "sensors": args.profile}
    rows = []
    for row in sensor_profiles()[args.profile]:
        table = to_table(row)
        if table["type"] in ("position", "attitude") and args.outage is not None:
            table["outages"] = [[args.outage, args.outage + 1.0]]
        if table["type"] == "position" and args.glitch is not None:
            table.update(glitch_probability=args.glitch, glitch_velocity=5.0)
        rows.append(table)
    if args.load_encoder:  # AMS AS5048A, 14 bit: 2 pi / 16384 rad
        rows.append({"type": "load", "rate_hz": 500.0, "resolution": 3.835e-4})
    d["sensor"] = rows
    return from_table(Scenario, d)


def nees_fraction(values: np.ndarray, dof: int) -> float:
    lo, hi = scipy.stats.chi2.ppf([0.025, 0.975], dof)
    return float(np.mean((values >= lo) & (values <= hi)))


def fly(args, seed: int) -> dict:
    sc = scenario(args, seed)
    ekf = Recorded(sc.estimator, sc.sensors(), load_parameters(), 0.012)
    out = {"profile": args.profile, "seed": seed, "outage": args.outage, "glitch": args.glitch}
    try:
        res = run_closed_loop(sc, estimator=ekf)
        out["status"] = "completed"
    except IncompleteRun as exc:
        res = exc.results
        out["status"] = str(exc)
    x, xe = res["x"][:-1], res["x_estimate"][:-1]
    n = len(ekf.states)
    n = min(n, x.shape[0])
    err = xe[:n] - x[:n]
    m = res.metrics
    out |= {k: m.get(k) for k in ("rms_xy", "rms_psi", "qp_soft_steps")}
    out["estimate_rms_xy"] = float(np.sqrt((err[:, PLANAR] ** 2).sum(axis=1).mean()))
    out["estimate_rms_z"] = float(np.sqrt((err[:, POSITION][:, 2] ** 2).mean()))
    out["estimate_rms_psi"] = float(np.sqrt((err[:, PSI] ** 2).mean()))
    out["estimate_rms_load"] = np.sqrt((err[:, LOAD] ** 2).mean(axis=0)).round(5).tolist()
    suite = res.meta.get("counters", {})
    out["counters"] = {k: v for k, v in suite.items() if k.startswith(("estimator", "imu", "pos"))}
    # the truth of the augmented state: the plant state, the IMU's biases, the force
    bias = ekf_bias(sc, n)
    truth = np.hstack([x[:n], bias, res["d"][:n]])
    full = np.array(ekf.states[:n]) - truth
    P = np.array(ekf.covariances[:n])
    nees_x = np.einsum("ki,ki->k", err, np.linalg.solve(P[:, :NX, :NX], err[..., None])[..., 0])
    nees = np.einsum("ki,ki->k", full, np.linalg.solve(P, full[..., None])[..., 0])
    skip = int(2.0 / 0.012)  # the first 2 s: the start's transient (yaw and position found)
    out["nees_state_in_95"] = nees_fraction(nees_x[skip:], NX)
    out["nees_full_in_95"] = nees_fraction(nees[skip:], NE)
    out["nees_state_mean"] = float(nees_x[skip:].mean())
    return out


def ekf_bias(sc: Scenario, n: int) -> np.ndarray:
    """The IMU's true biases (n, 6), drawn as the run's SensorSuite draws them."""
    from tiltrotor.sim.instruments import SensorSuite

    streams = np.random.SeedSequence(sc.simulation.seed).spawn(len(sc.disturbance) + 2)
    suite = SensorSuite(sc.sensors(), n, 0.012, streams[-1], np.zeros(1))
    return suite.imu_bias()[:n]


def speed(args) -> dict:
    """Real-time factors of the compiled loop with and without the EKF, alternated."""
    plain = load_scenario().shortened(args.duration)
    ekf = scenario(args, args.seeds[0])
    for sc in (plain, ekf):  # build and load the libraries before timing
        run_closed_loop(sc.shortened(0.24), loop="compiled")
    rtf: dict[str, list[float]] = {"without": [], "with_ekf": []}
    for _ in range(args.speed):
        for key, sc in (("without", plain), ("with_ekf", ekf)):
            res = run_closed_loop(sc, loop="compiled")
            rtf[key].append(res.meta["timing"]["real_time_factor"])
    out: dict = {"profile": args.profile, "duration_s": args.duration, "flights": args.speed}
    for key, v in rtf.items():
        out[f"rtf_{key}"] = {"median": float(np.median(v)), "min": min(v), "max": max(v)}
    ratios = np.array(rtf["without"]) / np.array(rtf["with_ekf"])
    out["slowdown"] = {"median": float(np.median(ratios)), "min": float(ratios.min())}
    out["slowdown"]["max"] = float(ratios.max())
    return out


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--profile", default="mocap-lab", choices=sorted(sensor_profiles()))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--duration", type=float, default=50.0)
    ap.add_argument("--outage", type=float, default=None)
    ap.add_argument("--glitch", type=float, default=None)
    ap.add_argument("--load-encoder", action="store_true")
    ap.add_argument("--speed", type=int, default=0, help="time R flights of each loop")


def run(args) -> dict:
    """:func:`speed` with ``--speed R``, else :func:`fly` of each seed; flat, one value per
    quantity (``seed<k>_<quantity>``), with the machine."""
    out: dict = {"machine": platform.machine(), "python": platform.python_version()}
    if args.speed:
        for key, value in speed(args).items():
            if isinstance(value, dict):
                out.update({f"{key}_{k}": v for k, v in value.items()})
            else:
                out[key] = value
        return out
    for seed in args.seeds:
        out.update({f"seed{seed}_{k}": v for k, v in fly(args, seed).items()})
    return out


def main() -> None:
    bench_main(run, "estimation", __doc__.splitlines()[0], arguments=_arguments)


if __name__ == "__main__":
    main()
