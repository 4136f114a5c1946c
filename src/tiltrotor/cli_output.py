"""What the command-line interface (:mod:`tiltrotor.cli`) prints: the text tables and reports
of its commands, built from what the library returns. Each function returns the text one
``print`` writes (lines joined by newlines, no trailing one)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

__all__ = [
    "dumps",
    "json_safe",
    "ENVELOPE_CSV_FIELDS",
    "metrics_table",
    "openloop_table",
    "robustness_text",
    "design_text",
    "envelope_text",
    "write_envelope_csv",
    "identification_text",
    "margins_text",
]


def json_safe(obj):
    """NaN and infinities become null: the output is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def dumps(obj, **kw) -> str:
    """Strict JSON text of ``obj`` (:func:`json_safe`; ``kw`` as :func:`json.dumps`)."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


#: The columns of ``envelope.csv``, one row per case.
ENVELOPE_CSV_FIELDS = (
    "name",
    "kind",
    "value",
    "required",
    "recovered",
    "max_error",
    "settle_time",
    "status",
    "saturation_seconds",
    "fallbacks",
    "soft_steps",
    "max_gamma_dev",
    "rms_xy",
    "message",
)

#: The columns of the `robustness` table.
_ROBUSTNESS_KEYS = (
    "case",
    "stable",
    "rms_xy",
    "rms_z",
    "rms_psi",
    "max_gamma_dev",
    "saturation_seconds",
    "qp_fallbacks",
    "qp_soft_steps",
    "E_violations",
    "V_violations",
)

_DESIGN_OUTER_KEYS = (
    "trace_P",
    "lmi_certificate_margin",
    "spectral_radius_max",
    "terminal_halfspaces",
    "terminal_seconds",
    "terminal_certified",
    "terminal_worst_slack",
    "lmi_seconds",
)
_DESIGN_INNER_KEYS = (
    "h2",
    "h2_bound",
    "hinf",
    "hinf_bound",
    "pole_radius",
    "lmi_seconds",
    "certificate_ok",
)


def _cell(value, number: str) -> str:
    """A float in the format ``number``, anything else as its string right-aligned to the same
    width."""
    width = number.split(".")[0].lstrip(">")
    return f"{value:{number}}" if isinstance(value, float) else f"{value!s:>{width}}"


def metrics_table(metrics: dict) -> str:
    """`run`'s metrics: one ``name value`` line per metric under a header.

    Parameters
    ----------
    metrics : dict
        Metric name -> value (floats in ``.6g``, anything else as its string).
    """
    lines = [f"{'metric':<24} {'value':>14}"]
    lines += [f"{k:<24} {_cell(v, '>14.6g')}" for k, v in metrics.items()]
    return "\n".join(lines)


def openloop_table(t: np.ndarray, X: np.ndarray, swing: float) -> str:
    """`openloop`'s table: the configuration q at about ten of the times.

    Parameters
    ----------
    t : ndarray (n,)
        Times [s].
    X : ndarray (n, 20)
        States; the first 10 columns, q, are printed.
    swing : float
        The initial load swing rate dgamma_1 [rad/s] of the kick.
    """
    from .model.layout import Q_NAMES, Q_SLICE

    lines = [
        f"Open-loop run at the trim inputs, load kicked with dgamma_1 = {swing} rad/s",
        f"{'t [s]':>6} " + " ".join(f"{n:>9}" for n in Q_NAMES),
    ]
    for k in range(0, len(t), max(1, len(t) // 10)):
        lines.append(f"{t[k]:6.2f} " + " ".join(f"{v:9.4f}" for v in X[k, Q_SLICE]))
    lines.append(
        "(no controller: the vehicle drifts away from hover, as an unstable open loop should)"
    )
    return "\n".join(lines)


def robustness_text(rows: list[dict]) -> str:
    """`robustness`'s table: one line per perturbed case (:func:`robustness_table`'s rows)."""
    lines = [" ".join(f"{k:>14}" for k in _ROBUSTNESS_KEYS)]
    lines += [" ".join(_cell(r[k], ">14.4g") for k in _ROBUSTNESS_KEYS) for r in rows]
    return "\n".join(lines)


def sweeps_text(results: list[dict]) -> str:
    """`actuator-sweeps`' table: one line per family, where it stops flying."""
    from .analysis.actuator_sweeps import boundary_table

    rows = boundary_table(results)
    lines = [f"{'family':<12} {'flies to':>14}  lost at"]
    lines += [f"{r['family']:<12} {r['flies to']:>14}  {r['lost at']}" for r in rows]
    return "\n".join(lines)


