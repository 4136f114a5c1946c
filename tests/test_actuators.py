"""Actuator dynamics of the plant (issue 31, item 1): rotor lag and position-controlled tilt servos.

Oracles: the rigid-body model itself (the actuated plant with ideal actuators, and the servo's
torque fed back as a torque input), the servo law and the rotor lag integrated independently by
scipy, and the limits each actuator declares.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
from actuator_support import with_lag, with_servo

from tiltrotor.interfaces import check_plant
from tiltrotor.model.actuators import NA, NXA, actuated_xdot_function, pack_actuators
from tiltrotor.model.dynamics import pack_parameters
from tiltrotor.model.params import ParameterError, load_parameters
from tiltrotor.model.plant import ModelPlant, Plant

PAPER = load_parameters()
TS = 0.012  # one inner period of the shipped controller [s]


def servo(response=None, **fields):
    """The paper's vehicle with position servos (:func:`actuator_support.with_servo`)."""
    return with_servo(PAPER, response, **fields)


def lagged(params=PAPER, up=0.03, down=0.05, slew=0.0):
    return with_lag(params, up, down, slew)


def xdot(params, xa, u, d=None):
    d = np.zeros(6) if d is None else d
    out, effort = actuated_xdot_function()(
        xa, u, d, pack_parameters(params), pack_actuators(params)
    )
    return np.asarray(out).ravel(), np.asarray(effort).ravel()


def random_state(rng, trim):
    x = trim.x.copy()
    x += np.concatenate([0.2 * rng.standard_normal(10), 0.5 * rng.standard_normal(10)])
    return x


def test_the_paper_vehicle_has_ideal_actuators_and_the_model_state():
    assert PAPER.ideal_actuators
    sim = Plant(PAPER).simulator()
    assert sim.actuators is None and sim.nx == 20
    assert ModelPlant(PAPER).actuator_states == ()


def test_ideal_actuators_in_the_actuated_function_are_the_model():
    rng = np.random.default_rng(1)
    plant = Plant(PAPER)
    sim = plant.simulator()
    tr = plant.trim()
    for _ in range(20):
        x = random_state(rng, tr)
        u = tr.u + np.array([1.0, 1.0, 0.05, 0.05]) * rng.standard_normal(4)
        d = rng.standard_normal(6)
        out, effort = xdot(PAPER, np.concatenate([x, [0.0, 0.0]]), u, d)
        ref = sim.xdot(x, u, d)
        assert np.max(np.abs(out[:20] - ref)) <= 1e-12 * np.max(np.abs(ref))
        assert np.array_equal(out[20:], np.zeros(2))
        assert np.array_equal(effort, u)


@pytest.mark.parametrize(
    "response",
    [
        {"type": "first_order", "tau": 0.05, "velocity_tau": 0.005},
        {"type": "second_order", "omega_n": 40.0, "zeta": 0.7},
    ],
)
def test_position_servo_law_and_its_torque_in_the_coupled_dynamics(response):
    params = servo(response).replace(**{"actuators.tilt_torque_max": 100.0})
    kp, kv = params.tilt.response.gains()
    rng = np.random.default_rng(2)
    plant = Plant(PAPER)
    sim = plant.simulator()
    tr = plant.trim()
    for _ in range(20):
        x = random_state(rng, tr)
        u = np.concatenate([tr.u[:2], tr.q[6:8] + 0.02 * rng.standard_normal(2)])
        d = rng.standard_normal(6)
        out, effort = xdot(params, np.concatenate([x, [0.0, 0.0]]), u, d)
        slew = math.radians(params.tilt.slew_deg_s)
        demand = kv * (np.clip(kp * (u[2:] - x[6:8]), -slew, slew) - x[16:18])
        assert np.allclose(out[16:18], demand, rtol=1e-10, atol=1e-9)
        # the torque the servo exerts, as the model's torque input, gives the same motion:
        # the body takes the servo's reaction
        ref = sim.xdot(x, effort, d)
        assert np.max(np.abs(out[:20] - ref)) <= 1e-10 * np.max(np.abs(ref))
        assert np.any(np.abs(effort[2:]) > 0)


