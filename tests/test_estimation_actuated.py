"""The built-in EKF on the hardware vehicle (issue 32): position servos and lagging rotors.

The filter predicts with the actuated plant model (:mod:`tiltrotor.model.actuators`) without
the servos' dead band and encoder step, and estimates the rotor thrusts and the offsets of the
tilt inputs too (33 entries); the
paper vehicle's filter (29 entries, the paper's model) is the one it was. Checked here: the
prediction against the plant's own RK4 integration of its actuated model, the simulated IMU
against the rigid-body model driven by what the actuators exert, the actuated filter on ideal
actuators against the paper filter, and both loops on the hardware vehicle to 1e-9.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tiltrotor.cli import main
from tiltrotor.control.config import load_controller_config, vehicle_controller
from tiltrotor.control.design import get_design
from tiltrotor.interfaces import check_estimator
from tiltrotor.model.actuators import (
    ACTUATOR_LAYOUT,
    actuated_interval_function,
    actuated_xdot_function,
    pack_actuators,
)
from tiltrotor.model.dynamics import pack_parameters
from tiltrotor.model.estimation import (
    FORCE,
    MEASUREMENTS,
    NE,
    NE_ACTUATED,
    ROTOR,
    TILT_OFFSET,
    _measurement,
    imu_actuated_function,
    imu_function,
    model_parameter_size,
    predict_function,
    update_function,
)
from tiltrotor.model.layout import NX, TILT, TILT_RATE
from tiltrotor.model.params import load_parameters
from tiltrotor.native.ekf import ekf_files
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.estimator import (
    ExtendedKalmanFilter,
    model_parameters,
    tilt_offset_noise,
    trim_input,
)

TS = 0.012
HARDWARE = load_parameters("hardware")
TOL = 1e-9


def _trim():
    return get_design(HARDWARE, load_controller_config(vehicle_controller(HARDWARE)))[0].trim


def _state(rng, trim) -> np.ndarray:
    """An augmented state (33,) off the trim: every entry moved, the thrusts off the command."""
    xe = np.zeros(NE_ACTUATED)
    xe[:NX] = trim.x + rng.normal(0.0, 0.02, NX)
    xe[FORCE] = rng.normal(0.0, 0.5, 3)
    xe[ROTOR] = trim.u[:2] + rng.normal(0.0, 0.5, 2)
    xe[NX : FORCE.start] = rng.normal(0.0, 0.01, 6)  # the biases: carried
    xe[TILT_OFFSET] = rng.normal(0.0, 0.003, 2)
    return xe


def _smooth(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    for key in ("resolution", "deadband"):
        a[ACTUATOR_LAYOUT.index(key)] = 0.0
    return a


def test_the_actuated_prediction_is_the_plants_own_rk4_of_the_smooth_vehicle():
    """With no covariance and no noise the predicted mean is the plant's RK4 integration of
    actuated_xdot (same substeps, the force on the vehicle held, the tilt commands moved by
    the offsets) on the vehicle without dead band and encoder step; the biases, the force and
    the offsets stay. The true vehicle's integration differs (the servo's error inside its
    dead band is not corrected)."""
    rng = np.random.default_rng(3)
    trim = _trim()
    u = trim_input(HARDWARE, trim).u.copy()
    u[2:4] += 0.003  # inside the dead band (0.25 deg = 4.4e-3 rad) of the angle the servo holds
    p, a = pack_parameters(HARDWARE), pack_actuators(HARDWARE)
    substeps = 3
    h = TS / substeps
    predict = predict_function(substeps, True)
    plant = actuated_interval_function(substeps)
    for _ in range(3):
        xe = _state(rng, trim)
        xe[TILT_RATE] = 0.0  # at rest in the dead band
        xe[TILT] = u[2:4] + xe[TILT_OFFSET] - 0.002
        z = np.zeros((NE_ACTUATED, NE_ACTUATED))
        xn = np.asarray(
            predict(xe, z, u, np.r_[p, a], h, np.zeros(NE_ACTUATED), substeps * h)[0]
        ).ravel()
        xa = np.r_[xe[:NX], xe[ROTOR]]
        d = np.r_[xe[FORCE], np.zeros(3)]
        held = np.r_[u[:2], u[2:4] + xe[TILT_OFFSET]]
        smooth = np.asarray(plant(xa, held, d, p, _smooth(a), h)[0]).ravel()
        true = np.asarray(plant(xa, held, d, p, a, h)[0]).ravel()
        np.testing.assert_allclose(xn[:NX], smooth[:NX], rtol=0, atol=1e-12)
        np.testing.assert_allclose(xn[ROTOR], smooth[NX:], rtol=0, atol=1e-12)
        assert np.array_equal(xn[NX:NE], xe[NX:NE])
        assert np.array_equal(xn[TILT_OFFSET], xe[TILT_OFFSET])
        assert np.abs(true[:NX] - smooth[:NX]).max() > 1e-4  # the dead band left out


def test_the_actuated_imu_is_the_rigid_body_imu_under_what_the_actuators_exert():
    """The actuated plant's acceleration is the paper model's with the thrusts and servo
    torques it exerts as inputs: both IMU functions agree on the hardware vehicle."""
    rng = np.random.default_rng(5)
    trim = _trim()
    p, a = pack_parameters(HARDWARE), pack_actuators(HARDWARE)
    u = trim_input(HARDWARE, trim).u + np.r_[rng.normal(0.0, 1.0, 2), rng.normal(0.0, 0.05, 2)]
    for _ in range(3):
        xe = _state(rng, trim)
        xa, d = np.r_[xe[:NX], xe[ROTOR]], rng.normal(0.0, 0.5, 6)
        effort = np.asarray(actuated_xdot_function()(xa, u, d, p, a)[1]).ravel()
        act = np.concatenate(
            [np.asarray(v).ravel() for v in imu_actuated_function()(xa, u, d, p, a)]
        )
        rigid = np.concatenate(
            [np.asarray(v).ravel() for v in imu_function()(xa[:NX], effort, d, p)]
        )
        np.testing.assert_allclose(act, rigid, rtol=1e-10, atol=1e-10)


def test_on_ideal_actuators_the_actuated_filter_predicts_as_the_paper_filter():
    """The actuated model with the paper's ideal actuators is the paper model: the actuated
    filter's prediction of the 29 common entries (mean and covariance) is the paper filter's."""
    paper = load_parameters()
    rng = np.random.default_rng(7)
    p, a = pack_parameters(paper), pack_actuators(paper)
    xe = np.zeros(NE_ACTUATED)
    xe[:NX] = rng.normal(0.0, 0.05, NX)
    xe[FORCE] = rng.normal(0.0, 0.5, 3)
    L = rng.normal(0.0, 0.01, (NE_ACTUATED, NE_ACTUATED))
    P = L @ L.T
    # the thrusts: the commands, without a lag; no offset (torque-driven tilts)
    P[NE:, :] = P[:, NE:] = 0.0
    q = rng.uniform(1e-6, 1e-3, NE_ACTUATED)
    u = np.array([10.0, 10.5, 0.01, -0.02])
    xa, Pa, Ja = (
        np.asarray(v) for v in predict_function(1, True)(xe, P, u, np.r_[p, a], TS, q, TS)
    )
    x0, P0, J0 = (
        np.asarray(v) for v in predict_function(1)(xe[:NE], P[:NE, :NE], u, p, TS, q[:NE], TS)
    )
    np.testing.assert_allclose(xa.ravel()[:NE], x0.ravel(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(Pa[:NE, :NE], P0, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(Ja[:, :NE], J0, rtol=1e-10, atol=1e-12)


def test_the_filter_sizes_follow_the_vehicle():
    """29 entries and the paper model on the paper's vehicle; 33 and the actuated model (its
    generated sizes) on the hardware vehicle, which passes the estimator check at its trim;
    the offsets' noise from the servo's dead band and encoder step."""
    sc = load_scenario("paper-mocap")
    paper = ExtendedKalmanFilter(sc.estimator, sc.sensors(), load_parameters(), TS)
    hw = ExtendedKalmanFilter(sc.estimator, sc.sensors(), HARDWARE, TS)
    assert (paper.ne, paper.actuated) == (NE, False)
    assert np.array_equal(paper.p, pack_parameters(load_parameters()))
    assert (hw.ne, hw.actuated) == (NE_ACTUATED, True)
    assert np.array_equal(hw.p, model_parameters(HARDWARE))
    assert "#define TR_EKF_NE 29 " in ekf_files(1, ("imu",))["tr_ekf_size.h"]
    size = ekf_files(1, ("imu",), True)["tr_ekf_size.h"]
    assert "#define TR_EKF_NE 33 " in size and "#define TR_EKF_ACTUATED 1 " in size
    assert hw.q[TILT_OFFSET].min() > 0 and np.diag(hw.P0)[TILT_OFFSET].min() > 0
    smooth = HARDWARE.replace(
        **{"actuators.tilt.deadband_deg": 0.0, "actuators.tilt.encoder_resolution_deg": 0.0}
    )
    assert tilt_offset_noise(smooth) == (0.0, 0.0) == tilt_offset_noise(load_parameters())
    trim = _trim()
    check_estimator(hw, trim_input(HARDWARE, trim), dt=TS)
    hw.reset(trim)
    start = hw._buffer[0]
    assert np.array_equal(start.prior[0][ROTOR], trim.u[:2])  # the thrusts at rest
    assert np.array_equal(start.u_before[2:4], trim.x[TILT])  # the servos hold the trim


@pytest.mark.parametrize("kind", ["imu", "velocity", "tilt"])
def test_the_actuated_update_is_the_joseph_form_with_the_models_own_jacobian(kind):
    """As tests/test_estimation_algebra.py for the paper filter: the actuated filter's update
    (the IMU's H from the prediction's shared acceleration Jacobian) is the Joseph form with
    CasADi's Jacobian of its measurement at random states."""
    rng = np.random.default_rng(11)
    trim, n = _trim(), NE_ACTUATED
    p = np.r_[pack_parameters(HARDWARE), pack_actuators(HARDWARE)]
    xs, us = ca.SX.sym("xe", n), ca.SX.sym("u", 4)
    ps, ts = ca.SX.sym("p", model_parameter_size(True)), ca.SX.sym("t")
    h_sym = _measurement(kind, xs, us, ps, ts, True)
    jac = ca.Function("h", [xs, us, ps, ts], [h_sym, ca.jacobian(h_sym, xs)])
    m = MEASUREMENTS[kind].size
    for _ in range(2):
        xe = _state(rng, trim)
        A = rng.standard_normal((n, n))
        Pm = A @ A.T / n + 1e-3 * np.eye(n)
        u = trim_input(HARDWARE, trim).u + np.r_[rng.normal(0, 0.5, 2), rng.normal(0, 0.02, 2)]
        tau = 0.01 * rng.random()
        h, H = (np.asarray(v) for v in jac(xe, u, p, tau))
        y = h.ravel() + 0.01 * rng.standard_normal(m)
        r = 1e-2 * (1 + rng.random(m))
        J = predict_function(1, True)(xe, Pm, u, p, 0.0, np.zeros(n), 0.0)[2]
        update = update_function(kind, True)
        xn, Pn, nu, _ = (np.asarray(v) for v in update(xe, Pm, y, r, u, p, tau, J))
        S = H @ Pm @ H.T + np.diag(r)
        K = Pm @ H.T @ np.linalg.inv(S)
        IKH = np.eye(n) - K @ H
        joseph = IKH @ Pm @ IKH.T + K @ np.diag(r) @ K.T
        np.testing.assert_allclose(nu.ravel(), y - h.ravel(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(xn.ravel(), xe + K @ (y - h.ravel()), rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(Pn, joseph, rtol=1e-8, atol=1e-9 * np.abs(Pm).max())


class _SameFilter(ExtendedKalmanFilter):
    """The built-in filter under another type: it flies the Python loop."""


@pytest.mark.parametrize("python_cascade", [False, True])
def test_both_loops_fly_the_hardware_vehicle_on_mocap_lab_alike(python_cascade):
    """The compiled filter (tr_ekf.c with the actuated model and IMU) is the Python filter:
    with the cascade compiled in both loops over 1.2 s, and the whole Python loop over 0.6 s,
    every log agrees to 1e-9 (as for the paper vehicle, tests/test_estimation_c.py)."""
    sc = load_scenario("paper-mocap").shortened(0.6 if python_cascade else 1.2)
    c = run_closed_loop(sc, params=HARDWARE, loop="compiled")
    if python_cascade:
        py = run_closed_loop(sc, params=HARDWARE, loop="python")
    else:
        # the filter steps at the inner period of the controller the vehicle flies
        Ts = load_controller_config(vehicle_controller(HARDWARE)).inner.Ts
        ekf = _SameFilter(sc.estimator, sc.sensors(), HARDWARE, Ts)
        py = run_closed_loop(sc, params=HARDWARE, estimator=ekf)
    assert c.meta["loop"] == "compiled" and py.meta["loop"] == "python"
    logs = sorted(k for k in py.arrays if k.startswith(("x", "estimate_", "innovation_", "nis_")))
    assert {"x_estimate", "estimate_variance", "rotor_thrust", "innovation_tilt"} <= {
        *logs,
        *py.arrays,
    }
    for key in [*logs, "u", "rotor_thrust", "effort"]:
        a, b = py[key], c[key]
        assert a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b)), key
        rtol = 1e-6 if key.startswith("nis_") else 0.0  # the NIS divides by variances of 1e-7
        np.testing.assert_allclose(np.nan_to_num(b), np.nan_to_num(a), rtol=rtol, atol=TOL)
    counted = [k for k in py.meta["counters"] if k.startswith(("estimator_", "imu_"))]
    assert {k: py.meta["counters"][k] for k in counted} == {
        k: c.meta["counters"][k] for k in counted
    }
    assert c.meta["counters"]["estimator_accepted_imu"] == c["x"].shape[0] - 1
    err = np.abs(c["x_estimate"][:-1] - c["x"][:-1])
    assert err[:, :3].max() < 0.005 and err[:, TILT].max() < 0.01  # [m], [rad]


def test_the_paper_scenario_runs_on_the_hardware_vehicle_from_the_cli(tmp_path, capsys):
    """What was refused (``estimator.type``: torque-driven tilts only) now flies."""
    argv = ["run", "paper-mocap", "--params", "hardware", "--duration", "0.5", "--quiet"]
    assert main([*argv, "--no-figures", "--out", str(tmp_path / "o")]) == 0
    assert "estimator" not in capsys.readouterr().err
