"""The campaign's tables: the summary per controller, the side-by-side comparison and the
markdown they print as."""

from __future__ import annotations

import math

import numpy as np

from .._stats import clopper_pearson
from ..sim.criteria import CHANCE_CONSTRAINTS

# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------

#: Metrics of the summary table, with their percentiles (5, 50, 95).
SUMMARY_METRICS = ("rms_xy", "max_gamma_dev", "max_tilt", "saturation_seconds")


def summary_table(df):
    """Per controller: ``runs`` (a count), ``completed_fraction`` and ``success_fraction`` (of
    the runs), and the 5/50/95th percentiles of :data:`SUMMARY_METRICS` over the completed
    runs."""
    import pandas as pd

    rows = []
    for name, g in df.groupby("controller", sort=False):
        done = g[g["status"] == "completed"]
        row = {
            "controller": name,
            "runs": len(g),
            "completed_fraction": float((g["status"] == "completed").mean()),
            "success_fraction": float(g["success"].mean()),
        }
        for m in SUMMARY_METRICS:
            for q in (5, 50, 95):
                row[f"{m}_p{q}"] = float(np.percentile(done[m], q)) if len(done) else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def compare_table(df):
    """The side-by-side comparison of ``tiltrotor compare``, one row per controller.

    Counts are named as counts, fractions as fractions: ``runs``; ``flown_runs`` the runs that
    flew (completed or stopped; not invalid or failed to start); ``diverged_runs``;
    ``success_fraction`` of the runs; ``E_violation_run_fraction`` /
    ``V_violation_run_fraction`` the fractions of the flown runs with at least one outer step
    outside E / V (``*_violations_per_run`` the mean count per flown run), and
    ``infeasible_qp_run_fraction`` of those whose QP was infeasible at least once (a fallback
    or the soft problem, so a baseline without a QP has 0); rms_xy [m] and the load swing
    [rad] are the median and 95th percentile over the completed runs; compute time is the
    median over runs of each run's median outer step [us].
    """
    import pandas as pd

    rows = []
    for name, g in df.groupby("controller", sort=False):
        done = g[g["status"] == "completed"]
        flown = g[np.isfinite(g["E_violations"])]  # completed or stopped; not invalid or error

        def frac(values) -> float:
            return float(values.mean()) if len(values) else math.nan

        def pct(col, q, d=done):
            return float(np.percentile(d[col], q)) if len(d) else math.nan

        def infeasible(d):
            """Infeasible QPs per run: fallbacks and soft-problem steps (columns a store of
            an older version may lack)."""
            cols = [c for c in ("qp_fallbacks", "qp_soft_steps") if c in d]
            return d[cols].sum(axis=1) if cols else pd.Series(0, index=d.index)

        rows.append(
            {
                "controller": name,
                "runs": len(g),
                "flown_runs": len(flown),
                "success_fraction": float(g["success"].mean()),
                "diverged_runs": int((g["status"] == "diverged").sum()),
                "E_violation_run_fraction": frac(flown["E_violations"] > 0),
                "E_violations_per_run": frac(flown["E_violations"]),
                "V_violation_run_fraction": frac(flown["V_violations"] > 0),
                "V_violations_per_run": frac(flown["V_violations"]),
                "infeasible_qp_run_fraction": frac(infeasible(flown) > 0),
                "rms_xy_median": pct("rms_xy", 50),
                "rms_xy_p95": pct("rms_xy", 95),
                "max_load_swing_median": pct("max_load_swing", 50),
                "max_load_swing_p95": pct("max_load_swing", 95),
                "saturation_seconds_mean": float(done["saturation_seconds"].mean())
                if len(done)
                else math.nan,
                "outer_step_us_median": float(g["outer_step_us_median"].median()),
                **_pooled_chance(flown),
            }
        )
    return pd.DataFrame(rows)


def _pooled_steps(d, constraint: str) -> tuple[int, int]:
    """(violating steps, steps) of one chance constraint pooled over the runs ``d`` that judge it
    (a column a store of an older version lacks counts none)."""
    col = f"step_violations_{constraint}"
    if col not in d or "chance_steps" not in d:
        return 0, 0
    ok = np.isfinite(d[col]) & np.isfinite(d["chance_steps"])
    return int(d.loc[ok, col].sum()), int(d.loc[ok, "chance_steps"].sum())