def test_second_order_servo_small_signal_is_its_natural_frequency_and_damping():
    wn, zeta = 40.0, 0.7
    kp, kv = servo({"type": "second_order", "omega_n": wn, "zeta": zeta}).tilt.response.gains()
    assert math.isclose(kp * kv, wn**2) and math.isclose(kv, 2 * zeta * wn)


def test_position_servo_step_follows_its_law_while_the_body_moves():
    params = servo().replace(**{"actuators.tilt_torque_max": 100.0})
    plant = ModelPlant(params)
    tr = plant.trim()
    step = np.array([0.1, -0.05])  # [rad], below the slew limit's reach
    u = np.concatenate([tr.u[:2], tr.u[2:] + step])
    x = tr.x.copy()
    xs = [x]
    for _ in range(10):
        x = plant.step(x, u, np.zeros(3), np.zeros(3), TS)
        xs.append(x)
    kp, kv = params.tilt.response.gains()
    slew = math.radians(params.tilt.slew_deg_s)

    def law(t, y):
        a, da = y[:2], y[2:]
        return np.concatenate([da, kv * (np.clip(kp * (u[2:] - a), -slew, slew) - da)])

    sol = scipy.integrate.solve_ivp(
        law,
        (0, 10 * TS),
        np.concatenate([tr.q[6:8], [0, 0]]),
        t_eval=np.arange(11) * TS,
        rtol=1e-11,
        atol=1e-13,
    )
    alpha = np.array(xs)[:, 6:8]
    assert np.max(np.abs(alpha - sol.y[:2].T)) < 1e-6 * np.max(np.abs(step))
    # the servo's reaction tilts the body (the paper's A3 would drop it)
    assert abs(xs[-1][4] - tr.q[4]) > 1e-5


def test_position_servo_holds_the_trim_and_passes_the_plant_check():
    params = servo(encoder_resolution_deg=360 / 4096, deadband_deg=0.1)
    plant = ModelPlant(params)
    tr = plant.trim()
    assert np.array_equal(tr.u[2:], tr.q[6:8])  # the commands are the trim angles
    check_plant(plant, T=TS)


def test_encoder_and_deadband_ignore_an_error_inside_them():
    res, band = 360 / 4096, 0.1
    params = servo(encoder_resolution_deg=res, deadband_deg=band)
    tr = Plant(PAPER).trim()
    x = tr.x.copy()
    x[6:8] = 0.0  # on an encoder step
    inside = math.radians(band) * 0.9
    kp, kv = params.tilt.response.gains()
    # rounding of the coupled solve only: far below what the smallest error outside would give
    zero = 1e-9 * kp * kv * math.radians(band)
    out, _ = xdot(params, np.concatenate([x, [0, 0]]), np.array([*tr.u[:2], inside, -inside]))
    assert np.all(np.abs(out[16:18]) < zero)
    out, _ = xdot(params, np.concatenate([x, [0, 0]]), np.array([*tr.u[:2], 2 * inside, 0.0]))
    assert out[16] > 1e6 * zero and abs(out[17]) < zero
    # the servo sees its encoder: a true angle 0.4 of a step off reads as the step
    x[6] = math.radians(res) * 0.4
    out, _ = xdot(params, np.concatenate([x, [0, 0]]), np.array([*tr.u[:2], 0.0, 0.0]))
    assert abs(out[16]) < zero


