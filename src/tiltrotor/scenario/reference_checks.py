"""What a reference asks of the vehicle: its peaks (speed, acceleration, jerk, yaw rate),
sampled at once for any reference, and the checks of a trajectory table's limits and of the
Reference protocol with messages that name the setting to change."""

from __future__ import annotations

import numpy as np

from .._config import ConfigError
from ..interfaces import reference_value
from ..model.layout import REF_POSITION, REF_PSI, REF_SHAPE, REF_X, REF_Y
from .references import DT_TABLE, ReferenceBase


def reference_peaks(reference, t_end: float | None = None, dt: float = DT_TABLE) -> dict:
    """Peaks of a reference sampled every ``dt`` [s] over [0, t_end] (its duration by default).

    Returns
    -------
    dict
        ``speed`` [m/s] (3-D), ``horizontal_speed`` [m/s], ``accel`` [m/s^2] (largest axis),
        ``accel_norm`` [m/s^2], ``jerk`` [m/s^3] (largest axis), ``yaw_rate`` [rad/s],
        ``yaw_accel`` [rad/s^2], each a (value, time [s]) pair, and ``finite`` (bool, with
        ``first_non_finite`` [s] or None).
    """
    t_end = float(reference.duration) if t_end is None else float(t_end)
    ts = np.arange(0.0, t_end + dt / 2, dt) if t_end > 0 else np.array([0.0])
    R = np.concatenate(
        [sample_reference(reference, ts[i : i + 20000]) for i in range(0, ts.size, 20000)]
    )  # in blocks: an hour is 360k samples
    finite = np.isfinite(R).all(axis=(1, 2))

    def peak(values):
        values = np.where(finite, values, 0.0)
        k = int(np.argmax(values))
        return float(values[k]), float(ts[k])

    return {
        "speed": peak(np.linalg.norm(R[:, REF_POSITION, 1], axis=1)),
        "horizontal_speed": peak(np.hypot(R[:, REF_X, 1], R[:, REF_Y, 1])),
        "accel": peak(np.abs(R[:, REF_POSITION, 2]).max(axis=1)),
        "accel_norm": peak(np.linalg.norm(R[:, REF_POSITION, 2], axis=1)),
        "jerk": peak(np.abs(R[:, REF_POSITION, 3]).max(axis=1)),
        "yaw_rate": peak(np.abs(R[:, REF_PSI, 1])),
        "yaw_accel": peak(np.abs(R[:, REF_PSI, 2])),
        "finite": bool(finite.all()),
        "first_non_finite": None if finite.all() else float(ts[np.argmin(finite)]),
    }


def sample_reference(reference, ts: np.ndarray) -> np.ndarray:
    if isinstance(reference, ReferenceBase):
        return np.asarray(reference.sample(ts), dtype=float).reshape(-1, *REF_SHAPE)
    # a user's reference: each sample a (4, 5) array (named otherwise, with its time)
    return np.array([reference_value(reference, float(t), finite=False) for t in ts]).reshape(
        -1, *REF_SHAPE
    )


