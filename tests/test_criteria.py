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
        "qp_soft_steps": (0, "outer steps"),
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
    from tiltrotor.analysis import envelope, robustness
    from tiltrotor.plots import report
    from tiltrotor.sim import results

    assert envelope.CRITERIA is CRITERIA and envelope.MARGIN_CRITERIA is MARGIN_CRITERIA
    assert robustness.BOUNDS is TRACKING_BOUNDS and robustness.within_bounds is within_bounds
    assert report.ACCEPTANCE is ACCEPTANCE
    assert results.high_frequency_rms is criteria.high_frequency_rms
    # no copy of a table or of a metric left behind in the users' sources
    users = [SIM.parent / "analysis" / "envelope.py", SIM.parent / "analysis" / "robustness.py"]
    for path in users + sorted((SIM.parent / "campaign").glob("*.py")):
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
        "outer_demand": np.zeros((10, 2)),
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


def test_servo_metrics_read_the_torques_the_servos_exerted():
    """With actuator dynamics the servo metrics (content above 5 Hz, largest torque, torque at
    its limit) read the logged ``effort``'s torques [N m], not the inputs: a position servo's
    u[2:4] are angles [rad] (a 10 Hz chatter in the command, none in the torque, and a command
    angle above tilt_torque_max). Without ``effort`` they read the inputs, the paper's torques."""
    arrays, meta = _flight()
    t = arrays["t"]
    chatter = 0.01 * np.sin(2 * np.pi * 10.0 * t)
    torque = dict(arrays, u=arrays["u"].copy())
    torque["u"][:, 2] += chatter
    assert run_metrics(torque, meta)["tilt_torque_hf_rms"] == pytest.approx(
        0.01 / np.sqrt(2), rel=0.02
    )
    angles = dict(torque, u=torque["u"].copy())
    angles["u"][:, 3] = 1.5  # [rad]: past tilt_torque_max = 1 if read as a torque
    effort = np.zeros((t.size, 4))
    effort[:, 2:] = 0.2  # held torques [N m]
    angles["effort"] = effort
    m = run_metrics(angles, meta)
    assert m["tilt_torque_hf_rms"] < 1e-6 and m["max_abs_tilt_torque"] == pytest.approx(0.2)
    assert m["saturation_seconds"] == 0.0
    del angles["effort"]
    assert run_metrics(angles, meta)["saturation_seconds"] > 0.0  # the angle read as a torque


def test_recovery_metrics_of_a_synthetic_flight():
    arrays, meta = _flight()
    r = recovery_metrics(arrays, meta)
    assert r["max_position_error"] == pytest.approx(np.abs(arrays["x"][:, 0]).max())
    assert r["load_settle_s"] == 0.0  # |gamma - gamma_eq| <= 0.01 < 0.05 throughout
    assert r["position_settle_s"] > 0.0  # 0.1 sin(t) crosses 0.05 m at t = pi/6
    assert recovery_metrics(arrays, dict(meta, status="diverged"))["load_settle_s"] == math.inf


def _tube_logs(n=40, horizon=3, seed=0):
    """Synthetic outer logs with a known residual and known tubes."""
    rng = np.random.default_rng(seed)
    e = rng.normal(0, 0.05, (n, 10))
    w_true = rng.normal(0, 0.02, (n - 1, 10))
    pred = np.zeros((n, 10))
    pred[:-1] = e[1:] - w_true  # so that e_{k+1} - pred_k = w_true_k
    x_nom = np.zeros((n, horizon + 1, 10))
    tE = np.zeros((n, horizon + 1, 4))
    E = np.array([1.0, 1.0, 0.5, 0.5])
    for i in range(horizon + 1):
        tE[:, i] = E - 0.03 * i  # R_i half-widths 0.03 i on the E components
    return (
        {
            "outer_error_measured": e,
            "outer_prediction": pred,
            "outer_x_nom": x_nom,
            "outer_tight_E": tE,
        },
        w_true,
        E,
    )


