"""The EKF's speed-ups (issue 32) checked against what they replace: a reading fused against the
step after its sample (tau <= 0) instead of the step before it, the covariance predicted every
``covariance_steps`` steps with the kinematics carrying it between, and the covariance kept
symmetric positive definite in flight."""

from __future__ import annotations

import dataclasses

import numpy as np
from test_estimation_algebra import P_PLANT, TS, _state

from tiltrotor.model.estimation import NE, mean_function, predict_function
from tiltrotor.model.layout import NQ, NX, POSITION
from tiltrotor.model.params import load_parameters
from tiltrotor.native.ekf import fused_step
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.estimator import ExtendedKalmanFilter


def test_a_reading_is_fused_at_the_step_at_or_after_its_sample():
    t = np.array([0.0, 0.005, 0.012, 0.0121, 0.0239, 0.024 - 1e-13])
    assert fused_step(t, TS).tolist() == [0, 1, 1, 2, 2, 2]
    assert (t - fused_step(t, TS) * TS > -TS).all() and (t - fused_step(t, TS) * TS <= 1e-12).all()


def test_the_position_a_step_later_less_tau_is_the_models_to_second_order():
    """h = q + tau dq at the step after the sample (tau < 0) against the model's own position at
    the sample time: its error falls as tau^2, and for a reading in the later half of the step
    it is smaller than the step before's h = q + (Ts + tau) dq."""
    rng = np.random.default_rng(5)
    xe, Pm, u = _state(rng)
    mean = mean_function(4)
    x1 = np.asarray(mean(xe, Pm, u, P_PLANT, TS / 4, np.zeros(NE))[0]).ravel()
    errors = []
    for tau in (-0.004, -0.002, -0.001):
        h = (TS + tau) / 4
        truth = np.asarray(mean(xe, Pm, u, P_PLANT, h, np.zeros(NE))[0]).ravel()[POSITION]
        after = x1[POSITION] + tau * x1[NQ : NQ + 3]
        before = xe[POSITION] + (TS + tau) * xe[NQ : NQ + 3]
        errors.append(np.abs(after - truth).max())
        assert errors[-1] < np.abs(before - truth).max()
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.1)  # second order: half tau, a quarter


def test_the_mean_step_carries_the_covariance_by_the_kinematics_and_the_full_one_undoes_it():
    rng = np.random.default_rng(11)
    xe, Pm, u = _state(rng)
    q = 1e-4 * (1 + rng.random(NE))
    K = np.eye(NE)
    K[:NQ, NQ:NX] = TS * np.eye(NQ)
    x1, P1 = (np.asarray(v) for v in mean_function(1)(xe, Pm, u, P_PLANT, TS, q))
    full = predict_function(1)(xe, Pm, u, P_PLANT, TS, q, TS)
    assert np.array_equal(x1, np.asarray(full[0]))  # the same state as the full prediction
    np.testing.assert_allclose(P1, K @ Pm @ K.T + np.diag(q) * TS, rtol=1e-12, atol=1e-15)
    assert np.array_equal(P1, P1.T)

    # over two steps with no reading between: G = F (2 Ts) K (-Ts) undoes the first's K, so
    # G P1 G^T = F (2 Ts) Pm F (2 Ts)^T + G Q1 G^T (F (2 Ts) alone: h = 2 Ts, no kinematics owed)
    def cov(P, h, T):
        return np.asarray(predict_function(1)(x1, P, u, P_PLANT, h, np.zeros(NE), T)[1])

    expected = cov(Pm, 2 * TS, 2 * TS) + cov(np.diag(q) * TS, TS, 2 * TS)
    np.testing.assert_allclose(cov(P1, TS, 2 * TS), expected, rtol=1e-9, atol=1e-15)


def test_the_lower_rate_covariance_stays_near_the_every_step_one():
    """Three steps with their process noise, no reading: the covariance predicted once over the
    three (covariance_steps = 3) against every step, at the same states: within 2 % of the
    largest entry. What differs is the tilt joints' 23 rad/s mode (omega Ts = 0.28, the
    largest of A Ts): F's third-order series over 3 Ts (0.83 rad) leaves out a fourth-order
    term of 2 %, and the Jacobian is the last state's for all three (the every-step one: 1 %
    here, from a random covariance of entries up to 1 that this mode grows to 150)."""
    rng = np.random.default_rng(13)
    xe, Pm, u = _state(rng)
    q = 1e-4 * (1 + rng.random(NE))
    every, P = xe, Pm
    for _ in range(3):
        every, P, _ = (np.asarray(v) for v in predict_function(1)(every, P, u, P_PLANT, TS, q, TS))
        every = every.ravel()
    lagged, Pl = xe, Pm
    for _ in range(2):
        lagged, Pl = (np.asarray(v) for v in mean_function(1)(lagged, Pl, u, P_PLANT, TS, q))
        lagged = lagged.ravel()
    x3, P3, _ = (np.asarray(v) for v in predict_function(1)(lagged, Pl, u, P_PLANT, TS, q, 3 * TS))
    np.testing.assert_array_equal(x3.ravel(), every)  # the mean: the same RK4 steps
    assert np.abs(P3 - P).max() <= 0.02 * np.abs(P).max()
    assert np.abs(P3 - P).max() > 0  # the test sees the difference
    assert np.array_equal(P3, P3.T) and np.linalg.eigvalsh(P3).min() > 0


class _Recorded(ExtendedKalmanFilter):
    """The EKF, keeping each step's covariance."""

    def reset(self, trim):
        super().reset(trim)
        self.covariances = []

    def step(self, t, y, u):
        out = super().step(t, y, u)
        self.covariances.append(self.posterior()[1])
        return out


def _every(sc, steps: int):
    """``sc`` with one covariance prediction per ``steps`` inner steps."""
    return dataclasses.replace(
        sc, estimator=dataclasses.replace(sc.estimator, covariance_steps=steps)
    )


def test_in_flight_the_covariance_stays_symmetric_positive_definite():
    """paper-mocap, 2 s, Python filter: every step's covariance (the steps predicted in full
    and those carried between) exactly symmetric with a positive smallest eigenvalue."""
    sc = _every(load_scenario("paper-mocap").shortened(2.0), 3)  # the lower rate, opt-in
    ekf = _Recorded(sc.estimator, sc.sensors(), load_parameters(), TS)
    res = run_closed_loop(sc, estimator=ekf)
    assert res.meta["status"] == "completed" and len(ekf.covariances) == res["x"].shape[0] - 1
    for P in ekf.covariances:
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() > 0


def test_every_step_covariance_is_the_covariance_steps_1_filter():
    """covariance_steps = 1 (shipped) predicts the covariance in full at each step: its flight
    differs from the lower rate's (3), and both track the square (2 s)."""
    sc = load_scenario("paper-mocap").shortened(2.0)
    assert sc.estimator.covariance_steps == 1
    a, b = run_closed_loop(_every(sc, 3)), run_closed_loop(sc)
    assert not np.array_equal(a["estimate_variance"], b["estimate_variance"])
    assert a.metrics["rms_xy"] <= 0.06 and b.metrics["rms_xy"] <= 0.06
