"""Issue 19: one module for the criteria and the metrics (tiltrotor.sim.criteria), used by the
report, the envelope, robustness and campaigns, importing no controller."""

import ast
import math
from pathlib import Path

import numpy as np
import pytest

import tiltrotor.sim.criteria as criteria
from tiltrotor.sim.criteria import (
    ACCEPTANCE,
    CRITERIA,
    MARGIN_CRITERIA,
    METRIC_UNITS,
    PERTURBED_RELAX,
    TRACKING_BOUNDS,
    acceptance,
    load_angle_deviation,
    position_error,
    recovery_metrics,
    run_metrics,
    settle_time,
    within_bounds,
)

SIM = Path(criteria.__file__).parent


def _imports(path: Path) -> set[str]:
    """The modules a source file imports, relative ones resolved against tiltrotor.sim."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = "tiltrotor.sim".split(".")[: max(0, 2 - node.level + 1)] if node.level else []
            out.add(".".join([*base, node.module or ""]).strip("."))
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_the_tables_keep_their_values():
    """The numbers of the report, the envelope and robustness, unchanged by the move."""
    assert ACCEPTANCE == {
        "rms_xy": (0.15, "m"),
        "rms_z": (0.05, "m"),
        "rms_psi": (0.05, "rad"),
        "max_gamma_dev": (0.3, "rad"),
        "E_violations": (0, "outer steps"),
        "V_violations": (0, "outer steps"),
        "qp_fallbacks": (0, "outer steps"),
    }
    assert TRACKING_BOUNDS == {"rms_xy": 0.15, "rms_z": 0.05, "rms_psi": 0.05, "max_gamma_dev": 0.3}
    assert PERTURBED_RELAX == 2.0
    assert CRITERIA == {
        "position_tol": 0.05,
        "position_settle": 8.0,
        "load_tol": 0.05,
        "load_settle": 12.0,
        "gust_max_error": 0.5,
        "mismatch_rms_xy": 0.15,
        "mismatch_gamma_dev": 0.3,
    }
    assert MARGIN_CRITERIA == {
        "held_max_error": 0.5,
        "held_psi_error": 0.2,
        "held_settle": 5.0,
        "held_torque_hf_rms": 5e-3,
        "delay_rms_xy": 0.08,
        "sine_swing": 0.5,
    }
    assert METRIC_UNITS["rms_xy"] == "m" and METRIC_UNITS["position_settle_s"] == "s"


def test_every_user_reads_the_one_table():
    from tiltrotor.plots import report
    from tiltrotor.sim import envelope, results, robustness

    assert envelope.CRITERIA is CRITERIA and envelope.MARGIN_CRITERIA is MARGIN_CRITERIA
    assert robustness.BOUNDS is TRACKING_BOUNDS and robustness.within_bounds is within_bounds
    assert report.ACCEPTANCE is ACCEPTANCE
    assert results.high_frequency_rms is criteria.high_frequency_rms
    # no copy of a table or of a metric left behind in the users' sources
    for path in (SIM / "envelope.py", SIM / "campaign.py", SIM / "robustness.py"):
        text = path.read_text()
        for copy in ('"position_tol": 0.05', '"rms_xy": 0.15', "np.linalg.norm(x[:, 0:3]"):
            assert copy not in text, (path.name, copy)
    assert '"rms_xy": (0.15' not in (SIM.parent / "plots" / "report.py").read_text()


def test_metrics_import_no_controller_and_results_no_plots():
    mods = _imports(SIM / "criteria.py")
    assert not any(m.startswith(("tiltrotor.control", "tiltrotor.plots")) for m in mods), mods
    mods = _imports(SIM / "results.py")  # (from_arrays's defaults load a controller design)
    assert "tiltrotor.control.outer_model" not in mods, mods
    assert not any(m.startswith("tiltrotor.plots") for m in mods), mods
    from tiltrotor.sim.results import Results

    assert not hasattr(Results, "plot")  # sim does not import plots: plot_all(results, dir)


def test_series_and_settle_time():
    t = np.arange(11) * 0.1
    x = np.zeros((11, 20))
    ref = np.zeros((11, 6))
    x[:, 0], x[:, 1], x[:, 2] = 3.0, 4.0, 12.0
    np.testing.assert_allclose(position_error(x, ref), 13.0)
    x[:, 8:10] = [0.1, -0.3]
    np.testing.assert_allclose(load_angle_deviation(x, [0.0, -0.1]), [[0.1, 0.2]] * 11)
    err = np.array([1, 1, 1, 0, 0, 1, 0, 0, 0, 0, 0], dtype=float)
    assert settle_time(t, err, 0.5) == pytest.approx(0.6)  # from t[6] on
    assert settle_time(t, err, 0.5, t0=0.45) == pytest.approx(0.15)
    assert settle_time(t, err, 0.5, t0=0.55) == 0.0  # nothing above after t0
    assert settle_time(t, np.zeros(11), 0.5) == 0.0
    assert settle_time(t, np.ones(11), 0.5) == math.inf


def _flight(n=401, dt=0.003):
    """A synthetic hover flight: arrays and metadata as a results file holds them."""
    t = np.arange(n) * dt
    x = np.zeros((n, 20))
    x[:, 0] = 0.1 * np.sin(t)
    x[:, 8] = 0.02 + 0.01 * np.cos(3 * t)
    u = np.full((n, 4), 5.0)
    u[:, 2:] = 0.01
    arrays = {
        "t": t,
        "x": x,
        "u": u,
        "ref": np.zeros((n, 6)),
        "saturated": np.zeros(n, bool),
        "t_inner": np.full(n - 1, 1e-5),
        "t_outer": np.full(10, 1e-3),
        "outer_error": np.zeros((10, 10)),
        "outer_delta_upsilon": np.zeros((10, 2)),
        "outer_status": np.ones(10, np.int32),
        "outer_fallback": np.zeros(10, np.int32),
    }
    meta = {
        "status": "completed",
        "gamma_eq": [0.02, 0.0],
        "trim": {"phi": 0.0, "theta": 0.0},
        "plant_parameters": {"geometry": {"rope_length": 1.0}},
        "E": [1.0, 1.0, 0.5, 0.5],
        "V": [7.0, 7.0],
        "thrust_limits": [0.0, 15.0],
        "tilt_torque_max": 1.0,
    }
    return arrays, meta


def test_run_metrics_of_a_synthetic_flight():
    arrays, meta = _flight()
    m = run_metrics(arrays, meta)
    ex = arrays["x"][:, 0]
    assert m["rms_xy"] == pytest.approx(np.sqrt(np.mean(ex**2)))
    assert m["max_gamma_dev"] == pytest.approx(0.01)
    assert m["max_load_swing"] == pytest.approx(m["max_gamma_dev"], abs=1e-12)  # level body
    assert m["qp_optimal"] == 10 and m["qp_fallbacks"] == 0 and m["no_nan"] is True
    assert m["E_violations"] == 0 and m["saturation_seconds"] == 0.0
    assert set(m) - {"status", "qp_optimal", "qp_steps", "qp_active_fraction", "no_nan"} <= set(
        METRIC_UNITS
    ) | {"real_time_factor"}
    assert within_bounds(m) and within_bounds(m, PERTURBED_RELAX)
    rows = acceptance(m, "completed")
    assert [r[0] for r in rows] == [*ACCEPTANCE, "no_nan", "status"] and all(r[-1] for r in rows)
    assert not acceptance(m, "diverged")[-1][-1]
    worse = dict(m, rms_z=0.08)
    assert not within_bounds(worse) and within_bounds(worse, PERTURBED_RELAX)


def test_recovery_metrics_of_a_synthetic_flight():
    arrays, meta = _flight()
    r = recovery_metrics(arrays, meta)
    assert r["max_position_error"] == pytest.approx(np.abs(arrays["x"][:, 0]).max())
    assert r["load_settle_s"] == 0.0  # |gamma - gamma_eq| <= 0.01 < 0.05 throughout
    assert r["position_settle_s"] > 0.0  # 0.1 sin(t) crosses 0.05 m at t = pi/6
    assert recovery_metrics(arrays, dict(meta, status="diverged"))["load_settle_s"] == math.inf
