"""The cascade on a vehicle with position servos (issue 31): the shipped hardware vehicle and its
controller, chosen by the vehicle; both loops fly the inner loop designed for the servos."""

import numpy as np
import pytest

from tiltrotor._config import ConfigError
from tiltrotor.control.config import (
    controller_table,
    load_controller_config,
    shipped_controller,
    vehicle_controller,
)
from tiltrotor.model.params import load_parameters

HW = load_parameters("hardware")
FLIGHT = 4.0  # [s] of the paper scenario: past the first corner's transients


def test_the_vehicle_names_its_controller():
    assert vehicle_controller(load_parameters()) is None
    assert vehicle_controller(HW) == "hardware"
    assert shipped_controller("paper") is None  # params/controller.toml itself
    assert str(shipped_controller("hardware")).endswith("hardware-controller.toml")
    table, keys = controller_table("hardware")
    # only what the servos need differs from the paper's tuning (issue 31: the inner loop for
    # the servos and the outer model with the attitude response they realise, and the faster
    # disturbance estimate that model lets the held pushes have, and the faster inner period
    # that leaves them their margins)
    assert sorted(keys) == [
        "inner.Ts",
        "inner.bandwidths",
        "inner.epsilon",
        "inner.predict_measured_delay",
        "inner.shaper_box",
        "inner.shaper_duration",
        "outer.R",
        "outer.disturbance_gain",
        "outer.prediction",
        "outer.response_taps",
    ]
    cfg = load_controller_config("hardware")
    paper = load_controller_config().outer
    assert cfg.outer.prediction == "response" and paper.prediction == "delay"
    assert np.allclose(cfg.outer.R, 2 * np.array(paper.R), rtol=1e-15)
    assert cfg.inner.epsilon < np.exp(-cfg.inner.Ts / HW.tilt.response.velocity_tau)


def test_a_model_that_does_not_match_the_vehicle_is_refused():
    from tiltrotor.scenario import load_scenario
    from tiltrotor.sim.closed_loop import run_closed_loop

    sc = load_scenario().shortened(0.5)
    with pytest.raises(ConfigError, match=r"^actuators\.tilt\.type: .*take torques"):
        run_closed_loop(sc, params=load_parameters(), vehicle=HW)
    with pytest.raises(ConfigError, match=r"^actuators\.tilt\.type: the flown .*torques"):
        run_closed_loop(sc, params=HW, vehicle=load_parameters())


@pytest.fixture(scope="module")
def hardware_design():
    from tiltrotor.control.design import get_design

    return get_design(HW, load_controller_config("hardware"))[0]


def test_the_servo_inner_design_is_certified_and_keeps_the_servo(hardware_design):
    from tiltrotor.control.lmi.actuated import actuated_chain_error_model
    from tiltrotor.control.servo_inner_model import ServoActuatorModel, natural_dynamics

    d = hardware_design.inner
    assert d.lmi.certificate_ok
    act = ServoActuatorModel.of(HW)
    assert act.rotor_tau == pytest.approx(0.5 * (HW.rotor.tau_up + HW.rotor.tau_down))
    lam = natural_dynamics(act)
    A, Bu, _ = actuated_chain_error_model(lam, d.config.Ts)
    K_c = np.array(d.K, dtype=float)
    for j in range(4):
        K_c[j, 5 * j : 5 * j + 5] -= lam[j]
    z = np.linalg.eigvals(A + Bu @ K_c)
    assert np.abs(z).max() < d.config.varpi and z.real.min() > d.config.epsilon


def test_a_predictor_is_refused_with_position_servos(hardware_design):
    import dataclasses

    from tiltrotor.control.cascade import CascadeController

    cfg = hardware_design.config
    cfg = dataclasses.replace(cfg, inner=dataclasses.replace(cfg.inner, predict_steps=1))
    with pytest.raises(ConfigError, match=r"^inner\.predict_steps: "):
        CascadeController(HW, hardware_design, cfg)


@pytest.fixture(scope="module")
def flights(hardware_design):
    from tiltrotor.scenario import load_scenario
    from tiltrotor.sim.closed_loop import run_closed_loop

    sc = load_scenario().shortened(FLIGHT)
    return {loop: run_closed_loop(sc, params=HW, loop=loop) for loop in ("python", "compiled")}


def test_both_loops_fly_the_hardware_vehicle_alike(flights):
    py, c = flights["python"], flights["compiled"]
    assert c.meta["loop_reason"] == "every component has a compiled form"
    x_py, x_c = py.arrays["x"], c.arrays["x"]
    assert np.abs(x_py - x_c).max() <= 1e-9 * max(1.0, np.abs(x_py).max())
    assert np.abs(py.arrays["u"] - c.arrays["u"]).max() <= 1e-9 * np.abs(py.arrays["u"]).max()
    assert py.meta["metrics"]["status"] == "completed"
    # the outer step of the response model (issue 31) alike in both: its log, plan, prediction
    for key in ("outer_error", "outer_x_nom", "outer_prediction", "outer_upsilon"):
        a, b = py.arrays[key], c.arrays[key]
        assert np.abs(a - b).max() <= 1e-9 * max(1.0, np.abs(a).max()), key


def test_the_hardware_controller_plans_with_the_attitude_response(hardware_design):
    o = hardware_design.outer
    assert o.config.prediction == "response" and o.taps.shape == (5, 2)
    assert o.P.shape == (18, 18)


def test_the_servos_take_angle_commands_they_track(flights, hardware_design):
    res = flights["python"]
    u, x = res.arrays["u"], res.arrays["x"]
    trim = hardware_design.trim
    alpha_c = u[:, 2:4]
    assert np.abs(alpha_c - trim.q[6:8]).max() < 0.3  # angles [rad] near the trim's, not torques
    # the servo follows the command held over each step: a first-order lag trails by tau times
    # the rate, plus what its dead band ignores and its encoder cannot see
    t = HW.tilt
    lag = np.abs(x[1:, 6:8] - alpha_c[:-1]).max()
    slack = np.radians(t.deadband_deg + t.encoder_resolution_deg)
    assert lag < t.response.tau * np.abs(x[:, 16:18]).max() + slack
    counters = res.meta["counters"]
    assert counters["inner_nonfinite"] == 0 and counters["inner_singular_delta"] == 0
    assert res.meta["metrics"]["rms_xy"] < 0.06


def test_the_cli_gives_a_servo_vehicle_its_controller():
    from argparse import Namespace

    from tiltrotor.cli_parser import vehicle_defaults

    for given, expected in (
        (Namespace(controller=None, params="hardware"), "hardware"),
        (Namespace(controller=None, params="paper"), None),
        (Namespace(controller=None, params=None), None),
        (Namespace(controller="mine.toml", params="hardware"), "mine.toml"),
        (Namespace(params="hardware"), None),  # a command without --controller
    ):
        vehicle_defaults(given)
        assert getattr(given, "controller", None) == expected
