"""Sensors as scenario tables and the EKF from the plant's own CasADi model (issue 32)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from tiltrotor._config import ConfigError, from_table
from tiltrotor.interfaces import check_estimator
from tiltrotor.model.dynamics import pack_parameters
from tiltrotor.model.estimation import MEASUREMENTS, NE, predict_function, update_function
from tiltrotor.model.layout import NX, POSITION
from tiltrotor.model.params import load_parameters
from tiltrotor.model.plant import load_plant
from tiltrotor.scenario import load_scenario
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.scenario.sensors import PositionFix, sensor_profiles
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.estimator import ExtendedKalmanFilter
from tiltrotor.sim.instruments import SensorSuite

TS = 0.012
P = pack_parameters(load_parameters())


def _scenario(duration=1.0, seed=0, **estimator) -> Scenario:
    d = load_scenario().to_dict()
    d["simulation"].update(duration=duration, seed=seed)
    sensor = estimator.pop("sensor", [])
    d["estimator"] = {"type": "ekf", "sensors": "mocap-lab", **estimator}
    d["sensor"] = sensor
    return from_table(Scenario, d)


def _fix(**kw) -> PositionFix:
    row = dict(type="position", source="gnss", rate_hz=10.0, delay_ms=110.0)
    row.update(noise=[1.0, 1.0, 2.0], velocity_noise=0.3)
    return from_table(PositionFix, row | kw)


# ------------------------------------------------------------------------- scenario tables


def test_the_shipped_profiles_load_and_a_row_replaces_its_type():
    profiles = sensor_profiles()
    assert {"mocap-lab", "rtk-outdoor", "gnss-outdoor"} <= set(profiles)
    for rows in profiles.values():
        assert [r.type for r in rows].count("imu") == 1
    load = dict(type="load", rate_hz=100.0, resolution=0.005)
    sc = _scenario(sensor=[dict(type="tilt", rate_hz=50.0, resolution=0.01), load])
    rows = sc.sensors()
    assert [r.type for r in rows] == ["imu", "position", "attitude", "tilt", "load"]
    assert rows[3].resolution == 0.01  # the scenario's, in the profile's place
    assert from_table(Scenario, sc.to_dict()) == sc  # the profile stays a name


@pytest.mark.parametrize(
    "change, message",
    [
        ({"estimator": {"type": "none", "sensors": "mocap-lab"}}, "need an estimator"),
        ({"estimator": {"type": "ekf"}}, "needs an IMU"),
        ({"estimator": {"type": "ekf", "sensors": "lab"}}, "no shipped profile 'lab'"),
        ({"estimator": {"type": "ekf", "sensors": "mocap-lab"}, "sensor": [{"type": "x"}]}, "type"),
    ],
)
def test_bad_sensor_tables_are_refused_with_one_line(change, message):
    d = load_scenario().to_dict() | change
    with pytest.raises(ConfigError, match=message):
        from_table(Scenario, d)


def test_two_rows_of_one_type_are_refused():
    tilt = dict(type="tilt", rate_hz=50.0, resolution=0.01)
    with pytest.raises(ConfigError, match=r"sensor\[1\].type: a second 'tilt'"):
        _scenario(sensor=[tilt, tilt])


def test_an_outage_must_end_after_it_starts():
    with pytest.raises(ConfigError, match=r"outages\[0\]"):
        _fix(outages=[[2.0, 1.0]])


# ------------------------------------------------------------------------- sensors in flight


def _readings(rows, seed, n=200, x=None):
    suite = SensorSuite(rows, n, TS, np.random.SeedSequence(seed), P)
    x = load_plant().trim().x if x is None else x
    suite.reset(x)
    u = load_plant().trim().u
    return suite, [suite.read(k, x, u, np.zeros(6)) for k in range(n)]


def _flat(readings):
    return np.concatenate([np.concatenate([r.value, [r.time]]) for step in readings for r in step])


def test_sensor_draws_are_seeded_and_a_new_sensor_leaves_the_others_alone():
    fix = _fix(dropout=0.1, glitch_probability=0.05, glitch_velocity=5.0)
    tilt = sensor_profiles()["mocap-lab"][3]
    _, a = _readings((fix,), 3)
    _, b = _readings((fix,), 3)
    _, c = _readings((fix,), 4)
    _, d = _readings((fix, tilt), 3)
    assert np.array_equal(_flat(a), _flat(b))
    assert not np.array_equal(_flat(a), _flat(c))
    only_fix = [[r for r in step if r.kind in ("position", "velocity")] for step in d]
    assert np.array_equal(_flat(a), _flat(only_fix))


def test_a_position_fix_arrives_late_at_its_rate_and_an_outage_is_silent():
    fix = _fix(outages=[[0.5, 1.5]])
    _, steps = _readings((fix,), 0, n=250)
    times = [(k * TS, r.time) for k, step in enumerate(steps) for r in step if r.kind == "position"]
    sampled = np.array([s for _, s in times])
    ages = np.array([t - s for t, s in times])
    assert np.all(ages >= 0.110 - 1e-12) and np.all(ages[1:] < 0.110 + TS)  # [0]: from rest
    assert np.allclose(np.diff(sampled[sampled < 0.5]), 0.1)  # 10 Hz
    assert not np.any((sampled >= 0.5) & (sampled < 1.5))
    assert times[0][1] < 0  # at t = 0 the newest sample taken before it (at rest) is there


def test_glitches_jump_the_velocity_by_their_size():
    fix = _fix(glitch_probability=0.5, glitch_velocity=5.0, velocity_noise=1e-9)
    _, steps = _readings((fix,), 1, n=400)
    speeds = np.array([np.linalg.norm(r.value) for s in steps for r in s if r.kind == "velocity"])
    glitched = speeds > 1.0
    assert 0.3 < glitched.mean() < 0.7 and np.allclose(speeds[glitched], 5.0)


def test_the_imu_at_rest_reads_gravity_and_a_small_range_is_clipped_and_counted():
    imu = sensor_profiles()["mocap-lab"][0]
    suite, steps = _readings((imu,), 0)
    accel = np.array([s[0].value[3:] for s in steps])
    assert np.linalg.norm(accel.mean(axis=0)) == pytest.approx(9.81, abs=0.5)
    assert suite.counters()["imu_saturated_readings"] == 0
    clipped = from_table(type(imu), imu.__dict__ | {"accel_range": 5.0})
    suite, steps = _readings((clipped,), 0)
    assert suite.counters()["imu_saturated_readings"] == len(steps)
    assert np.abs(np.array([s[0].value[3:] for s in steps])).max() == 5.0


# ------------------------------------------------------------------------- the EKF functions


def test_the_joseph_update_is_the_kalman_update_and_keeps_p_symmetric_positive():
    rng = np.random.default_rng(0)
    xe = np.zeros(NE)
    xe[:NX] = load_plant().trim().x
    A = rng.standard_normal((NE, NE))
    Pm = A @ A.T / NE + 1e-3 * np.eye(NE)
    y, r, tau = np.array([0.1, -0.2, 0.3]), np.array([1e-2, 2e-2, 3e-2]), 0.004
    xn, Pn, nu, nis = (
        np.asarray(v)
        for v in update_function("position")(xe, Pm, y, r, np.zeros(4), P, tau, np.zeros((3, NE)))
    )
    H = np.zeros((3, NE))
    H[:, POSITION] = np.eye(3)
    H[:, NX // 2 + POSITION.start : NX // 2 + POSITION.stop] = tau * np.eye(3)
    S = H @ Pm @ H.T + np.diag(r)
    K = Pm @ H.T @ np.linalg.inv(S)
    innovation = y - H @ xe
    np.testing.assert_allclose(nu.ravel(), innovation, atol=1e-12)
    np.testing.assert_allclose(nis.item(), innovation @ np.linalg.solve(S, innovation), rtol=1e-9)
    np.testing.assert_allclose(xn.ravel(), xe + K @ innovation, atol=1e-10)
    np.testing.assert_allclose(Pn, Pm - K @ H @ Pm, atol=1e-10)
    assert np.array_equal(Pn, Pn.T) and np.linalg.eigvalsh(Pn).min() > 0


def test_the_prediction_is_the_plants_step_and_its_covariance_grows_by_q():
    plant = load_plant()
    trim = plant.trim()
    xe = np.zeros(NE)
    xe[:NX] = trim.x
    q = np.full(NE, 1e-4)
    xn, Pn, _ = (
        np.asarray(v) for v in predict_function(1)(xe, np.zeros((NE, NE)), trim.u, P, TS, q, TS)
    )
    np.testing.assert_allclose(xn.ravel()[:NX], trim.x, atol=1e-9)  # the trim: an equilibrium
    np.testing.assert_allclose(Pn, np.diag(q) * TS, atol=1e-15)
    assert set(MEASUREMENTS) == {
        "imu",
        "position",
        "velocity",
        "attitude",
        "heading",
        "tilt",
        "load",
    }


# ------------------------------------------------------------------------- in the loop


def test_the_ekf_passes_the_estimator_check():
    sc = _scenario()
    ekf = ExtendedKalmanFilter(sc.estimator, sc.sensors(), load_parameters(), TS)
    check_estimator(ekf)


def test_a_mocap_flight_estimates_the_state_and_logs_it_with_named_axes():
    res = run_closed_loop(_scenario(duration=1.5))
    x, xe = res["x"][:-1], res["x_estimate"][:-1]
    err = xe - x
    assert np.sqrt((err[:, POSITION] ** 2).mean()) < 0.005
    assert np.abs(err[:, 8:10]).max() < 0.02  # the load angles, without a load encoder
    ds = res.dataset
    assert list(ds["estimate_variance"].dims) == ["time", "augmented"]
    assert list(ds["innovation_imu"].dims) == ["time", "imu_axis"]
    assert list(ds["estimate_extra"].coords["augmented_extra"].values[-3:]) == ["f_x", "f_y", "f_z"]
    counters = res.meta["counters"]
    assert counters["estimator_accepted_imu"] == x.shape[0]
    assert counters["estimator_accepted_position"] > 0.9 * x.shape[0]
    nis = ds["nis_imu"].values[:-1]
    assert np.nanmean(nis) < scipy.stats.chi2.ppf(0.99, 6)
    assert np.all(np.diff(ds["estimate_variance"].values[:-1, 0]) < 1.0)  # no blow-up


def test_the_default_scenario_has_no_estimator_and_no_sensor_logs():
    res = run_closed_loop(load_scenario().shortened(0.24))
    assert "x_estimate" not in res.arrays and not any(k.startswith("nis_") for k in res.arrays)
    assert "augmented" not in res.dataset.coords


def _with_fix(**fix) -> Scenario:
    rows = [dict(type="position", source="mocap", rate_hz=120.0, delay_ms=5.0)]
    rows[0].update(noise=[0.001] * 3, velocity_noise=0.034, **fix)
    return rows


def test_an_ekf_flight_is_deterministic_by_its_seed():
    a = run_closed_loop(_scenario(duration=0.6, seed=5))
    b = run_closed_loop(_scenario(duration=0.6, seed=5))
    c = run_closed_loop(_scenario(duration=0.6, seed=6))
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(
        a["x_estimate"], b["x_estimate"], equal_nan=True
    )
    assert not np.array_equal(a["x_estimate"], c["x_estimate"], equal_nan=True)


def test_glitches_are_rejected_by_the_gate_and_counted():
    sensor = _with_fix(glitch_probability=0.1, glitch_velocity=5.0)
    res = run_closed_loop(_scenario(duration=1.2, sensor=sensor))
    counters = res.meta["counters"]
    assert counters["estimator_rejected_velocity"] >= 5  # about 0.1 x 100 samples read
    assert counters["estimator_rejected_position"] <= 1
    err = res["x_estimate"][:-1, 10:13] - res["x"][:-1, 10:13]
    assert np.abs(err).max() < 0.05  # no 5 m/s jump got through


def test_an_outage_of_the_position_fix_and_attitude_flies_on():
    outage = [[0.3, 1.3]]
    sensor = _with_fix(outages=outage)
    sensor.append(dict(type="attitude", rate_hz=120.0, delay_ms=5.0, noise=1.5e-3, outages=outage))
    res = run_closed_loop(_scenario(duration=1.8, sensor=sensor))
    n = res["x"].shape[0] - 1
    inside = (res["t"][:-1] > 0.32) & (res["t"][:-1] < 1.3)
    assert np.isnan(res["nis_position"][:-1][inside]).all()  # nothing fused in the window
    assert res.meta["counters"]["estimator_accepted_position"] < 0.5 * n
    err = res["x_estimate"][:-1, POSITION] - res["x"][:-1, POSITION]
    assert np.abs(err).max() < 0.05


def test_a_reading_older_than_the_buffer_is_counted_not_fused():
    from tiltrotor.sim.instruments import Reading

    sc = _scenario()
    ekf = ExtendedKalmanFilter(sc.estimator, sc.sensors(), load_parameters(), TS)
    trim = load_plant().trim()
    ekf.reset(trim)
    for k in range(ekf.depth + 2):
        ekf.step(k * TS, {"state": trim.x}, trim.u)
    old = Reading("position", 0.0, np.ones(3), np.full(3, 1e-6))
    x, info = ekf.step((ekf.depth + 2) * TS, {"readings": (old,)}, trim.u)
    assert ekf.counters()["estimator_too_old"] == 1
    assert np.isnan(info["nis_position"]) and np.abs(x[POSITION] - trim.x[POSITION]).max() < 1e-9


def test_a_kind_rejected_for_the_timeout_resets_to_its_reading_not_before_and_is_counted():
    from tiltrotor.sim.instruments import Reading

    sc = _scenario(reset_timeout=0.1)
    ekf = ExtendedKalmanFilter(sc.estimator, sc.sensors(), load_parameters(), TS)
    trim = load_plant().trim()
    ekf.reset(trim)
    fix = trim.x[POSITION] + np.array([1.0, 0.0, 0.0])  # 10 prior sigmas off: outside the gate
    var = np.full(3, 1e-6)
    estimates, variances = [], []
    for k in range(12):  # a fix sampled at each step's own time (fused with tau = 0)
        reading = Reading("position", k * TS, fix, var)
        x, info = ekf.step(k * TS, {"state": trim.x, "readings": (reading,)}, trim.u)
        estimates.append(x[POSITION])
        variances.append(info["estimate_variance"][POSITION])
    first = int(np.ceil(0.1 / TS - 1e-9))  # the first fix 0.1 s after the start: step 9
    counts = ekf.counters()
    assert counts["estimator_rejected_position"] == first  # steps 0 .. 8
    assert counts["estimator_reset_position"] == 1
    assert counts["estimator_accepted_position"] == 12 - first - 1  # consistent after the reset
    assert np.abs(np.array(estimates[:first]) - trim.x[POSITION]).max() < 1e-3  # not before
    np.testing.assert_allclose(estimates[first], fix, atol=1e-12)
    np.testing.assert_allclose(variances[first], var, rtol=1e-12)
    assert "estimator_reset_imu" not in counts  # the IMU measures no entry: it never resets


def test_the_reset_state_moves_by_the_innovation_and_decorrelates():
    from tiltrotor.sim.estimator import reset_state

    rng = np.random.default_rng(0)
    a = rng.standard_normal((NE, NE))
    P0 = a @ a.T + NE * np.eye(NE)
    x0 = rng.standard_normal(NE)
    x, P = reset_state(x0, P0, "velocity", [0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    idx = [NX // 2 + i for i in range(3)]  # dx, dy, dz
    np.testing.assert_allclose(x[idx], x0[idx] + [0.1, 0.2, 0.3])
    rest = [i for i in range(NE) if i not in idx]
    assert np.array_equal(x[rest], x0[rest]) and np.array_equal(
        P[np.ix_(rest, rest)], P0[np.ix_(rest, rest)]
    )
    assert np.array_equal(P[np.ix_(idx, idx)], np.diag([1.0, 2.0, 3.0]))
    assert not P[np.ix_(idx, rest)].any() and np.linalg.eigvalsh(P).min() > 0


def test_a_measurement_delay_delays_every_sensor_reading():
    from tiltrotor.scenario.sensors import delayed_rows

    rows = sensor_profiles()["mocap-lab"]
    n, seed = 150, np.random.SeedSequence(5)
    plain = SensorSuite(rows, n, TS, seed, P).schedule(n)
    late = SensorSuite(delayed_rows(rows, 2 * TS * 1e3), n, TS, seed, P).schedule(n)
    for kind in {int(k) for k in plain["kind"]}:  # imu, position, velocity, attitude, tilt
        a, b = plain["kind"] == kind, late["kind"] == kind
        arrive = dict(zip(plain["time"][a], plain["step"][a], strict=True))
        common = [
            (t, s) for t, s in zip(late["time"][b], late["step"][b], strict=True) if t in arrive
        ]
        assert len(common) > 0.8 * b.sum() > 0  # the same samples, each two steps later
        assert all(s == arrive[t] + 2 for t, s in common)
    assert late["imu_delay"] == 2 and plain["imu_delay"] == 0


def test_on_sensors_the_noise_delay_delays_the_readings_in_flight():
    d = load_scenario("paper-mocap").shortened(0.3).to_dict()
    d["disturbance"] = [{"type": "noise", "delay_steps": 2}]
    res = run_closed_loop(from_table(Scenario, d), loop="python")
    n = res["x"].shape[0] - 1
    assert res.meta["counters"]["estimator_accepted_imu"] == n - 2  # the last two still in flight
    # the estimate is of now (each reading fused at its own time): no predictor on top
    assert res.meta["controller_config"]["inner"]["predict_steps"] == 0