def _pooled_chance(flown) -> dict:
    """The compare table's chance-constraint columns: the worst constraint's per-step violation
    frequency pooled over the flown runs, with its 95 % Clopper-Pearson interval, the infeasible
    QPs per run (the hard problem without its rate rows: solved soft or fallen back), the
    stochastic tube's recovery-initialisation fallbacks per run, the conservatism (median
    tightened fractions of E and V) and the input effort (median rms Delta Upsilon)."""
    pooled = [_pooled_steps(flown, c) for c in CHANCE_CONSTRAINTS]
    k, n = max(pooled, key=lambda kn: kn[0] / kn[1] if kn[1] else -1.0)
    lo, hi = clopper_pearson(k, n)
    cols = [c for c in ("qp_fallbacks", "qp_soft_steps") if c in flown]
    per_run = flown[cols].sum(axis=1).mean() if cols and len(flown) else math.nan

    def median(col):
        return float(flown[col].median()) if col in flown and len(flown) else math.nan

    return {
        "step_violation_frequency_max": k / n if n else math.nan,
        "step_violation_ci_low": lo,
        "step_violation_ci_high": hi,
        "infeasible_qps_per_run": float(per_run),
        # the stochastic tube's steps planned from z (the QP from the error infeasible)
        "recoveries_per_run": float(flown["qp_recoveries"].mean())
        if "qp_recoveries" in flown and len(flown)
        else math.nan,
        "tightened_E_fraction": median("tightened_E_fraction"),
        "tightened_V_fraction": median("tightened_V_fraction"),
        # the input effort: the median flight's rms Delta Upsilon [N]
        "rms_delta_upsilon_median": median("rms_delta_upsilon"),
    }


def chance_table(df):
    """Per controller and chance constraint (:data:`~tiltrotor.sim.criteria.CHANCE_CONSTRAINTS`):
    the outer steps pooled over the flown runs, the violating ones, their frequency and its 95 %
    Clopper-Pearson interval (the steps of a flight are correlated, so the interval is narrower
    than one over independent flights would be), and the fraction of runs with any violation."""
    import pandas as pd

    rows = []
    for name, g in df.groupby("controller", sort=False):
        flown = g[np.isfinite(g["E_violations"])]
        for c in CHANCE_CONSTRAINTS:
            k, n = _pooled_steps(flown, c)
            lo, hi = clopper_pearson(k, n)
            col = f"step_violations_{c}"
            runs = float((flown[col] > 0).mean()) if col in flown and len(flown) else math.nan
            rows.append(
                {
                    "controller": name,
                    "constraint": c,
                    "steps": n,
                    "violations": k,
                    "frequency": k / n if n else math.nan,
                    "ci_low": lo,
                    "ci_high": hi,
                    "run_fraction": runs,
                }
            )
    return pd.DataFrame(rows)


def consistency_table(df, thresholds=None):
    """Per controller whose runs logged an estimator's NEES (:func:`~tiltrotor.sim.criteria.
    estimation_metrics`; an empty table if none did): the flights, the samples pooled over them
    (``nees_samples``), the pooled fraction inside the chi-square interval (each flight's
    ``nees_state_inside`` weighted by its samples), the least and the median flight's fraction,
    the mean NEES over every sample, and whether the pooled fraction meets
    ``consistency.inside_fraction`` of ``thresholds`` (the shipped ones by default)."""
    import pandas as pd

    from ..sim.thresholds import shipped_thresholds

    target = (thresholds or shipped_thresholds()).consistency.inside_fraction
    rows = []
    if "nees_samples" not in df:
        return pd.DataFrame(rows)
    for name, g in df.groupby("controller", sort=False):
        g = g[(g["nees_samples"] > 0) & np.isfinite(g["nees_state_inside"])]
        if not len(g):
            continue
        n = g["nees_samples"].to_numpy(dtype=float)
        inside = float(np.sum(g["nees_state_inside"].to_numpy(dtype=float) * n) / n.sum())
        rows.append(
            {
                "controller": name,
                "flights": len(g),
                "samples": int(n.sum()),
                "inside_fraction": inside,
                "least_flight": float(g["nees_state_inside"].min()),
                "median_flight": float(g["nees_state_inside"].median()),
                "nees_mean": float(
                    np.sum(g["nees_state_mean"].to_numpy(dtype=float) * n) / n.sum()
                ),
                "target": target,
                "meets": inside >= target,
            }
        )
    return pd.DataFrame(rows)


def markdown_table(table) -> str:
    """A pandas table as GitHub markdown (no extra dependency), numbers to 4 significant
    digits."""
    cols = list(table.columns)

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in table.iterrows():
        lines.append("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def grid_success(df, grid: dict, controller: str):
    """The success rate per cell of the first two grid axes (averaged over the draws and any
    further axes); a one-axis grid is one row. Returns ``(x_path, xs, y_path, ys, rate)`` with
    ``rate`` of shape (len(ys), len(xs)), NaN where no run is stored."""
    axes = list(grid.items())
    shape = [len(v) for _, v in axes]
    (px, xs) = axes[0]
    (py, ys) = axes[1] if len(axes) > 1 else ("", [0.0])
    total = np.zeros((len(ys), len(xs)))
    count = np.zeros((len(ys), len(xs)))
    g = df[df["controller"] == controller]
    for gp, ok in zip(g["grid_point"], g["success"], strict=True):
        idx = np.unravel_index(int(gp), shape)
        i, j = idx[0], idx[1] if len(idx) > 1 else 0
        total[j, i] += float(ok)
        count[j, i] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(count > 0, total / count, np.nan)
    return px, list(xs), py, list(ys), rate