def test_angle_limits_slew_and_torque_limit_bound_the_servo():
    params = servo(slew_deg_s=90.0, angle_max_deg=20.0)
    tr = Plant(PAPER).trim()
    x = tr.x.copy()
    out, effort = xdot(params, np.concatenate([x, [0, 0]]), np.array([*tr.u[:2], 1.5, 0.0]))
    # the demanded rate is the slew limit toward the angle limit, reached from rest
    kv = params.tilt.response.gains()[1]
    want = kv * math.radians(90.0)
    torque_max = params.tilt_torque_max
    assert out[16] <= want * (1 + 1e-12)
    assert np.all(np.abs(effort[2:]) <= torque_max * (1 + 1e-12))
    weak = params.replace(**{"actuators.tilt_torque_max": 1e-3})
    out_weak, effort_weak = xdot(weak, np.concatenate([x, [0, 0]]), np.array([*tr.u[:2], 1.5, 0]))
    assert abs(effort_weak[2]) == pytest.approx(1e-3, rel=1e-12)
    assert 0 < out_weak[16] < out[16]
    # commanded beyond the stop, the servo settles at the stop
    plant = ModelPlant(params)
    xs = tr.x.copy()
    for _ in range(100):
        xs = plant.step(xs, np.array([*tr.u[:2], 1.5, tr.q[7]]), np.zeros(3), np.zeros(3), TS)
    assert xs[6] == pytest.approx(math.radians(20.0), abs=1e-4)


@pytest.mark.parametrize("up,down", [(0.03, 0.05), (0.012, 0.072)])
def test_rotor_lag_is_first_order_up_and_down(up, down):
    params = lagged(up=up, down=down)
    plant = ModelPlant(params)
    tr = plant.trim()
    assert plant.actuator_states == (("f_R", "N"), ("f_L", "N"))
    f0 = plant.actuator_trim(tr)
    x = np.concatenate([tr.x, f0])
    u = tr.u + np.array([1.0, -1.0, 0.0, 0.0])  # one rotor up, one down
    t = 0.0
    for _ in range(5):
        before = x[20:].copy()
        x = plant.step(x, u, np.zeros(3), np.zeros(3), TS)
        t += TS
        # RK4 on a linear lag is its amplification factor per 1 ms step, exactly
        z = plant.simulator.dt / np.array([up, down])
        rk4 = 1 - z + z**2 / 2 - z**3 / 6 + z**4 / 24
        n = round(t / plant.simulator.dt)
        assert np.allclose(x[20:], u[:2] + (f0 - u[:2]) * rk4**n, rtol=0, atol=1e-12)
        exact = u[:2] + (f0 - u[:2]) * np.exp(-t / np.array([up, down]))
        assert np.allclose(x[20:], exact, rtol=0, atol=1e-6)
        # what the rotors exerted at the start of the step: the thrust state, not the command
        assert np.array_equal(plant.last_effort[:2], before)
    check_plant(plant, T=TS)


def test_rotor_slew_limits_the_thrust_rate_and_commands_are_clamped():
    params = lagged(up=0.02, down=0.02, slew=20.0)
    plant = ModelPlant(params)
    tr = plant.trim()
    x = np.concatenate([tr.x, plant.actuator_trim(tr)])
    u = tr.u + np.array([50.0, 0.0, 0.0, 0.0])  # beyond thrust_max
    xn = plant.step(x, u, np.zeros(3), np.zeros(3), TS)
    assert xn[20] - x[20] == pytest.approx(20.0 * TS, rel=1e-9)
    for _ in range(400):
        xn = plant.step(xn, u, np.zeros(3), np.zeros(3), TS)
    assert xn[20] == pytest.approx(params.thrust_max, abs=1e-9)


def test_actuator_vector_layout():
    a = pack_actuators(lagged(servo()))
    assert a.shape == (NA,) and NXA == 22
    assert a[0] == 1.0 and a[6] == 1.0
    assert pack_actuators(PAPER)[[0, 6]].tolist() == [0.0, 0.0]


@pytest.mark.parametrize(
    "key,value,field",
    [
        ("actuators.rotor.tau_up", 0.03, "actuators.rotor.tau_down"),
        ("actuators.rotor.slew", 5.0, "actuators.rotor.slew"),
        ("actuators.rotor.tau_up", -0.1, "actuators.rotor.tau_up"),
    ],
)
def test_bad_rotor_values_name_their_field(key, value, field):
    with pytest.raises(ParameterError, match=rf"^{field}:"):
        PAPER.replace(**{key: value})