#: Per trajectory type, the settings that bound each peak: (peak, limit attribute or None,
#: the setting a too-large peak is fixed with).
_LIMITS = {
    "circle": [
        ("horizontal_speed", "speed", "trajectory.speed"),
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
    "lemniscate": [
        ("horizontal_speed", "speed", "trajectory.speed"),
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
    "waypoints": [
        ("speed", "speed", "trajectory.speed"),
        ("accel", "accel", "trajectory.accel"),
        ("jerk", "jerk", "trajectory.jerk"),
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
    "csv": [
        ("yaw_rate", "yaw_rate_max", "trajectory.yaw_rate_max"),
        ("yaw_accel", "yaw_accel_max", "trajectory.yaw_accel_max"),
    ],
}
_LIMITS["helix"] = _LIMITS["circle"]
_UNITS = {"speed": "m/s", "accel": "m/s^2", "jerk": "m/s^3"}
#: What slows each type down (named in the messages).
SLOWER = {
    "square": "a longer trajectory.leg_time",
    "hover": "",
    "circle": "a lower trajectory.speed or a larger trajectory.radius",
    "helix": "a lower trajectory.speed or a larger trajectory.radius",
    "lemniscate": "a longer trajectory.period or a lower trajectory.speed",
    "lemniscate-speed": "a lower trajectory.speed or a larger trajectory.width and height",
    "waypoints": "a lower trajectory.accel",
    "csv": "slower motion in trajectory.file",
}


def _breakpoints(reference) -> np.ndarray:
    """Times [s] where a built-in reference joins pieces whose 5th derivatives differ (C4
    there, by construction): the knots of the waypoints, the ends of the speed ramps, the ends
    of a CSV, the legs and turns of the square."""
    pts = [0.0, float(reference.duration)]
    for name in ("t_knots", "t_legs"):
        pts += list(np.ravel(getattr(reference, name, [])))
    prof = getattr(reference, "profile", None)
    if prof is not None:
        pts += [prof.start, prof.start + prof.ramp, prof.t_down, prof.end]
    cfg = getattr(reference, "cfg", None)
    if hasattr(reference, "t_legs") and cfg is not None:
        pts += [t + cfg.leg_time for t in reference.t_legs]
        pts += [t + cfg.leg_time + cfg.turn_time for t in reference.t_legs]
    if hasattr(reference, "t0"):
        pts.append(float(reference.t0))
    for piece in getattr(reference, "yaw_pieces", []):
        pts += [piece[0], piece[1]]
    return np.array([p for p in pts if np.isfinite(p)])


def _check_times(reference, n: int = 41) -> np.ndarray:
    """The times of ``check_reference``: n evenly spaced, each moved at least 5 ms away from a
    breakpoint, where finite differences of a C4 reference see the jump of its 5th derivative
    as an O(h) error (the joins are checked by :func:`_check_joins` instead)."""
    times = np.linspace(0.0, max(float(reference.duration), 1.0), n)
    breaks = _breakpoints(reference)
    if breaks.size:
        for _ in range(4):
            near = np.abs(times[:, None] - breaks[None, :]).min(axis=1) < 5e-3
            if not near.any():
                break
            times[near] += 7e-3
    return times


def _check_joins(reference, cfg) -> None:
    """The value and four derivatives agree on both sides of every breakpoint (C4 across)."""
    breaks = _breakpoints(reference)
    if not breaks.size:
        return

    def jump(eps):
        left, right = (
            sample_reference(reference, breaks - eps),
            sample_reference(reference, breaks + eps),
        )
        return np.abs(right - left), np.abs(np.concatenate([left, right])).max(axis=0)

    near, scale = jump(1e-7)
    wide, _ = jump(1e-6)
    # a continuous derivative changes 10 x less over 2e-7 s than over 2e-6 s; a jump does not
    bad = np.argwhere((near > 1e-7 * (scale + 1.0)) & (near > 0.5 * wide))
    if bad.size:
        k, row, col = bad[0]
        raise ConfigError(
            f"trajectory: the {cfg.type} reference is not C4 at t = {breaks[k]:.3f} s (row "
            f"{'xyz'[row] if row < 3 else 'psi'}, derivative {col} jumps by {near[k, row, col]:.3g}"
            "; a bug: please report this mission)"
        )


def _check_failure(reference, cfg, times: np.ndarray, problems: str) -> str:
    """One line for a reference that fails :func:`tiltrotor.interfaces.check_reference`: the
    span of check times where its derivatives disagree with its differences (measured as the
    check does), the row and the largest disagreement, and what to change."""
    import inspect

    from ..interfaces import check_reference, time_derivative

    rtol = inspect.signature(check_reference).parameters["rtol"].default
    R = sample_reference(reference, times)
    finite = np.isfinite(R).all(axis=(1, 2))
    err = np.zeros((times.size, 4))
    for i in np.flatnonzero(finite):
        D = np.asarray(time_derivative(reference, float(times[i])), dtype=float)
        err[i] = np.abs(D[:, :4] - R[i, :, 1:]).max(axis=1)
    err[~np.isfinite(err)] = np.inf
    scale = np.maximum(np.abs(R[finite][:, :, 1:]).max(axis=(0, 2)), 1e-3) if finite.any() else 1
    bad = err > rtol * scale
    if not bad.any():  # not the derivatives (not finite, not repeatable): the check's first problem
        clauses = problems.split("; ")
        more = f" (and {len(clauses) - 1} more)" if len(clauses) > 1 else ""
        return f"trajectory: the {cfg.type} reference fails its check: {clauses[0]}{more}"
    rows = np.flatnonzero(bad.any(axis=1))
    i, row = np.unravel_index(int(np.argmax(np.where(bad, err / scale, 0.0))), err.shape)
    span = f"t = {times[rows[0]]:.3f}-{times[rows[-1]]:.3f} s"
    if rows.size == 1:
        span = f"t = {times[rows[0]]:.3f} s"
    what = (
        f"(row {('x', 'y', 'z', 'psi')[row]}: |d/dt column k - column k+1| up to "
        f"{err[i, row]:.3g}, at {bad.any(axis=1).sum()} of {times.size} check times)"
    )
    if cfg.type == "csv":
        return (
            f"trajectory.tolerance: the fitted path's derivatives are not consistent at {span} "
            f"{what}; raise trajectory.tolerance (a smoother fit) or resample the path"
        )
    slower = SLOWER.get(cfg.type, "")
    return (
        f"trajectory: the {cfg.type} reference's derivatives are not consistent at {span} "
        f"{what}{'; try ' + slower if slower else ''}"
    )


def check_limits(reference, cfg, peaks: dict | None = None) -> dict:
    """Check a built-in reference when its scenario loads: finite everywhere (sampled every
    10 ms), C4-consistent (:func:`tiltrotor.interfaces.check_reference`) and within the limits
    its trajectory table sets (speed, acceleration, jerk, yaw rate and yaw acceleration, by
    type). Returns the peaks (:func:`reference_peaks`).

    Raises
    ------
    ConfigError
        One line naming the setting: the first limit exceeded, or the reference not finite.
    """
    from ..interfaces import ConformanceError, check_reference

    peaks = reference_peaks(reference) if peaks is None else peaks
    if not peaks["finite"]:
        raise ConfigError(
            f"trajectory: the {cfg.type} reference is not finite at "
            f"t = {peaks['first_non_finite']:.3f} s (a bug: please report this mission)"
        )
    times = _check_times(reference)
    try:
        check_reference(reference, times=times)
    except ConformanceError as exc:
        raise ConfigError(_check_failure(reference, cfg, times, str(exc))) from None
    _check_joins(reference, cfg)
    for peak, attr, setting in _LIMITS.get(cfg.type, []):
        limit = getattr(cfg, attr, 0.0)
        if cfg.type == "lemniscate" and attr == "speed" and not limit > 0:
            continue  # timed by its period
        value, when = peaks[peak]
        if limit > 0 and value > limit * (1 + 1e-6) + 1e-9:
            unit = _UNITS.get(attr, "rad/s" if peak == "yaw_rate" else "rad/s^2")
            where = ""
            if peak.startswith("yaw") and getattr(cfg, "yaw", "") == "look-at":
                where = " (the look-at point trajectory.look_at is passed too closely)"
            elif peak.startswith("yaw") and getattr(cfg, "yaw", "") == "head-on":
                remedy = {
                    "waypoints": "slow down (trajectory.speed), or stop at that point",
                    "circle": "a larger trajectory.radius or a lower trajectory.speed",
                    "helix": "a larger trajectory.radius or a lower trajectory.speed",
                    "lemniscate": "a larger trajectory.width and height, or a slower "
                    "trajectory.speed or longer trajectory.period",
                }.get(cfg.type, "a slower reference")
                where = f" (the path turns too sharply there: {remedy})"
            raise ConfigError(
                f"{setting}: the reference reaches {value:.3g} {unit} at t = {when:.2f} s, "
                f"above the limit {limit:g} {unit}{where}"
            )
    return peaks
