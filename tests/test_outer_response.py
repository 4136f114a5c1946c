"""The outer model with the attitude response (issue 31, ``outer.prediction = "response"``): the
design on the extended model and its certificates, the step's planning state, prediction and
command history against a numpy reading of the model, and the paper's delay model untouched."""

import casadi as ca
import numpy as np
import pytest

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.lmi import mismatch_gain
from tiltrotor.control.outer import OuterController, OuterMemory
from tiltrotor.control.outer_model import extended_model, extended_pair, response_lift
from tiltrotor.model.layout import N_ERROR, PSI, RESPONSE_TAPS_MAX
from tiltrotor.model.params import load_parameters

HW = load_parameters("hardware")


@pytest.fixture(scope="module")
def hw_design():
    from tiltrotor.control.design import get_design

    return get_design(HW, load_controller_config("hardware"))[0]


def _perturbed(trim, rng, k):
    """Step k's state (the trim off in position, yaw, load angles and velocity) and reference
    (planar position, velocity and acceleration)."""
    x = trim.x.copy()
    x[0:2] += rng.normal(0, 0.1, 2)
    x[PSI] = 0.3 * np.sin(0.3 * k)
    x[8:10] += rng.normal(0, 0.03, 2)
    x[10:12] += rng.normal(0, 0.1, 2)
    ref = np.column_stack([rng.normal(0, 0.05, 2), rng.normal(0, 0.2, 2), rng.normal(0, 0.5, 2)])
    return x, ref


def test_the_paper_keeps_the_delay_model(design):
    cfg = design.config.outer
    assert cfg.prediction == "delay" and cfg.delay_steps == 1
    assert design.outer.taps is None and design.outer.P.shape == (N_ERROR, N_ERROR)
    A, B = design.outer.model()
    assert A is design.outer.lpv.A and B is design.outer.lpv.B


def test_the_design_on_the_extended_model_is_certified(hw_design):
    o = hw_design.outer
    taps = np.array(o.config.response_taps)
    n = N_ERROR + 2 * (taps.shape[0] - 1)
    assert np.array_equal(o.taps, taps) and o.P.shape == (n, n) and o.K_vertices.shape == (4, 2, n)
    s = o.summary()
    assert s["lmi_certificate_ok"] and s["terminal_certified"] and s["spectral_radius_max"] < 1
    assert s["planning_states"] == n
    A, B = o.model()
    Q, R = o.weights()
    # Q on the past commands is history_weight R, R the configuration's
    assert np.array_equal(R, np.diag(o.config.R))
    np.testing.assert_array_equal(Q[N_ERROR:, N_ERROR:][:2, :2], o.config.history_weight * R)
    assert np.linalg.eigvalsh(o.P)[0] > 0
    for i in range(4):
        K = mismatch_gain(A[i], B[i], o.P, R)
        np.testing.assert_allclose(K, o.K_vertices[i], rtol=1e-12, atol=1e-12)
        Af = A[i] + B[i] @ K
        assert np.linalg.eigvalsh(Af.T @ o.P @ Af + K.T @ R @ K + Q - o.P).max() < 0  # (23)
    # the terminal set holds the origin, and each past command is bounded by V in it
    om = o.omega.polytope
    assert om.contains(np.zeros(n))
    assert o.disturbance_box()[N_ERROR:].sum() == 0  # the past commands are known


def test_the_design_summary_tightens_the_extended_model(hw_design):
    """``tiltrotor design`` summarises the response model's design: the QP at rest from the
    extended state (the error and the past commands, all zero) gives E and V tightened per
    step, which the paper's 10-entry error could not feed (the command failed in one line)."""
    from tiltrotor.control.design import tightened_bounds

    t = tightened_bounds(hw_design)
    cfg = hw_design.config.outer
    E, V = np.array(t["E_per_step"]), np.array(t["V_per_step"])
    assert E.shape == (cfg.Np + 1, 4) and V.shape == (cfg.Np, 2) and t["terminal_rhs_min"] > 0
    assert np.all(E <= np.array(cfg.E) + 1e-12) and np.all(V <= np.array(cfg.V) + 1e-12)
    assert np.all(E > 0) and np.all(V > 0)


def test_the_casadi_and_numpy_extensions_are_one_model(hw_design):
    """The gain-only planner extends A(zeta), B(zeta) symbolically; the design numerically."""
    o = hw_design.outer
    A, B = o.model()
    lift = response_lift(o.taps)
    for i in range(4):
        Ax, Bx = extended_pair(ca.DM(o.lpv.A[i]), ca.DM(o.lpv.B[i]), lift)
        np.testing.assert_array_equal(np.array(Ax), A[i])
        np.testing.assert_array_equal(np.array(Bx), B[i])
    # one response for every channel: the same model as those taps on each
    one = extended_model(o.lpv.A, o.lpv.B, o.taps[:, 0])
    both = extended_model(o.lpv.A, o.lpv.B, np.column_stack([o.taps[:, 0]] * 2))
    assert all(np.array_equal(a, b) for a, b in zip(one, both, strict=True))


def _heading(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s], [-s, c]])