def test_tube_residuals_and_w_in_W_are_exact():
    from tiltrotor.sim.criteria import tube_metrics, tube_residuals

    logs, w_true, E = _tube_logs()
    np.testing.assert_allclose(tube_residuals(logs), w_true, atol=1e-15)
    W = np.full(10, 0.025)
    meta = {"E": E, "V": [5.0, 5.0], "controller_config": {"outer": {"W": W, "Ts": 0.12}}}
    m = tube_metrics({**logs, "outer_demand": np.zeros((40, 2))}, meta)
    inside = (np.abs(w_true) <= W).all(axis=1)
    assert m["w_in_W_fraction"] == pytest.approx(inside.mean())
    assert m["w_in_W_worst"] == pytest.approx((np.abs(w_true) <= W).mean(axis=0).min())
    assert tube_residuals({}).shape == (0, 10)  # a plug-in without the logs


def test_tube_containment_compares_each_plan_with_what_came():
    from tiltrotor.sim.criteria import tube_containment

    logs, _, E = _tube_logs(n=6, horizon=2)
    e = np.zeros((6, 10))
    e[3, 0] = 0.05  # 0.05 m off at step 3: outside R_1 (0.03), inside R_2 (0.06)
    logs["outer_error_measured"] = e
    inside = tube_containment(logs, 0, E)
    assert inside.shape == (6, 2)
    assert not inside[2, 0] and inside[1, 1]  # plan 2 at i = 1; plan 1 at i = 2
    assert inside[[0, 3, 4, 5], 0].all()
    # with the one-step delay the plan's first state predicts the next measurement
    delayed = tube_containment(logs, 1, E)
    assert not delayed[1, 0] and delayed[0, 1]


def test_a_plug_in_without_logs_is_judged_on_the_plant_state():
    """No error state, no demand logged (a user's controller): E from the plant's heading-frame
    position error, V unknown (NaN), not 0."""
    from tiltrotor.sim.criteria import tube_metrics

    arrays, meta = _flight()
    for k in [k for k in arrays if k.startswith("outer_")]:
        del arrays[k]
    yaw = np.pi / 4
    arrays["x"][:, 5] = yaw
    arrays["x"][:, 0] = 1.2  # 1.2 m along x: 0.85 m along the nose and -0.85 m sideways
    m = tube_metrics(arrays, {**meta, "controller_config": {"outer": {"Ts": meta_ts(arrays)}}})
    assert m["E_violations"] == 0 and math.isnan(m["V_violations"])
    arrays["x"][:, 0] = 1.5  # 1.06 m along the nose: outside E_x = 1 m at every outer step
    m = tube_metrics(arrays, {**meta, "controller_config": {"outer": {"Ts": meta_ts(arrays)}}})
    assert m["E_violations"] > 0 and m["time_outside_E"] == pytest.approx(
        m["E_violations"] * meta_ts(arrays)
    )


def meta_ts(arrays) -> float:
    """An outer period of 10 inner steps of the synthetic flight."""
    return 10 * float(arrays["t"][1] - arrays["t"][0])


def test_E_is_judged_on_the_measured_error_and_V_on_the_demand():
    from tiltrotor.sim.criteria import tube_metrics

    E, V = np.array([1.0, 1.0, 0.5, 0.5]), np.array([5.0, 5.0])
    meas = np.zeros((10, 10))
    meas[2, 1] = 1.2  # measured y error outside E at one step
    pred = np.zeros((10, 10))
    pred[5, 2] = 0.6  # the predicted error outside at another
    demand = np.zeros((10, 2))
    demand[[1, 7], 0] = 6.0
    logs = {"outer_error_measured": meas, "outer_error": pred, "outer_demand": demand}
    m = tube_metrics(logs, {"E": E, "V": V, "controller_config": {"outer": {"Ts": 0.12}}})
    assert m["E_violations"] == 1 and m["time_outside_E"] == pytest.approx(0.12)
    assert m["E_violations_predicted"] == 1
    assert m["V_violations"] == 2