def design_text(design, summary: dict, cached: bool) -> str:
    """`design`'s summary: the outer tube MPC's certificates and tightened bounds per step, the
    inner loop's norms and bounds.

    Parameters
    ----------
    design : ControllerDesign
        The design (its cache key, and the seconds [s] it took when it was computed).
    summary : dict
        :meth:`ControllerDesign.summary` with :func:`tightened_bounds` (``E_per_step`` (Np, 4),
        ``V_per_step`` (Np, 2)); its ``"inner"`` is the inner loop's summary.
    cached : bool
        Whether the design came from the cache.
    """
    took = "from cache" if cached else f"{design.seconds:.1f} s"
    lines = [f"Design {design.key} ({took})", "Outer tube MPC"]
    lines += [f"  {k:<26} {summary[k]}" for k in _DESIGN_OUTER_KEYS]
    lines.append("  tightened |E| per step (x, y, gamma_1, gamma_2):")
    for i, row in enumerate(summary["E_per_step"]):
        lines.append(f"    i={i}: " + "  ".join(f"{v:8.4f}" for v in row))
    lines.append("  tightened |V| per step (Upsilon_1, Upsilon_2):")
    for i, row in enumerate(summary["V_per_step"]):
        lines.append(f"    i={i}: " + "  ".join(f"{v:8.4f}" for v in row))
    lines.append("Inner mixed H2/Hinf")
    lines += [f"  {k:<26} {summary['inner'][k]}" for k in _DESIGN_INNER_KEYS]
    return "\n".join(lines)


def envelope_text(env: dict, written: list) -> str:
    """`envelope`'s table: per case whether it recovered (``NO``: a required one did not, ``-``:
    an optional one did not), its error [m or rad] and settling time [s], the QP's fallbacks
    and soft steps; then X_N's half-widths, the verdict and the files ``written``."""
    lines = [
        f"{'case':<28} {'kind':<9} {'ok':<4} {'max err':>8} {'settle':>7} {'fb':>4} "
        f"{'soft':>4}  status"
    ]
    for r in env["cases"]:
        mark = "yes" if r["recovered"] else ("NO" if r["required"] else "-")
        lines.append(
            f"{r['name']:<28} {r['kind']:<9} {mark:<4} {r['max_error']:8.3f} "
            f"{r['settle_time']:7.2f} {r['fallbacks']:4d} {r['soft_steps']:4d}  "
            f"{r['status']} {r['message']}"
        )
    fe = env["feasible_extent"]
    lines.append(
        f"X_N half-widths: dx {fe['dx']:.3f} m, dy {fe['dy']:.3f} m, "
        f"dgamma_1 {fe['dgamma_1']:.3f} rad, dgamma_2 {fe['dgamma_2']:.3f} rad"
    )
    lines.append(f"all required cases recovered: {env['all_recovered']}")
    lines.append(f"written: {', '.join(map(str, written))}")
    return "\n".join(lines)


