"""The operating envelope: recoveries from initial errors, gusts and plant mismatch.

Every recovery case is a flight from rest at hover (``[trajectory] type = "hover"``) with one
initial error or one gust; the mismatch cases fly the paper scenario with a perturbed plant and
the nominal controller. The margin cases (issue 20) hold a 4 N force for a whole minute (at
hover along x, y, the diagonal and +-z; on the figure-8 with head-on yaw and on a circle with
look-at yaw), delay the measurement by one and two inner steps (hover, the paper square, the
figure-8, and the square with noise), and force the hovering vehicle with a sine swept across
the load's pendulum frequency. The held forces are required; the delays and the sine sweep are
flown and reported but not yet required (the cascade does not meet them: ``tiltrotor margins``
gives a sensor delay margin of 2.5 ms at hover). Each case is judged by the ``recovery`` and
``margin_cases`` criteria of the thresholds (``params/thresholds.toml``,
:mod:`tiltrotor.sim.thresholds`; the shipped ones are :data:`~tiltrotor.sim.criteria.CRITERIA`
and :data:`~tiltrotor.sim.criteria.MARGIN_CRITERIA`, re-exported here). The region of
attraction is sampled on a grid of the (Delta x, Delta gamma_2) plane and drawn over the slice
of the MPC's feasible set X_N computed from the design (:mod:`tiltrotor.control.feasible`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._config import from_table
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign, design_mpc
from ..control.feasible import feasible_extent, feasible_slice
from ..scenario.scenario import HoverTrajectory, Pulse, Scenario
from ..sim.closed_loop import IncompleteRun, LostControl, run_closed_loop
from ..sim.criteria import (
    CRITERIA,
    MARGIN_CRITERIA,
    load_angle_deviation,
    position_error,
    settle_time,
    yaw_error,
)
from ..sim.thresholds import MarginCases, Recovery, Thresholds, shipped_thresholds

__all__ = [
    "EnvelopeCase",
    "HeldForce",
    "HELD",
    "HELD_AXES",
    "CRITERIA",
    "MARGIN_CRITERIA",
    "envelope_cases",
    "margin_cases",
    "run_case",
    "run_envelope",
]

RECOVERY_SECONDS = 20.0
GUST_START, GUST_RAMP, GUST_HOLD = 1.0, 0.3, 5.0
DELAYS = (1, 2)  # inner steps
SINE_FREQUENCIES = tuple(round(0.2 + 0.1 * k, 1) for k in range(14))  # 0.2 ... 1.5 Hz
SINE_AMPLITUDES = (2.0, 3.0)  # N: the swing bound applies to the first, no loss to both
SINE_SECONDS = 30.0
#: Half-widths of the ROA grid: 1.5 x E_x and 1.4 x E_gamma.
ROA_DX, ROA_DGAMMA = 1.5, 0.7


@dataclass(frozen=True)
class EnvelopeCase:
    """One flight of the envelope.

    ``kind`` is ``position``, ``load``, ``gust`` or ``mismatch``; ``required`` cases count for
    ``all_recovered``, the others (at and beyond E's boundary) must recover or be stopped by the
    safety monitor.
    """

    name: str
    kind: str
    value: float
    scenario: Scenario
    required: bool = True


@dataclass(frozen=True)
class HeldForce:
    """The held-force case of issue 20: ``magnitude`` [N] on the vehicle along an axis of
    :data:`HELD_AXES`, switched on at ``start`` [s] through a linear ``ramp`` [s] (the
    scenario's ``step`` disturbance, one per inertial axis it acts on) and held for
    ``duration`` [s]. The envelope flies it for ``duration`` (judged by its margin cases);
    :mod:`tiltrotor.analysis.margins` flies it to its steady state and linearises there."""

    magnitude: float
    start: float
    ramp: float
    duration: float

    def along(self, axis: str) -> tuple[float, float, float]:
        """The force [N] (3,) along ``axis`` (a key of :data:`HELD_AXES`)."""
        return tuple(self.magnitude * c for c in HELD_AXES[axis])

    def steps(self, force) -> list[dict]:
        """The scenario's ``[[disturbance]]`` tables of the force (3,) [N] (x, y, z)."""
        return [
            {"type": "step", "channel": ch, "start": self.start, "amplitude": a, "ramp": self.ramp}
            for ch, a in zip("xyz", force, strict=True)
            if a != 0.0
        ]


#: Unit directions of the held forces (inertial x, y, z).
HELD_AXES = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "diagonal": (1.0 / math.sqrt(2.0), 1.0 / math.sqrt(2.0), 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}
#: Issue 20: 4 N held for a minute, on from 1 s (after the hover has settled) through 0.3 s.
HELD = HeldForce(magnitude=4.0, start=1.0, ramp=0.3, duration=60.0)


def _hover(base: Scenario, position=(0.0, 0.0, 0.0), gamma=(0.0, 0.0), gust=None) -> Scenario:
    data = base.to_dict()
    data["trajectory"] = dataclasses.asdict(HoverTrajectory())
    data["simulation"]["duration"] = RECOVERY_SECONDS
    data["initial"] = {"position": list(position), "load_angles": list(gamma)}
    data["disturbance"] = []
    data["plant"] = {}
    _widen_load_prior(data["estimator"], max(abs(g) for g in gamma))
    sc = from_table(Scenario, data)
    if gust is not None:
        channel, amplitude = gust
        pulse = Pulse(channel, GUST_START, GUST_RAMP, GUST_HOLD, amplitude)
        sc = dataclasses.replace(sc, disturbance=(pulse,))
    return sc


def _widen_load_prior(estimator: dict, deflection: float) -> None:
    """A filter flying a load released ``deflection`` [rad] from hanging is told so: the std
    of its load-angle prior (``initial_load``) becomes at least that deflection, never where
    the load is (its estimate still starts hanging). Its shipped prior (5 mrad) says the load
    hangs; a 0.4 rad start then took 15-17 s to settle instead of 3.6 s, because the filter
    needed seconds to believe the swing it had ruled out."""
    if estimator["type"] != "none" and deflection > estimator["initial_load"]:
        estimator["initial_load"] = deflection


def _flight(base: Scenario, trajectory: dict, disturbances: list, duration: float) -> Scenario:
    """``base`` (its simulation settings) flying ``trajectory`` with these disturbance tables."""
    data = base.to_dict()
    data["trajectory"] = trajectory
    data["simulation"]["duration"] = duration
    data["initial"] = {"position": [0.0, 0.0, 0.0], "load_angles": [0.0, 0.0]}
    data["disturbance"] = disturbances
    data["plant"] = {}
    return from_table(Scenario, data)


def margin_cases(base: Scenario, quick: bool = False) -> list[EnvelopeCase]:
    """Held forces, measurement delays and the sine sweep (issue 20); ``base`` is the paper
    scenario (its square is one of the delayed flights)."""
    from ..scenario.scenario import load_scenario

    hover = dataclasses.asdict(HoverTrajectory())
    f = HELD.magnitude
    axes = ("+x", "diagonal", "-z") if quick else tuple(HELD_AXES)
    cases = [
        EnvelopeCase(
            f"held {k} {f:g} N",
            "held",
            f,
            _flight(base, hover, HELD.steps(HELD.along(k)), HELD.duration),
        )
        for k in axes
    ]
    fig8 = load_scenario("figure8")
    fig8_data = fig8.to_dict()
    fig8_traj = fig8_data["trajectory"]
    circle = {
        "type": "circle",
        "radius": 2.0,
        "speed": 0.6,
        "laps": 2.0,
        "center": [0.0, 2.0],
        "yaw": "look-at",
        "look_at": [0.0, 2.0],
    }
    if not quick:
        dur8 = fig8.simulation.duration
        cases.append(
            EnvelopeCase(
                f"held figure8 +y {f:g} N",
                "held",
                f,
                _flight(fig8, fig8_traj, HELD.steps(HELD.along("+y")), dur8),
            )
        )
        cases.append(
            EnvelopeCase(
                f"held circle look-at +x {f:g} N",
                "held",
                f,
                _flight(base, circle, HELD.steps(HELD.along("+x")), HELD.duration),
            )
        )
    paper = base.to_dict()
    flights = {"hover": (base, hover, [], 20.0)}
    flights["square"] = (base, paper["trajectory"], paper["disturbance"], base.simulation.duration)
    if not quick:
        flights["figure8"] = (fig8, fig8_traj, fig8_data["disturbance"], fig8.simulation.duration)
    for n in DELAYS if not quick else (2,):
        for name, (sc, traj, dist, dur) in flights.items():
            noise = [{"type": "noise", "delay_steps": n}]
            label = f"delay {n} step{'s' if n > 1 else ''} {name}"
            sc_d = _flight(sc, traj, list(dist) + noise, dur)
            cases.append(EnvelopeCase(label, "delay", n, sc_d))
    noisy = {"type": "noise", "position": 0.01, "attitude": math.radians(0.3), "delay_steps": 1}
    cases.append(
        EnvelopeCase(
            "delay 1 step square + noise",
            "delay",
            1,
            scenario=_flight(
                base,
                paper["trajectory"],
                list(paper["disturbance"]) + [noisy],
                base.simulation.duration,
            ),
        )
    )
    freqs = (0.5, 0.7, 1.0) if quick else SINE_FREQUENCIES
    for a in SINE_AMPLITUDES:
        for fr in freqs:
            sine = {"type": "sine", "channel": "x", "amplitude": a, "frequency": fr, "start": 1.0}
            sc = _flight(base, hover, [sine], SINE_SECONDS)
            cases.append(EnvelopeCase(f"sine x {a:g} N {fr:g} Hz", "sine", a, sc, required=False))
    return cases


def envelope_cases(base: Scenario, quick: bool = False) -> list[EnvelopeCase]:
    """The sweep: initial errors along x, y and the diagonal, load angles on gamma_1 and gamma_2,
    gusts along x, y and +-z, and (on ``base``, the paper scenario) plant mismatch."""
    cases: list[EnvelopeCase] = []
    offsets = (0.8,) if quick else (0.2, 0.4, 0.6, 0.8)
    beyond = (1.0, 1.5)
    for axis, idx in (("x", 0), ("y", 1)):
        for v in offsets + beyond:
            pos = [0.0, 0.0, 0.0]
            pos[idx] = v
            cases.append(EnvelopeCase(f"{axis} {v:g} m", "position", v, _hover(base, pos), v < 1))
    for v in ((0.6,) if quick else (0.3, 0.6)) + beyond:
        d = v / math.sqrt(2.0)
        cases.append(
            EnvelopeCase(f"diagonal {v:g} m", "position", v, _hover(base, (d, d, 0.0)), v < 1)
        )
    angles = (0.4,) if quick else (0.1, 0.2, 0.3, 0.4)
    for j in (0, 1):
        for v in angles + (0.5, 0.7):
            gam = [0.0, 0.0]
            gam[j] = v
            sc = _hover(base, gamma=gam)
            cases.append(EnvelopeCase(f"gamma_{j + 1} {v:g} rad", "load", v, sc, v < 0.5))
    amps = (4.0,) if quick else (2.0, 3.0, 4.0)
    for channel, sign in (("x", 1), ("y", 1), ("z", 1), ("z", -1)):
        for a in amps:
            sc = _hover(base, gust=(channel, sign * a))
            label = f"gust {'+' if sign > 0 else '-'}{channel} {a:g} N"
            cases.append(EnvelopeCase(label, "gust", sign * a, sc))
    if not quick:
        for key, factor in (
            ("geometry.rope_length", 0.5),
            ("geometry.rope_length", 2.0),
            ("mass.load", 0.5),
            ("mass.load", 3.0),
            ("mass.main_body", 0.8),
            ("mass.main_body", 1.2),
        ):
            sc = dataclasses.replace(base, plant={key: factor})
            cases.append(EnvelopeCase(f"{key} x{factor:g}", "mismatch", factor, sc))
    return cases + margin_cases(base, quick)


def run_case(
    case: EnvelopeCase,
    config: ControllerConfig,
    params,
    design: ControllerDesign,
    thresholds: Thresholds | None = None,
) -> dict:
    """Fly one case; the row of the envelope table, judged by ``thresholds`` (the shipped
    ``params/thresholds.toml`` by default: its ``recovery`` and ``margin_cases``)."""
    th = thresholds or shipped_thresholds()
    try:
        res = run_closed_loop(case.scenario, config, params, design=design)
    except LostControl as exc:
        res = exc.results
    except IncompleteRun:
        raise  # Ctrl-C ends the sweep
    m = res.meta["metrics"]
    a = res.arrays
    t, x, ref = a["t"], a["x"], a["ref"]
    epos = position_error(x, ref)
    gdev = load_angle_deviation(x, res.meta["gamma_eq"]).max(axis=1)
    status = m["status"]
    row = {
        "name": case.name,
        "kind": case.kind,
        "value": case.value,
        "required": case.required,
        "status": status,
        "message": res.meta.get("status_message", ""),
        "max_error": float(epos.max()),
        "max_gamma_dev": float(gdev.max()),
        "saturation_seconds": m["saturation_seconds"],
        "fallbacks": m["qp_fallbacks"],
        "soft_steps": m["qp_soft_steps"],
        "rms_xy": m["rms_xy"],
    }
    ok = status == "completed" and m["no_nan"]
    if case.kind in ("held", "delay", "sine"):
        ok = _judge_margin_case(case, row, m, (t, x, ref), ok, th.margin_cases)
    elif case.kind == "mismatch":
        row["settle_time"] = float("nan")
        c = th.recovery
        ok = ok and m["rms_xy"] <= c.mismatch_rms_xy and m["max_gamma_dev"] <= c.mismatch_gamma_dev
    else:
        ok = _judge_recovery(case, row, t, epos, gdev, ok, th.recovery)
    row["recovered"] = bool(ok)
    return row


def _judge_margin_case(case: EnvelopeCase, row: dict, m: dict, flight, ok, mc: MarginCases) -> bool:
    """Judge a held, delay or sine case (:func:`margin_cases`) against the margin-case
    criteria ``mc``, adding its late yaw error [rad], load swing and tilt-torque ripple to
    ``row``.

    Parameters
    ----------
    m : dict
        The run's metrics.
    flight : (ndarray, ndarray, ndarray)
        Its times (n,) [s], states (n, 20) and references (n, 6).
    ok : bool
        Whether the run completed with finite states.
    mc : MarginCases
        The criteria (:data:`MARGIN_CRITERIA` for the shipped thresholds).

    Returns
    -------
    bool
        Whether the case is recovered.
    """
    t, x, ref = flight
    late = t >= mc.held_settle
    epsi = np.abs(yaw_error(x, ref))
    row["settle_time"] = float("nan")
    row["max_psi_error_late"] = float(epsi[late].max()) if late.any() else float("nan")
    row["max_load_swing"] = m["max_load_swing"]
    row["tilt_torque_hf_rms"] = m["tilt_torque_hf_rms"]
    if case.kind == "held":
        ok = ok and row["max_error"] <= mc.held_max_error
        ok = ok and row["max_psi_error_late"] <= mc.held_psi_error
        ok = ok and m["tilt_torque_hf_rms"] <= mc.held_torque_hf_rms
    elif case.kind == "delay":
        ok = ok and m["rms_xy"] <= mc.delay_rms_xy
    elif abs(case.value) <= SINE_AMPLITUDES[0]:
        ok = ok and m["max_load_swing"] <= mc.sine_swing
    return ok


def _judge_recovery(case: EnvelopeCase, row: dict, t, epos, gdev, ok, c: Recovery) -> bool:
    """Judge a position, load or gust case against the recovery criteria ``c``
    (:data:`CRITERIA` for the shipped thresholds): the position and load
    settle within their times (counted from the gust's end for a gust) and a gust's largest
    error stays bounded; adds the settle times [s] to ``row``.

    Parameters
    ----------
    t, epos, gdev : ndarray
        The run's times (n,) [s], position errors (n,) [m] and load-angle deviations (n,) [rad].
    ok : bool
        Whether the run completed with finite states.

    Returns
    -------
    bool
        Whether the case is recovered.
    """
    t0 = GUST_START + 2 * GUST_RAMP + GUST_HOLD if case.kind == "gust" else 0.0
    ts_pos = settle_time(t, epos, c.position_tol, t0)
    ts_load = settle_time(t, gdev, c.load_tol, t0)
    row["settle_time"] = ts_pos
    row["load_settle_time"] = ts_load
    ok = ok and ts_pos <= c.position_settle and ts_load <= c.load_settle
    if case.kind == "gust":
        ok = ok and row["max_error"] <= c.gust_max_error
    return ok


def roa_grid(
    base: Scenario,
    config,
    params,
    design,
    n_dx: int = 7,
    n_dgamma: int = 5,
    thresholds: Thresholds | None = None,
) -> dict:
    """Recoveries on a grid of (Delta x, Delta gamma_2) over [-1.5, 1.5] m x [-0.7, 0.7] rad
    (at and beyond E's boundary): the sampled region of attraction."""
    dx = np.linspace(-ROA_DX, ROA_DX, n_dx)
    dgamma = np.linspace(-ROA_DGAMMA, ROA_DGAMMA, n_dgamma)
    points = []
    for gx in dx:
        for gg in dgamma:
            case = EnvelopeCase("roa", "position", 0.0, _hover(base, (gx, 0, 0), (0, gg)))
            row = run_case(case, config, params, design, thresholds)
            points.append(
                {
                    "dx": float(gx),
                    "dgamma_2": float(gg),
                    "recovered": row["recovered"],
                    "status": row["status"],
                }
            )
    return {"points": points}


def run_envelope(
    base: Scenario,
    config: ControllerConfig,
    params,
    design: ControllerDesign,
    quick: bool = False,
    progress: bool = False,
    thresholds: Thresholds | None = None,
) -> dict:
    """The whole envelope: the case table, ``all_recovered`` over the required cases (judged by
    ``thresholds``, the shipped ones by default), X_N's half-widths and its (Delta x,
    Delta gamma_2) slice, and the sampled ROA grid."""
    th = thresholds or shipped_thresholds()
    cases = envelope_cases(base, quick)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cases), unit="case", desc="envelope")
    rows = []
    try:
        for case in cases:
            rows.append(run_case(case, config, params, design, th))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    mpc = design_mpc(design)
    iota, _ = design.outer.lpv.weights(np.zeros(2))
    extent = feasible_extent(mpc, iota)
    grid = roa_grid(base, config, params, design, *((5, 3) if quick else (7, 5)), th)
    return {
        "cases": rows,
        "all_recovered": all(r["recovered"] for r in rows if r["required"]),
        "feasible_extent": {
            "dx": float(extent[0]),
            "dy": float(extent[1]),
            "dgamma_1": float(extent[2]),
            "dgamma_2": float(extent[3]),
        },
        "feasible_slice_dx_dgamma_2": feasible_slice(mpc, iota, (0, 3)).tolist(),
        "E": list(config.outer.E),
        "roa": grid,
        "criteria": dataclasses.asdict(th.recovery),
        "margin_criteria": dataclasses.asdict(th.margin_cases),
    }