@pytest.mark.parametrize(
    "fields,field",
    [
        ({"angle_max_deg": -70.0}, "actuators.tilt.angle_max_deg"),
        ({"slew_deg_s": 0.0}, "actuators.tilt.slew_deg_s"),
        (
            {"response": {"type": "first_order", "tau": 0.05, "velocity_tau": 0.05}},
            "actuators.tilt.response.velocity_tau",
        ),
        ({"response": {"type": "third_order"}}, "actuators.tilt.response.type"),
        ({"deadband_deg": float("nan")}, "actuators.tilt.deadband_deg"),
    ],
)
def test_bad_servo_values_name_their_field(fields, field):
    with pytest.raises(ParameterError, match=rf"^{field}:"):
        servo(**fields)


def test_a_file_with_only_actuators_is_the_paper_vehicle_with_them(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text("[actuators.rotor]\ntau_up = 0.03\ntau_down = 0.05\n")
    p = load_parameters(f)
    assert p.rotor.tau_up == 0.03 and p.rotor.slew == 0.0
    assert p.replace(**{"actuators.rotor.tau_up": 0.0, "actuators.rotor.tau_down": 0.0}) == PAPER


def test_a_rotor_lag_flies_both_loops_alike_and_is_logged_with_names_and_units():
    from tiltrotor.scenario import load_scenario
    from tiltrotor.sim.closed_loop import run_closed_loop

    scenario = load_scenario().shortened(3.0)
    vehicle = lagged(up=0.03, down=0.05, slew=200.0)
    runs = {
        loop: run_closed_loop(scenario, params=PAPER, vehicle=vehicle, loop=loop)
        for loop in ("python", "compiled")
    }
    py, c = runs["python"], runs["compiled"]
    assert (py.meta["loop"], c.meta["loop"]) == ("python", "compiled")
    for key in ("x", "u", "rotor_thrust", "effort"):
        scale = np.max(np.abs(py[key]), axis=0)
        assert np.all(np.abs(py[key] - c[key]) <= 1e-9 * np.maximum(scale, 1.0)), key
    # the rotors lag their commands: the thrust applied is the state, not the command
    assert np.array_equal(py["effort"][1:-1, :2], py["rotor_thrust"][1:-1])
    assert np.max(np.abs(py["effort"][:-1, :2] - py["u"][:-1, :2])) > 1e-3
    ds = c.dataset
    assert list(ds.coords["rotor"].values) == ["f_R", "f_L"]
    assert ds["rotor_thrust"].attrs["units"] == "N"
    assert list(ds.coords["actuator_units"].values) == ["N", "N", "N m", "N m"]
    assert c.meta["plant_parameters"]["actuators"]["rotor"]["tau_up"] == 0.03


def test_the_paper_run_logs_no_actuator_state():
    from tiltrotor.scenario import load_scenario
    from tiltrotor.sim.closed_loop import run_closed_loop

    res = run_closed_loop(load_scenario().shortened(0.5))
    assert "rotor_thrust" not in res.arrays and "effort" not in res.arrays


def test_the_built_in_cascade_refuses_position_servos_in_one_line():
    from tiltrotor._config import ConfigError
    from tiltrotor.scenario import load_scenario
    from tiltrotor.sim.closed_loop import run_closed_loop

    with pytest.raises(ConfigError, match=r"^actuators\.tilt\.type: .*commanded angles"):
        run_closed_loop(load_scenario().shortened(0.5), vehicle=servo())


def test_the_shipped_hardware_vehicle_is_the_paper_one_with_real_actuators():
    hw = load_parameters("hardware")
    assert not hw.ideal_actuators and hw.rotor.lagged
    assert hw.tilt.type == "position" and hw.tilt.response.type == "first_order"
    rigid = hw.to_dict()
    ref = PAPER.to_dict()
    for section in ("geometry", "mass", "inertia", "friction", "environment"):
        assert rigid[section] == ref[section]
    check_plant(ModelPlant(hw), T=TS)