def write_envelope_csv(cases: list[dict], path: str | Path) -> None:
    """``envelope.csv``: the :data:`ENVELOPE_CSV_FIELDS` of each case (JSON-safe values: None
    for NaN), one row per case."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=ENVELOPE_CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(cases)


def identification_text(report: dict) -> str:
    """`identify-w`'s report (:func:`~tiltrotor.analysis.identify.run_identification`): what W
    covers, per component the W before and after, max |w| and p99, the designs tried, the best
    coverage and the file written."""
    from .analysis.identify import ERROR_NAMES

    ident = report["identification"]
    lines = [
        f"W from {ident['n_steps']} outer steps of {len(ident['flights'])} flights, coverage "
        f"{ident['coverage']:g} per component ({100 * ident['joint_coverage']:.2f} % of the steps "
        f"inside on every component; the configured W: {100 * ident['shipped_inside']:.2f} %)",
        f"{'component':<10} {'W before':>9} {'W':>9} {'max |w|':>9} {'p99':>9} {'in before':>9}",
    ]
    for j, name in enumerate(ERROR_NAMES):
        c = ident["per_component"][name]
        lines.append(
            f"{name:<10} {ident['shipped_W'][j]:9.4g} {ident['W'][j]:9.4g} {c['max']:9.4g} "
            f"{c['p99']:9.4g} {100 * c['inside_shipped']:8.1f}%"
        )
    for row in report.get("designs", []):
        lines += _design_row_text(row)
    if "best_coverage" in report:
        lines.append(_best_coverage_text(report["best_coverage"]))
    if "written" in report:
        lines.append(f"written: {report['written']} (and {report['written']}.json)")
    return "\n".join(lines)


def _design_row_text(row: dict) -> list[str]:
    """The lines of one design tried (a row of :func:`design_with`)."""
    what = (
        f"designed ({row['terminal_halfspaces']} terminal half-spaces)"
        if row["designed"]
        else f"no design: {row['message']}"
    )
    lines = [f"tube design with {row['scale']:g} x W: {what}"]
    if "tightening" in row:
        t = row["tightening"]
        left = ", ".join(f"{v:.3g}" for v in (*t["E_left"], *t["V_left"]))
        note = " (empty: no tube MPC with these gains)" if t["empty"] else ""
        lines.append(f"  E and V left by the tightening [x, y, g1, g2 | V1, V2]: {left}{note}")
    return lines


def _best_coverage_text(b: dict) -> str:
    """The line of :func:`best_coverage`'s result."""
    if b["coverage"] is None:
        return f"no quantile from {b['upper']:g} up has a W that designs"
    above = f"; {b['upper']:.4g} does not" if b["upper"] is not None else ""
    return (
        f"largest per-component quantile whose W designs: {b['coverage']:.4g} "
        f"({100 * b['joint_coverage']:.1f} % of the steps inside on every component){above}"
    )


def margins_text(res: dict) -> str:
    """`margins`' table (:func:`~tiltrotor.analysis.margins.run_margins`): per operating point
    the closed-loop spectral radius, the sensor delay margin [ms] and per plant input the disk
    margin [dB/deg] and delay margin [ms]; the margins by state group at hover, the targets
    and the verdict; for an actuated vehicle what its linearisation leaves out."""
    from .analysis.margins import INPUT_NAMES

    short = {
        "tau_alpha_R": "tau_R",
        "tau_alpha_L": "tau_L",
        "alpha_c_R": "a_c_R",
        "alpha_c_L": "a_c_L",
    }
    names = list(res["points"][0]["loops"]) if res["points"] else list(INPUT_NAMES)
    head = " ".join(f"{short.get(n, n) + ' dB/deg/ms':>17}" for n in names)
    lines = [f"{'operating point':<30} {'rho':>6} {'sensor ms':>9} {head}  ok"]
    for r in res["points"]:
        loops = " ".join(
            f"{v['gain_db']:5.1f}/{v['phase_deg']:4.0f}/{v['delay_margin'] * 1e3:5.1f}"
            for v in r["loops"].values()
        )
        mark = "yes" if r["meets_targets"] else "NO"
        lines.append(
            f"{r['point']['name']:<30} {r['spectral_radius']:6.3f} "
            f"{r['sensor_delay_margin'] * 1e3:9.1f} {loops}  {mark}"
        )
    for r in res["points"]:
        groups = r.get("sensor_delay_margin_by_group")
        if groups:
            parts = ", ".join(f"{g} {v * 1e3:.0f}" for g, v in groups.items())
            lines.append(
                f"{r['point']['name']}: sensor delay margin [ms] with one group delayed: {parts}"
            )
    t = res["targets"]
    lines.append(
        f"targets: delay margin >= {t['delay_margin'] * 1e3:g} ms; disk margins loop at a time >= "
        f"{t['hover_gain_db']:g} dB / {t['hover_phase_deg']:g} deg at hover, {t['gain_db']:g} dB"
        f" / {t['phase_deg']:g} deg elsewhere; rho: closed-loop spectral radius per outer period"
    )
    notes = {r["linearization"] for r in res["points"] if "linearization" in r}
    lines.extend(f"plant: {n}" for n in sorted(notes))
    lines.append(f"all points meet the targets: {res['all_meet_targets']}")
    return "\n".join(lines)
