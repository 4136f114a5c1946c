"""What a scenario asks of the vehicle, without flying it (``tiltrotor describe``): the duration,
the peaks of the reference, the waypoint times, the disturbance timeline and the pendulum
frequency of the rope."""

from __future__ import annotations

import math

from ..model.layout import REF_POSITION, REF_PSI
from .reference_checks import reference_peaks

__all__ = ["describe_scenario", "format_description"]


def _disturbance_line(d) -> dict:
    kind = d.type
    if kind == "pulse":
        end = d.start + 2 * d.ramp + d.hold
        what = f"{d.amplitude:g} N along {d.channel} (ramps of {d.ramp:g} s)"
        return {"type": kind, "start": d.start, "end": end, "what": what}
    if kind == "step":
        what = f"{d.amplitude:g} N along {d.channel} (ramp {d.ramp:g} s), held"
        return {"type": kind, "start": d.start, "end": None, "what": what}
    if kind == "sine":
        what = f"{d.amplitude:g} N at {d.frequency:g} Hz along {d.channel}"
        return {"type": kind, "start": d.start, "end": None, "what": what}
    if kind == "wind":
        what = (
            f"{d.mean_speed:g} m/s towards {d.direction:g} deg, {d.intensity} turbulence "
            f"(height {d.height:g} m)"
        )
        return {"type": kind, "start": 0.0, "end": None, "what": what}
    if kind == "noise":
        what = (
            f"measurement noise: position {d.position:g} m, attitude {d.attitude:g} rad, "
            f"velocity {d.velocity:g} m/s, rate {d.rate:g} rad/s, delay {d.delay_steps} step(s)"
        )
        return {"type": kind, "start": 0.0, "end": None, "what": what}
    return {"type": kind, "start": 0.0, "end": None, "what": repr(d)}


def describe_scenario(scenario, params=None) -> dict:
    """The description of a scenario (plain data, JSON-ready).

    Parameters
    ----------
    scenario : Scenario
    params : PlantParameters, optional
        For the rope's pendulum frequency (default: the paper's vehicle).

    Returns
    -------
    dict
        ``type``; ``duration`` [s] of the reference and ``simulation_duration`` [s];
        ``peaks``: speed [m/s], acceleration [m/s^2], jerk [m/s^3], yaw rate [rad/s] and yaw
        acceleration [rad/s^2], each ``{"value", "t"}`` (sampled every 10 ms); ``waypoints``:
        the position [m] and time [s] of each waypoint (or corner) and whether it stops there;
        ``start``/``end`` of the reference (position [m], yaw [rad]); ``disturbances``;
        ``pendulum``: the rope length [m] and the load's swing frequency [Hz] and period [s]
        with the vehicle held (sqrt(g / l)) and free (sqrt(g / l (M + m) / M)); for a ``csv``
        path, ``fit``: the ``tolerance``, ``samples``, ``knots`` and per column (x, y, z, psi)
        the largest ``deviation`` of the fit from the samples ``{"value", "t", "unit"}``.
    """
    from ..model import load_parameters

    params = params or load_parameters()
    ref = scenario.reference()
    t_end = max(float(ref.duration), scenario.simulation.duration)
    peaks = reference_peaks(ref, t_end)
    names = {
        "speed": "m/s",
        "horizontal_speed": "m/s",
        "accel": "m/s^2",
        "accel_norm": "m/s^2",
        "jerk": "m/s^3",
        "yaw_rate": "rad/s",
        "yaw_accel": "rad/s^2",
    }
    out_peaks = {
        k: {"value": peaks[k][0], "t": peaks[k][1], "unit": unit} for k, unit in names.items()
    }
    waypoints = []
    if hasattr(ref, "waypoint_times"):
        for j, (tk, stop) in enumerate(zip(ref.waypoint_times, ref.stops, strict=True)):
            p = ref(tk)[REF_POSITION, 0]
            waypoints.append(
                {"index": j, "position": p.tolist(), "t": float(tk), "stop": bool(stop)}
            )
    elif hasattr(ref, "t_legs"):  # the square's corners
        corner_times = [ref.t_legs[0]] + [t + ref.cfg.leg_time for t in ref.t_legs]
        for j, tk in enumerate(corner_times):
            p = ref(tk)[REF_POSITION, 0].tolist()
            waypoints.append({"index": j, "position": p, "t": float(tk)})
    r0, r1 = ref(0.0), ref(ref.duration)
    g = abs(float(params.g_z))
    length = float(params.rope_length)
    body = params.total_mass - params.m4
    w_held = math.sqrt(g / length)
    w_free = math.sqrt(g / length * params.total_mass / body)
    fit = None
    if hasattr(ref, "deviation"):  # a CSV path: how far its fit strays from the samples
        fit = {
            "tolerance": float(ref.tolerance),
            "samples": int(ref.n_samples),
            "knots": int(ref.n_knots),
            "deviation": {k: dict(v) for k, v in ref.deviation.items()},
        }
    out = {
        "type": scenario.trajectory.type,
        "duration": float(ref.duration),
        "simulation_duration": float(scenario.simulation.duration),
        "peaks": out_peaks,
        "waypoints": waypoints,
        "start": {"position": r0[REF_POSITION, 0].tolist(), "yaw": float(r0[REF_PSI, 0])},
        "end": {"position": r1[REF_POSITION, 0].tolist(), "yaw": float(r1[REF_PSI, 0])},
        "disturbances": [_disturbance_line(d) for d in scenario.disturbance],
        "pendulum": {
            "rope_length": length,
            "frequency_held": w_held / (2 * math.pi),
            "period_held": 2 * math.pi / w_held,
            "frequency_free": w_free / (2 * math.pi),
            "period_free": 2 * math.pi / w_free,
        },
    }
    if fit is not None:
        out["fit"] = fit
    return out