def test_the_step_plans_from_the_error_and_the_past_commands(hw_design):
    """Over a sequence of steps (turns, accelerating references, the disturbance estimate
    acting): the planning state is the error measured now and the past effective commands
    (applied Upsilon in the heading frame now, less the feed-forward, plus the estimate); the
    prediction is A e + B (h_0 c_k + sum_j h_j c_{k-j}); the memory shifts the history."""
    o = hw_design.outer
    ctl = OuterController(HW, o)
    taps = o.taps
    n_hist = taps.shape[0] - 1
    trim = hw_design.trim
    rng = np.random.default_rng(5)
    applied = []  # the inertial Upsilon of every step, oldest first
    for k in range(25):
        x, ref = _perturbed(trim, rng, k)
        before = ctl.snapshot()
        out = ctl.step(x, ref, trim.u)
        assert out.error.shape == (N_ERROR + 2 * n_hist,)
        np.testing.assert_array_equal(out.error[:N_ERROR], out.error_measured)
        Rt = _heading(x[PSI])
        zeta = Rt @ ref[:, 2]
        ups_tr = o.lpv.upsilon_gain @ zeta
        d_hat = Rt @ out.disturbance
        # the past commands: the trim's (0) before the first step, inertial 0 before that
        past = [applied[-1 - j] if j < len(applied) else np.zeros(2) for j in range(n_hist)]
        eff = [Rt @ c - ups_tr + d_hat if k else np.zeros(2) for c in past]
        np.testing.assert_allclose(out.error[N_ERROR:], np.concatenate(eff), rtol=0, atol=1e-12)
        A, B, _ = o.lpv.at(zeta)
        forced = taps[0] * out.delta_upsilon + sum(
            taps[j] * eff[j - 1] for j in range(1, n_hist + 1)
        )
        np.testing.assert_allclose(
            out.prediction, A @ out.error_measured + B @ forced, rtol=1e-9, atol=1e-11
        )
        applied.append(np.array(out.upsilon, dtype=float).ravel())
        m = ctl.memory
        np.testing.assert_array_equal(m.ups, applied[-1])
        newest = np.zeros(2) if before.ups is None else before.ups
        np.testing.assert_array_equal(m.history[0], newest)
        np.testing.assert_array_equal(m.history[1:], before.history[:-1])
        assert m.history.shape == (RESPONSE_TAPS_MAX - 2, 2)
    assert np.abs(out.disturbance).max() > 0  # the estimate acted on the sequence


def test_the_step_from_a_memory_is_the_step(hw_design):
    """step_from (the margins' linearisation) with the history in the memory it is given."""
    ctl = OuterController(HW, hw_design.outer)
    trim = hw_design.trim
    ref = np.zeros((2, 3))
    x = trim.x.copy()
    x[0] += 0.05
    mem = OuterMemory(ups=np.array([0.3, -0.2]), history=np.full((RESPONSE_TAPS_MAX - 2, 2), 0.1))
    a, m_a = ctl.step_from(mem, x, ref, trim.u)
    ctl.restore(mem)
    b = ctl.step(x, ref, trim.u)
    np.testing.assert_array_equal(a.error, b.error)
    assert (a.phi_d, a.theta_d) == (b.phi_d, b.theta_d)
    np.testing.assert_array_equal(m_a.history, ctl.memory.history)
    other = OuterMemory(ups=mem.ups, history=np.zeros_like(mem.history))
    c, _ = ctl.step_from(other, x, ref, trim.u)
    assert not np.array_equal(c.error, a.error)  # the history is read


def test_the_response_model_refuses_the_stochastic_tube():
    from tiltrotor._config import ConfigError, from_table, to_table
    from tiltrotor.control.config import ControllerConfig

    table = to_table(load_controller_config("hardware"))
    table["outer"]["guarantee"] = "stochastic"
    with pytest.raises(ConfigError, match=r"^outer\.prediction: "):
        from_table(ControllerConfig, table)
    table["outer"]["guarantee"] = "robust"
    table["outer"]["response_taps"] = [[0.1, 0.1]] * (RESPONSE_TAPS_MAX + 1)
    with pytest.raises(ConfigError, match=r"^outer\.response_taps: at most"):
        from_table(ControllerConfig, table)


def test_the_wired_step_is_the_research_prototype_s(hw_design):
    """The research's prototype (control/attitude_response.py: its own planning state, QP call,
    demand and prediction in numpy around the delay design's compiled step) flies the same
    commands as the wired step on the same design, over turns and accelerating references."""
    import dataclasses

    from tiltrotor.control.attitude_response import AttitudeResponseOuterLoop, ResponseOuterDesign
    from tiltrotor.control.design import get_design

    o = hw_design.outer
    cfg = hw_design.config
    delay = dataclasses.replace(cfg, outer=dataclasses.replace(cfg.outer, prediction="delay"))
    A, B = o.model()
    Q, R = o.weights()
    response = ResponseOuterDesign(
        o.taps, A, B, Q, R, o.P, o.K_vertices, o.disturbance_box(), o.omega, o.lyapunov
    )
    proto = AttitudeResponseOuterLoop(HW, get_design(HW, delay)[0], response)
    ctl = OuterController(HW, o)
    trim = hw_design.trim
    rng = np.random.default_rng(2)
    for k in range(40):
        x, ref = _perturbed(trim, rng, k)
        out = ctl.step(x, ref, trim.u)
        att, info = proto.step(x, ref, trim.u)
        np.testing.assert_allclose(att, [out.phi_d, out.theta_d], rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["prediction"], out.prediction, rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["upsilon"], out.upsilon, rtol=0, atol=1e-12)
