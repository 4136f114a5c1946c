"""Criteria and metrics: every bound a flight is judged by (read from the one thresholds file,
``params/thresholds.toml``: :mod:`tiltrotor.sim.thresholds`) and every metric computed from a
flight's logged arrays.

The tables of the shipped thresholds (each value with its unit):

- :data:`ACCEPTANCE`: the acceptance bounds of a run (``tiltrotor report``);
- :data:`TRACKING_BOUNDS` and :data:`PERTURBED_RELAX`: the paper scenario's tracking bounds and
  their relaxation for a perturbed plant (``tiltrotor robustness``, the closed-loop tests);
- :data:`CRITERIA`: the recovery criteria of the envelope (``tiltrotor envelope``), whose
  tolerances also give a campaign's settle times (:func:`recovery_metrics`);
- :data:`MARGIN_CRITERIA`: the margin cases of the envelope (held forces, delays, sine sweep);
- :data:`METRIC_UNITS`: the unit of every metric of :func:`run_metrics` and
  :func:`recovery_metrics`.

The metrics: :func:`run_metrics` (what :meth:`Results.compute_metrics
<tiltrotor.sim.results.Results.compute_metrics>` stores with every run), :func:`recovery_metrics`
(the extra columns of a campaign row) and the series both they and the envelope's judgement are
made of: :func:`position_error`, :func:`yaw_error`, :func:`load_angle_deviation`,
:func:`settle_time` and :func:`high_frequency_rms`.

Nothing here imports the controllers: a metric is a function of the logged arrays and of the
metadata a results file holds (``gamma_eq``, ``trim``, ``plant_parameters``, ``E``, ``V``, ...).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca
import numpy as np

from .._stats import chi2_quantile, clopper_pearson
from ..build.compiler import compile_native
from ..model.kinematics import equivalent_load_angle_function
from ..model.layout import (
    LOAD,
    N_ERROR,
    NQ,
    PHI,
    POSITION,
    PSI,
    Q_SLICE,
    REF_IN_Q,
    THETA,
    THRUST,
    TILT,
    TILT_TORQUE,
    X,
    Y,
    Z,
)
from .thresholds import Thresholds, shipped_thresholds

__all__ = [
    "ACCEPTANCE",
    "TRACKING_BOUNDS",
    "PERTURBED_RELAX",
    "CRITERIA",
    "MARGIN_CRITERIA",
    "METRIC_UNITS",
    "HF_CUTOFF",
    "servo_torques",
    "within_bounds",
    "acceptance",
    "position_error",
    "yaw_error",
    "load_angle_deviation",
    "settle_time",
    "high_frequency_rms",
    "run_metrics",
    "tube_metrics",
    "plant_state_errors",
    "load_swing_series",
    "tube_residuals",
    "tube_containment",
    "recovery_metrics",
    "CHANCE_CONSTRAINTS",
    "chance_metrics",
]

# ---------------------------------------------------------------------------------------------
# Bounds and criteria
# ---------------------------------------------------------------------------------------------

# The tables of the shipped thresholds (params/thresholds.toml, :mod:`tiltrotor.sim.thresholds`);
# every function judging by them takes ``thresholds=`` (a user's file) as well.
_SHIPPED = shipped_thresholds()
#: Acceptance bounds of a run: metric -> (bound, unit), ``metric <= bound``. The first four are
#: the paper scenario's tracking bounds (issue 5); the constraint and sanity checks (no step
#: outside E or V, no QP fallback, no QP that needed the soft problem) hold for every run.
ACCEPTANCE = _SHIPPED.acceptance.table()
#: The paper scenario's tracking bounds (issue 5): metric -> bound [m, m, rad, rad], the first
#: four rows of :data:`ACCEPTANCE`.
TRACKING_BOUNDS = _SHIPPED.tracking_bounds
#: Factor on :data:`TRACKING_BOUNDS` for a perturbed plant (the robustness table's cases other
#: than the nominal one) [1].
PERTURBED_RELAX = _SHIPPED.robustness.perturbed_relax
#: Recovery criteria of the envelope (issue 9): position error [m] below ``position_tol`` within
#: ``position_settle`` [s], load-angle deviation [rad] below ``load_tol`` within ``load_settle``
#: [s]; gusts: max position error <= ``gust_max_error`` [m] and the same settling after the gust
#: ends; mismatch: rms_xy <= ``mismatch_rms_xy`` [m] and max_gamma_dev <= ``mismatch_gamma_dev``
#: [rad].
CRITERIA = dataclasses.asdict(_SHIPPED.recovery)
#: Margin cases of the envelope (issue 20): held forces judged on the max position error [m],
#: on the yaw error [rad] after ``held_settle`` [s] and on the servo content above 5 Hz [N m];
#: delayed flights on rms_xy [m]; the sine sweep on the load swing [rad].
MARGIN_CRITERIA = dataclasses.asdict(_SHIPPED.margin_cases)

#: Frequency above which servo-torque and tilt-angle content counts as chatter [Hz].
HF_CUTOFF = 5.0

#: Unit of each metric of :func:`run_metrics` and :func:`recovery_metrics` ("" for counts,
#: flags and ratios not listed).
METRIC_UNITS = {
    **{k: unit for k, (_, unit) in ACCEPTANCE.items()},
    "rms_x": "m",
    "rms_y": "m",
    "max_xy": "m",
    "max_z": "m",
    "max_psi": "rad",
    "max_load_swing": "rad",
    "max_tilt": "rad",
    "max_thrust": "N",
    "min_thrust": "N",
    "max_abs_tilt_torque": "N m",
    "saturation_seconds": "s",
    "outer_step_us_median": "us",
    "outer_step_us_max": "us",
    "inner_step_us_median": "us",
    "inner_step_us_max": "us",
    "tilt_torque_hf_rms": "N m",
    "tilt_angle_hf_rms": "rad",
    "time_outside_E": "s",
    "E_violations_predicted": "outer steps",
    "w_in_W_fraction": "1",
    "w_in_W_worst": "1",
    "tube_containment_fraction": "1",
    "tube_containment_first": "1",
    "max_slack": "1",
    "qp_recoveries": "outer steps",
    "chance_steps": "outer steps",
    "step_violation_frequency_max": "1",
    "step_violation_ci_low": "1",
    "step_violation_ci_high": "1",
    "tightened_E_fraction": "1",
    "tightened_V_fraction": "1",
    "rms_delta_upsilon": "N",
}
#: ... and of the extra columns of a campaign row (:func:`recovery_metrics`).
METRIC_UNITS |= {"max_position_error": "m", "position_settle_s": "s", "load_settle_s": "s"}


def within_bounds(metrics: dict, relax: float = 1.0, thresholds: Thresholds | None = None) -> bool:
    """All tracking bounds (:data:`TRACKING_BOUNDS`, or those of ``thresholds``) times ``relax``
    hold, and the run has no NaN."""
    bounds = (thresholds or _SHIPPED).tracking_bounds
    return bool(metrics["no_nan"]) and all(metrics[k] <= v * relax for k, v in bounds.items())


def acceptance(
    metrics: dict, status: str, thresholds: Thresholds | None = None
) -> list[tuple[str, object, str, str, bool]]:
    """The acceptance table of a run: (metric, value, unit, bound, passes) per row of
    :data:`ACCEPTANCE` (or of ``thresholds``), then ``no_nan`` and the run's ``status``."""
    table = (thresholds or _SHIPPED).acceptance.table()
    rows = [(k, metrics[k], unit, f"<= {b}", metrics[k] <= b) for k, (b, unit) in table.items()]
    rows.append(("no_nan", metrics["no_nan"], "", "true", bool(metrics["no_nan"])))
    rows.append(("status", status, "", "completed", status == "completed"))
    return rows