def format_description(desc: dict) -> str:
    """The description as the lines ``tiltrotor describe`` prints."""
    lines = [
        f"trajectory: {desc['type']}, {desc['duration']:.2f} s "
        f"(the run: {desc['simulation_duration']:.2f} s)",
        "start: ({:.3g}, {:.3g}, {:.3g}) m, yaw {:.3g} rad".format(
            *desc["start"]["position"], desc["start"]["yaw"]
        ),
        "end:   ({:.3g}, {:.3g}, {:.3g}) m, yaw {:.3g} rad".format(
            *desc["end"]["position"], desc["end"]["yaw"]
        ),
        "peaks (sampled every 10 ms):",
    ]
    labels = {
        "speed": "speed",
        "horizontal_speed": "horizontal speed",
        "accel": "acceleration (largest axis)",
        "jerk": "jerk (largest axis)",
        "yaw_rate": "yaw rate",
        "yaw_accel": "yaw acceleration",
    }
    for key, label in labels.items():
        p = desc["peaks"][key]
        lines.append(f"  {label:<28} {p['value']:9.4g} {p['unit']:<8} at t = {p['t']:.2f} s")
    fit = desc.get("fit")
    if fit:
        lines.append(
            f"fit of the csv path ({fit['samples']} samples, {fit['knots']} knots, tolerance "
            f"{fit['tolerance']:g} m / rad), largest deviation from the samples:"
        )
        for col, d in fit["deviation"].items():
            lines.append(f"  {col:<4} {d['value']:9.3g} {d['unit']:<4} at t = {d['t']:.3f} s")
    if desc["waypoints"]:
        lines.append("waypoints (time at each):")
        for w in desc["waypoints"]:
            stop = "  stop" if w.get("stop") else ""
            lines.append(
                "  {:>3}  ({:8.3f}, {:8.3f}, {:8.3f}) m  t = {:8.2f} s{}".format(
                    w["index"], *w["position"], w["t"], stop
                )
            )
    if desc["disturbances"]:
        lines.append("disturbances:")
        for d in desc["disturbances"]:
            end = "end of run" if d["end"] is None else f"{d['end']:.2f} s"
            lines.append(f"  {d['type']:<6} {d['start']:7.2f} s - {end:<10} {d['what']}")
    else:
        lines.append("disturbances: none")
    p = desc["pendulum"]
    lines.append(
        f"rope pendulum (l = {p['rope_length']:g} m): {p['frequency_held']:.3f} Hz "
        f"(period {p['period_held']:.2f} s) with the vehicle held, "
        f"{p['frequency_free']:.3f} Hz (period {p['period_free']:.2f} s) with it free"
    )
    return "\n".join(lines)