# ---------------------------------------------------------------------------------------------
# Series
# ---------------------------------------------------------------------------------------------


def position_error(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """3-D position error |p - p_ref| [m] per sample; ``x`` (n, >= 3), ``ref`` (n, >= 3)."""
    return np.linalg.norm(x[:, POSITION] - ref[:, POSITION], axis=1)


def yaw_error(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Signed yaw error psi - psi_ref [rad] per sample (state column 5, reference column 5)."""
    return x[:, PSI] - ref[:, PSI]


def load_angle_deviation(x: np.ndarray, gamma_eq) -> np.ndarray:
    """|gamma - gamma_eq| [rad] per sample and angle, shape (n, 2): the load angles as defined,
    relative to the (pitching) body."""
    return np.abs(x[:, LOAD] - np.asarray(gamma_eq))


def settle_time(t: np.ndarray, err: np.ndarray, tol: float, t0: float = 0.0) -> float:
    """Time [s] after ``t0`` from which ``err`` stays below ``tol`` (inf if it never does by the
    end)."""
    above = np.flatnonzero((err >= tol) & (t >= t0))
    if above.size == 0:
        return 0.0
    k = above[-1]
    return math.inf if k == t.size - 1 else float(t[k + 1] - t0)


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
    # SciPy's FFT is numpy's pocketfft with its plans cached: a 50 s flight's 4 167 and 4 168
    # samples (prime factors 463 and 521) take 0.36 ms per transform instead of 0.52 ms
    import scipy.fft

    n = signals.shape[0]
    s = signals - signals.mean(axis=0)
    F = scipy.fft.rfft(s, axis=0)
    # Parseval, instead of transforming the high band back: mean(hf^2) = sum_k w_k |F_k|^2 / n^2
    # over the kept bins, w_k = 2 for the bins that stand for a conjugate pair and 1 for DC and
    # (even n) Nyquist's. The inverse transform was half the time; the values agree to rounding.
    power = F.real**2 + F.imag**2
    power[1 : (n + 1) // 2] *= 2.0
    power[np.fft.rfftfreq(n, dt) < cutoff] = 0.0
    return float(np.sqrt(power.sum(axis=0) / (n * n)).max())


# ---------------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------------


#: States per call of the compiled load-angle map (:func:`load_swing_series`; the last call is
#: padded): the paper scenario's 50 s of 12 ms inner steps are 5 calls, a few microseconds of
#: call overhead each.
SWING_ROWS = 1024


@functools.cache
def _swing_map():
    """The load angles of :func:`~tiltrotor.model.kinematics.equivalent_load_angles` (no rates)
    mapped over :data:`SWING_ROWS` states, compiled once per process (the C library from the
    disk cache): (q (10, SWING_ROWS), dq, att_trim (2), length) -> gamma' (2, SWING_ROWS)."""
    f = equivalent_load_angle_function()
    ins = f.mx_in()
    angles = ca.Function("equivalent_angles", ins, [f.call(ins)[0]])
    # the trim attitude and the rope length are shared by every state (not repeated)
    return compile_native(angles.map(f"{angles.name()}_rows", "serial", SWING_ROWS, [2, 3], []))


def load_swing_series(x: np.ndarray, att_trim, length: float) -> np.ndarray:
    """The load angles re-expressed at the trim attitude, gamma' [rad] (N, 2), for the states
    ``x`` (N, >= 10) (only q is read): :func:`~tiltrotor.model.kinematics.
    equivalent_load_angle_series` evaluated by compiled code, the same operations in the same
    order (no fast-math, no FMA contraction: the same numbers; a 50 s flight's 4 168 states
    in about 1 ms instead of 30 ms on CasADi's virtual machine).

    Parameters
    ----------
    x : ndarray, shape (N, >= 10)
    att_trim : (2,) [phi_tr, theta_tr] [rad]
    length : float
        Rope length [m].
    """
    q = np.atleast_2d(np.asarray(x, dtype=float))[:, Q_SLICE]
    out = np.empty((q.shape[0], LOAD.stop - LOAD.start))
    f = _swing_map()
    att = np.asarray(att_trim, dtype=float)
    # the states of one call, one per column, in the column-major order the compiled function
    # reads (a C-ordered block was transposed twice per call on its way in)
    block = np.zeros((NQ, SWING_ROWS), order="F")
    rates = np.zeros((NQ, SWING_ROWS), order="F")
    for k0 in range(0, q.shape[0], SWING_ROWS):
        m = min(SWING_ROWS, q.shape[0] - k0)
        block[:, :m] = q[k0 : k0 + m].T
        block[:, m:] = 0.0  # padding of the last call (its angles are dropped)
        out[k0 : k0 + m] = np.asarray(f(block, rates, att, float(length))).T[:m]
    return out


def tube_residuals(arrays: dict) -> np.ndarray:
    """The realised disturbance of the outer model, w_k = e_{k+1} - prediction_k (n_out - 1,
    10): the error measured at each outer step minus what the outer model predicted for it one
    step before (the prediction the MPC plans with). W must bound it for the tube to hold.
    Empty for a run without those logs (a plug-in controller)."""
    e = arrays.get("outer_error_measured")
    p = arrays.get("outer_prediction")
    if e is None or p is None or len(e) < 2:
        return np.zeros((0, N_ERROR))
    return e[1:] - p[:-1]


def tube_containment(arrays: dict, delay_steps: int, E) -> np.ndarray:
    """(n_out, Np) booleans: whether the error measured i steps after step k lies in the tube of
    the plan made at k, x_nom_{k,i} + R_i, on the constrained components (the half-widths of
    R_i on them are E minus the logged tightened E_i). ``delay_steps`` aligns the plan's
    first state with the measurement it predicts. Steps without a measurement to compare
    (the last ones) are True."""
    x_nom = arrays.get("outer_x_nom")
    e = arrays.get("outer_error_measured")
    tE = arrays.get("outer_tight_E")
    if x_nom is None or e is None or tE is None or not len(e):
        return np.ones((0, 0), dtype=bool)
    n_out, horizon = x_nom.shape[0], x_nom.shape[1] - 1
    E = np.asarray(E, dtype=float)
    nE = E.size
    inside = np.ones((n_out, horizon), dtype=bool)
    for i in range(1, horizon + 1):
        j = np.arange(n_out) + i + delay_steps  # x_nom_{k,0} predicts e_{k + delay_steps}
        ok = j < n_out
        radius = E[None, :] - tE[ok, i, :nE]
        gap = np.abs(e[j[ok], :nE] - x_nom[ok, i, :nE])
        inside[ok, i - 1] = (gap <= radius + 1e-9 * (1 + np.abs(radius))).all(axis=1)
    return inside


def plant_state_errors(arrays: dict, meta: dict, T_so: float) -> np.ndarray:
    """The constrained error components at each outer step from the plant state alone (n_out,
    4): the planar position error in the heading frame of the yaw and the load angles
    re-expressed at the trim attitude minus gamma_eq (E's box as the tube MPC defines it)."""
    t, x, ref = arrays["t"], arrays["x"], arrays["ref"]
    dt = float(t[1] - t[0]) if t.size > 1 else T_so
    ratio = max(1, int(round(T_so / dt))) if T_so > 0 else 1
    k = np.arange(0, x.shape[0] - 1, ratio)
    psi = x[k, 5]
    c, s = np.cos(psi), np.sin(psi)
    ex, ey = x[k, 0] - ref[k, 0], x[k, 1] - ref[k, 1]
    rope = meta["plant_parameters"]["geometry"]["rope_length"]
    trim = (meta["trim"]["phi"], meta["trim"]["theta"])
    gam = load_swing_series(x[k], trim, rope) - np.asarray(meta["gamma_eq"])
    return np.column_stack([c * ex + s * ey, -s * ex + c * ey, gam])


def tube_metrics(arrays: dict, meta: dict) -> dict:
    """The constraint metrics, judged on what happened, not on what was planned.

    - ``E_violations`` / ``time_outside_E``: outer steps (and seconds) whose *measured* error
      left E (a box in the heading frame of the yaw, on x, y and the load angles); a
      controller that logs no error state is judged on the plant's state
      (:func:`plant_state_errors`). ``E_violations_predicted``: steps whose delay-predicted
      error did (the count before issue 21; NaN without the log).
    - ``V_violations``: steps whose demand K e_hat + g_0 *before* the V clip left V (the
      applied Delta Upsilon never does: it is clipped); NaN without the log.
    - ``w_in_W_fraction``: outer steps whose realised residual (:func:`tube_residuals`) lies
      in W on every component; ``w_in_W_worst``: the worst component's own fraction.
    - ``tube_containment_fraction``: steps whose plan's tube contained the measured errors at
      every horizon step (:func:`tube_containment`); ``tube_containment_first``: at its first.
    """
    cfg = meta.get("controller_config", {}).get("outer", {})
    E, V = np.array(meta["E"]), np.array(meta["V"])
    nE = E.size
    T_so = float(cfg.get("Ts", 0.0))
    pred = arrays.get("outer_error")
    meas = arrays.get("outer_error_measured", pred)
    if meas is None:  # a plug-in logs no error state: E judged on the plant's own state
        meas = plant_state_errors(arrays, meta, T_so)
    outside = (np.abs(meas[:, :nE]) > E[None, :] + 1e-12).any(axis=1)
    demand = arrays.get("outer_demand")
    nan = float("nan")
    out = {
        "E_violations": int(outside.sum()),
        "time_outside_E": float(outside.sum() * T_so),
        "E_violations_predicted": nan
        if pred is None
        else int((np.abs(pred[:, :nE]) > E[None, :] + 1e-12).any(axis=1).sum()),
        # without a logged demand (a plug-in) V cannot be judged
        "V_violations": nan
        if demand is None
        else int((np.abs(demand) > V[None, :] + 1e-12).any(axis=1).sum()),
    }
    w = tube_residuals(arrays)
    W = np.asarray(cfg.get("W", np.full(N_ERROR, np.inf)), dtype=float)
    if len(w):
        in_w = np.abs(w) <= W[None, :] + 1e-12
        out["w_in_W_fraction"] = float(in_w.all(axis=1).mean())
        out["w_in_W_worst"] = float(in_w.mean(axis=0).min())
    else:
        out["w_in_W_fraction"] = out["w_in_W_worst"] = float("nan")
    # the response model plans from the error measured now (no delay prediction)
    delay = int(cfg.get("delay_steps", 0)) if cfg.get("prediction", "delay") == "delay" else 0
    inside = tube_containment(arrays, delay, E)
    if inside.size:
        out["tube_containment_fraction"] = float(inside.all(axis=1).mean())
        out["tube_containment_first"] = float(inside[:, 0].mean())
    else:
        out["tube_containment_fraction"] = out["tube_containment_first"] = float("nan")
    return out


METRIC_UNITS |= {
    "estimate_rms_xy": "m",
    "estimate_rms_psi": "rad",
    "estimate_rms_load": "rad",
    "nees_state_mean": "1",
    "nees_state_inside": "1",
    "nees_samples": "samples",
}


def estimation_metrics(arrays: dict, meta: dict, thresholds: Thresholds | None = None) -> dict:
    """How well a run's estimator estimated (NaN, and no samples, without one): the rms errors
    of its planar position ``estimate_rms_xy`` [m], its yaw ``estimate_rms_psi`` [rad] and its
    worse load angle ``estimate_rms_load`` [rad] over the run; and its consistency from the
    ``consistency.settle`` of ``thresholds`` on (the shipped ones by default): the plant state's
    NEES (``nees_state``, 20 degrees of freedom) mean ``nees_state_mean`` and the fraction of
    its samples inside the two-sided chi-square interval of ``consistency.probability``,
    ``nees_state_inside``, of ``nees_samples`` (pool flights by these counts:
    :func:`tiltrotor.campaign.tables.consistency_table`)."""
    out = dict.fromkeys(("estimate_rms_xy", "estimate_rms_psi", "estimate_rms_load"), math.nan)
    out |= {"nees_state_mean": math.nan, "nees_state_inside": math.nan, "nees_samples": 0}
    if "x_estimate" not in arrays:
        return out
    x, xe, t = arrays["x"], arrays["x_estimate"], arrays["t"]
    err = xe - x[:, : xe.shape[1]]
    seen = np.isfinite(err).all(axis=1)
    if seen.any():
        e = err[seen]
        out["estimate_rms_xy"] = float(np.sqrt(np.mean(e[:, X] ** 2 + e[:, Y] ** 2)))
        out["estimate_rms_psi"] = float(np.sqrt(np.mean(e[:, PSI] ** 2)))
        out["estimate_rms_load"] = float(np.sqrt(np.mean(e[:, LOAD] ** 2, axis=0)).max())
    nees = arrays.get("nees_state")
    if nees is None:
        return out
    c = (thresholds or _SHIPPED).consistency
    kept = nees[(t >= c.settle) & np.isfinite(nees)]
    if kept.size:
        lo, hi = chi_square_interval(xe.shape[1], c.probability)
        out["nees_state_mean"] = float(kept.mean())
        out["nees_state_inside"] = float(np.mean((kept >= lo) & (kept <= hi)))
        out["nees_samples"] = int(kept.size)
    return out


def chi_square_interval(dof: int, probability: float) -> tuple[float, float]:
    """The two-sided interval a chi-square variable with ``dof`` degrees of freedom falls in
    with ``probability`` (equal tails)."""
    tail = 0.5 * (1.0 - probability)
    lo, hi = chi2_quantile(np.array([tail, 1.0 - tail]), dof)
    return float(lo), float(hi)


#: The chance constraints of the stochastic tube (issue 34), one per E and V component: the
#: measured error's |x|, |y|, |gamma_1|, |gamma_2| within E and the demand's |Upsilon_j| within V.
CHANCE_CONSTRAINTS = ("E_x", "E_y", "E_gamma_1", "E_gamma_2", "V_1", "V_2")
METRIC_UNITS |= {f"step_violations_{c}": "outer steps" for c in CHANCE_CONSTRAINTS}


def chance_metrics(arrays: dict, meta: dict) -> dict:
    """Per chance constraint c of :data:`CHANCE_CONSTRAINTS`, ``step_violations_<c>``: the outer
    steps that violated it (E on the measured error, V on the demand before the clip, as
    :func:`tube_metrics` judges them), of ``chance_steps``; the worst constraint's per-step
    frequency ``step_violation_frequency_max`` with its 95 % Clopper-Pearson interval
    (``step_violation_ci_low``, ``_high``; the steps of one flight are not independent, so
    pool flights, :func:`tiltrotor.campaign.tables.chance_table`); and the conservatism, the
    median over the steps of the least tightened half-width of E and of V relative to the
    untightened one (``tightened_E_fraction``, ``tightened_V_fraction``; 1 without
    tightening, NaN without the log); and the input effort, the rms over the outer steps of
    the applied Delta Upsilon = K e + g_0, the MPC's input that V bounds
    (``rms_delta_upsilon`` [N], the Euclidean norm of both axes; NaN without the log)."""
    cfg = meta.get("controller_config", {}).get("outer", {})
    E, V = np.array(meta["E"], dtype=float), np.array(meta["V"], dtype=float)
    meas = arrays.get("outer_error_measured", arrays.get("outer_error"))
    if meas is None:
        meas = plant_state_errors(arrays, meta, float(cfg.get("Ts", 0.0)))
    demand = arrays.get("outer_demand")
    n = int(meas.shape[0])
    counts = list((np.abs(meas[:, : E.size]) > E[None, :] + 1e-12).sum(axis=0))
    if demand is None:
        counts += [math.nan] * V.size
    else:
        counts += list((np.abs(demand) > V[None, :] + 1e-12).sum(axis=0))
    out = {"chance_steps": n}
    out |= {
        f"step_violations_{c}": float(k) for c, k in zip(CHANCE_CONSTRAINTS, counts, strict=True)
    }
    finite = [k for k in counts if math.isfinite(k)]
    worst = max(finite) if finite and n else math.nan
    lo, hi = clopper_pearson(worst, n) if math.isfinite(worst) else (math.nan, math.nan)
    out["step_violation_frequency_max"] = worst / n if n else math.nan
    out["step_violation_ci_low"], out["step_violation_ci_high"] = lo, hi
    for key, name, full in (
        ("tightened_E_fraction", "outer_tight_E", E),
        ("tightened_V_fraction", "outer_tight_V", V),
    ):
        t = arrays.get(name)
        # step 1 of each plan: the first the QP constrains (step 0 of E is the measurement)
        out[key] = (
            float(np.median((t[:, 1, : full.size] / full[None, :]).min(axis=1)))
            if t is not None and t.ndim == 3 and t.shape[0] and t.shape[1] > 1
            else math.nan
        )
    dups = arrays.get("outer_delta_upsilon")
    out["rms_delta_upsilon"] = (
        float(np.sqrt(np.mean(np.sum(dups**2, axis=1))))
        if dups is not None and dups.ndim == 2 and dups.shape[0]
        else math.nan
    )
    return out


def servo_torques(arrays: dict) -> np.ndarray:
    """The joint torques the tilt servos exerted (n+1, 2) [N m]: the logged ``effort``'s with
    actuator dynamics (a position servo's inputs ``u[:, 2:4]`` are angles [rad], its torque is
    what its own loop exerts), else the inputs themselves (the paper's torque-driven tilts)."""
    effort = arrays.get("effort")
    return effort[:, TILT_TORQUE] if effort is not None else arrays["u"][:, TILT_TORQUE]


def _at_limit(thrust, torque, saturated, lo: float, hi: float, tau_max: float) -> np.ndarray:
    """Per step (n,), whether a thrust of ``thrust`` (n, 2) was at ``lo`` or ``hi`` [N], a servo
    torque of ``torque`` (n, 2) at +-``tau_max`` [N m], or the step ``saturated`` (n,) bools.
    Column by column: numpy's ``any(axis=1)`` over two columns of 4 168 rows took 0.1 ms
    each."""
    out = np.array(saturated, dtype=bool)
    for j in range(thrust.shape[1]):
        out |= (thrust[:, j] <= lo + 1e-9) | (thrust[:, j] >= hi - 1e-9)
    for j in range(torque.shape[1]):
        out |= np.abs(torque[:, j]) >= tau_max - 1e-12
    return out


def run_metrics(arrays: dict, meta: dict) -> dict:
    """Tracking, constraint and timing metrics of a run from its logged arrays and metadata
    (see :data:`tiltrotor.sim.results.VARIABLES` and ``REQUIRED_META``); units in
    :data:`METRIC_UNITS`."""
    a, m = arrays, meta
    t, x, ref, u = a["t"], a["x"], a["ref"], a["u"]
    ex = x[:, X] - ref[:, X]  # the reference log's columns are those of q[POSE]
    ey = x[:, Y] - ref[:, Y]
    ez = x[:, Z] - ref[:, Z]
    epsi = yaw_error(x, ref)
    g_eq = np.array(m["gamma_eq"])
    gdev = load_angle_deviation(x, g_eq)
    # The rope's swing itself: the load angles re-expressed at the trim attitude.
    rope = m["plant_parameters"]["geometry"]["rope_length"]
    swing = load_swing_series(x, (m["trim"]["phi"], m["trim"]["theta"]), rope)
    swing_dev = np.abs(swing - g_eq)
    # a plug-in controller may log no outer-loop data
    status = a.get("outer_status", np.zeros(0, dtype=np.int32))
    fallback = a.get("outer_fallback", np.zeros(0, dtype=np.int32))
    lo, hi = m["thrust_limits"]
    tau_max = m["tilt_torque_max"]
    tau = servo_torques(a)
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    at_limit = _at_limit(u[:-1, THRUST], tau[:-1], a["saturated"][:-1], lo, hi, tau_max)
    # the flown state, the inputs and the position and yaw references the errors are taken
    # against (a metric is never NaN beside no_nan; the attitude references are NaN where a
    # plug-in controller logs none)
    finite = bool(
        np.isfinite(x).all() and np.isfinite(u).all() and np.isfinite(ref[:, REF_IN_Q]).all()
    )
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
        # angle between body z and the vertical (the safety monitor's tilt) [rad]
        "max_tilt": float(np.arccos(np.clip(np.cos(x[:, PHI]) * np.cos(x[:, THETA]), -1, 1)).max()),
        "max_load_swing": float(swing_dev.max()),
        "max_thrust": float(u[:, THRUST].max()),
        "min_thrust": float(u[:, THRUST].min()),
        "max_abs_tilt_torque": float(np.abs(tau).max()),
        "saturation_seconds": float(at_limit.sum() * dt),
        "qp_optimal": int((status == 1).sum()),
        "qp_steps": int(status.size),
        "qp_fallbacks": int((fallback != 0).sum()),
        # infeasible QPs the soft problem solved, and its largest relative violation
        "qp_soft_steps": int((a["outer_slack"] > 0).sum()) if "outer_slack" in a else 0,
        # stochastic tube: steps planned from the nominal state z (the QP from the error
        # infeasible; the recovery initialisation's fallback, not an infeasible QP)
        "qp_recoveries": int(a["outer_recovery"].sum()) if "outer_recovery" in a else 0,
        "max_slack": float(a["outer_slack"].max())
        if "outer_slack" in a and a["outer_slack"].size
        else 0.0,
        "qp_active_fraction": float(np.mean(a["outer_active"] > 0))
        if "outer_active" in a and a["outer_active"].size
        else 0.0,
        **tube_metrics(a, m),
        **chance_metrics(a, m),
        **estimation_metrics(a, m),
        "no_nan": finite,
        "outer_step_us_median": float(np.median(t_out) * 1e6),
        "outer_step_us_max": float(np.max(t_out) * 1e6),
        "inner_step_us_median": float(np.median(t_in) * 1e6),
        "inner_step_us_max": float(np.max(t_in) * 1e6),
        "real_time_factor": float(timing.get("real_time_factor", float("nan"))),
        # servo chatter: content above HF_CUTOFF of the inner-rate samples, worst servo
        "tilt_torque_hf_rms": high_frequency_rms(tau[:-1], dt),
        "tilt_angle_hf_rms": high_frequency_rms(x[:, TILT], dt),
    }


def recovery_metrics(arrays: dict, meta: dict, thresholds: Thresholds | None = None) -> dict:
    """The 3-D position error and the recovery times of a flight, with the envelope's
    tolerances (``recovery.position_tol``, ``load_tol`` of ``thresholds``, by default the
    shipped 0.05 m, 0.05 rad):

    ``max_position_error`` [m]; ``position_settle_s`` and ``load_settle_s``, the times after
    which the position error and the load-angle deviation stay below them until the end [s]
    (inf: never, or a flight that stopped early)."""
    t, x, ref = arrays["t"], arrays["x"], arrays["ref"]
    epos = position_error(x, ref)
    dev = load_angle_deviation(x, meta["gamma_eq"])
    gdev = np.maximum(dev[:, 0], dev[:, 1])  # the larger angle (max(axis=1): 3 x the time)
    tol = (thresholds or _SHIPPED).recovery
    out = {
        "max_position_error": float(epos.max()),
        "position_settle_s": settle_time(t, epos, tol.position_tol),
        "load_settle_s": settle_time(t, gdev, tol.load_tol),
    }
    if meta["status"] != "completed":  # a stopped flight never settled
        out["position_settle_s"] = out["load_settle_s"] = math.inf
    return out
