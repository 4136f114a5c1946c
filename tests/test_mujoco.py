"""MuJoCo as a second engine: the exported MJCF has our dynamics (physical force model) and the
paper scenario flies the same on both engines; on the physical plant, with the cascade designed
for it, the paper scenario meets issue 23's bounds."""

import dataclasses

import numpy as np
import pytest
from actuator_support import with_lag, with_servo
from forces_support import physical_design, physical_params, random_configuration

from tiltrotor._config import ConfigError, from_table
from tiltrotor.cli import main
from tiltrotor.interfaces import check_plant
from tiltrotor.model import Q_NAMES, Plant, load_parameters
from tiltrotor.model.mjcf import QPOS_FROM_Q
from tiltrotor.model.params import PositionServo
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop

mujoco = pytest.importorskip("mujoco")


def _with_engine(scenario, engine):
    sim = dataclasses.replace(scenario.simulation, engine=engine)
    return dataclasses.replace(scenario, simulation=sim)


def test_our_accelerations_equal_mujocos_on_the_exported_mjcf(tmp_path, capsys):
    """200 random states, thrusts 0-15 N, servo torques, forces on vehicle and load."""
    out = tmp_path / "vehicle.xml"
    assert main(["export-mjcf", "--out", str(out)]) == 0
    assert "qpos = q[[0, 1, 2, 5, 4, 3, 6, 7, 9, 8]]" in capsys.readouterr().out
    model = mujoco.MjModel.from_xml_path(str(out))
    data = mujoco.MjData(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(model.njnt)]
    q_names = Q_NAMES
    assert names == [q_names[i] for i in QPOS_FROM_Q]
    load = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "load")
    ours = Plant(physical_params())
    rng = np.random.default_rng(2323)
    worst = 0.0
    for _ in range(200):
        q = random_configuration(rng)
        dq = rng.uniform(-2, 2, 10)
        u = np.concatenate([rng.uniform(0, 15, 2), rng.uniform(-0.05, 0.05, 2)])
        d = np.concatenate([rng.uniform(-4, 4, 3), rng.uniform(-1, 1, 3)])
        data.qpos[:], data.qvel[:], data.ctrl[:] = q[QPOS_FROM_Q], dq[QPOS_FROM_Q], u
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[0:3] = d[0:3]
        data.xfrc_applied[:] = 0.0
        data.xfrc_applied[load, 0:3] = d[3:6]
        mujoco.mj_forward(model, data)
        theirs = data.qacc[QPOS_FROM_Q]
        a = ours.accelerations(q, dq, u, d)
        worst = max(worst, float(np.abs(a - theirs).max() / np.abs(a).max()))
    assert worst <= 1e-9, worst
    # the paper's eq. (4) is not the MJCF's wrench: it differs at percent level
    paper = Plant(load_parameters())
    assert np.abs(paper.accelerations(q, dq, u, d) - theirs).max() > 1e-3 * np.abs(theirs).max()


def test_the_mujoco_plant_conforms_and_refuses_eq4():
    from tiltrotor.sim.mujoco_plant import MujocoPlant

    plant = MujocoPlant(physical_params(), dt=0.003)
    check_plant(plant)
    ours = Plant(physical_params()).trim()
    tr = plant.trim()
    np.testing.assert_allclose(tr.q, ours.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(tr.u, ours.u, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="physical"):
        MujocoPlant(load_parameters())
    with pytest.raises(ValueError, match="physical"):
        run_closed_loop(_with_engine(load_scenario().shortened(0.1), "mujoco"))
    data = load_scenario().to_dict()
    data["simulation"]["engine"] = "bullet"
    with pytest.raises(ConfigError, match="simulation.engine"):
        from_table(Scenario, data)


@pytest.fixture(scope="module")
def paper_on_both_engines():
    sc = load_scenario()
    p, design = physical_params(), physical_design()
    ours = run_closed_loop(sc, params=p, design=design)  # compiled loop, our model
    theirs = run_closed_loop(_with_engine(sc, "mujoco"), params=p, design=design)
    return ours, theirs


def test_the_paper_scenario_agrees_on_both_engines(paper_on_both_engines):
    ours, theirs = paper_on_both_engines
    assert ours.meta["loop"] == "compiled" and theirs.meta["loop"] == "python"
    assert "engine = 'mujoco'" in theirs.meta["loop_reason"]
    assert ours["x"].shape == theirs["x"].shape and ours["t"][-1] == pytest.approx(50.0, abs=0.012)
    assert np.abs(ours["x"] - theirs["x"]).max() <= 1e-6
    assert ours.meta["counters"] == theirs.meta["counters"]


def test_the_physical_plant_meets_the_bounds_with_the_cascade_designed_for_it(
    paper_on_both_engines,
):
    for res in paper_on_both_engines:
        m = res.metrics
        assert m["status"] == "completed"
        assert m["rms_xy"] <= 0.06 and m["rms_z"] <= 0.012 and m["rms_psi"] <= 0.015, m
        assert m["saturation_seconds"] == 0.0 and m["qp_fallbacks"] == 0


def test_animate_with_mujoco_or_says_why_not(tmp_path, capsys, monkeypatch):
    from tiltrotor.plots import mujoco_video

    res = run_closed_loop(load_scenario().shortened(0.2))
    path = res.save(tmp_path / "results.nc")
    out = tmp_path / "flight.gif"
    problem = mujoco_video.mujoco_renderer_problem()
    args = ["animate", str(path), "--renderer", "mujoco", "--out", str(out), "--quiet"]
    args += ["--fps", "10"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert out.is_file() and out.stat().st_size > 0
    assert ("MuJoCo frames" in text) == (problem is None)
    monkeypatch.setattr(mujoco_video, "mujoco_renderer_problem", lambda: "no GL here")
    assert main(args) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "unavailable" in ln]
    assert lines == ["MuJoCo rendering unavailable (no GL here): rendering with matplotlib"]


def test_both_engines_fly_plant_overrides_from_the_same_state():
    """[plant] overrides (a heavier load on a shorter rope): both engines start at the design's
    trim and fly the same (the MuJoCo engine started at the perturbed plant's own trim)."""
    sc = dataclasses.replace(
        load_scenario().shortened(1.2), plant={"mass.load": 1.5, "geometry.rope_length": 0.7}
    )
    p, design = physical_params(), physical_design()
    ours = run_closed_loop(sc, params=p, design=design)
    theirs = run_closed_loop(_with_engine(sc, "mujoco"), params=p, design=design)
    np.testing.assert_array_equal(ours["x"][0], theirs["x"][0])
    assert np.abs(ours["x"] - theirs["x"]).max() <= 1e-9


# --- actuator dynamics (issue 31, item 1): MuJoCo with the same rotor lag and servos ---

TS = 0.012  # one inner period of the shipped controller [s]


def _actuated(case):
    p = physical_params()
    second = {"type": "second_order", "omega_n": 40.0, "zeta": 0.7}
    return {
        "rotor lag": lambda: with_lag(p),
        "rotor lag with slew": lambda: with_lag(p, slew=50.0),
        "first-order servo": lambda: with_servo(p),
        "second-order servo, torque-limited": lambda: with_servo(p, second).replace(
            **{"actuators.tilt_torque_max": 0.02}
        ),
        "servo, lag, encoder, deadband": lambda: with_servo(
            with_lag(p), encoder_resolution_deg=360 / 4096, deadband_deg=0.1
        ),
    }[case]()


ACTUATED = (
    "rotor lag",
    "rotor lag with slew",
    "first-order servo",
    "second-order servo, torque-limited",
    "servo, lag, encoder, deadband",
)


@pytest.mark.parametrize("case", ACTUATED)
def test_mujocos_actuated_state_derivative_and_efforts_are_ours(case):
    """100 random states, thrust states and commands: MuJoCo's state derivative with its
    activations and callbacks, and what its actuators exert (MuJoCo's own actuator_force),
    against the actuated model's (model/actuators.py)."""
    from tiltrotor.model.actuators import actuated_xdot_function, pack_actuators
    from tiltrotor.model.dynamics import pack_parameters
    from tiltrotor.model.plant import ModelPlant
    from tiltrotor.sim.mujoco_plant import MujocoPlant

    params = _actuated(case)
    ours, theirs = ModelPlant(params), MujocoPlant(params)
    lagged = bool(ours.actuator_states)
    assert theirs.actuator_states == ours.actuator_states and theirs.model.na == 2 * lagged
    tr = ours.trim()
    f = actuated_xdot_function()
    p, a = pack_parameters(params), pack_actuators(params)
    rng = np.random.default_rng(3131)
    worst, limited = 0.0, 0
    for _ in range(100):
        x = tr.x + np.concatenate([0.2 * rng.standard_normal(10), 0.5 * rng.standard_normal(10)])
        u = tr.u + np.array([2.0, 2.0, 0.1, 0.1]) * rng.standard_normal(4)
        xa = np.concatenate([x, tr.u[:2] + 2.0 * rng.standard_normal(2)])
        d = np.concatenate([rng.uniform(-4, 4, 3), rng.uniform(-1, 1, 3)])
        want, effort = (np.asarray(v).ravel() for v in f(xa, u, d, p, a))
        xa = xa if lagged else x
        got = theirs.xdot(xa, u, d[:3], d[3:])
        scale = np.abs(want).max()
        worst = max(worst, np.abs(got - want[: xa.size]).max() / scale)
        worst = max(worst, np.abs(theirs.data.actuator_force - effort).max() / scale)
        limited += np.any(np.abs(effort[2:]) == params.tilt_torque_max)
    assert worst <= 1e-12, worst
    # the torque-limited servo hits its limit at some of these states, the others never
    assert (limited > 0) == (params.tilt_torque_max < 1.0), limited


@pytest.mark.parametrize("case", ACTUATED)
def test_the_actuated_mujoco_plant_flies_our_model_open_loop(case):
    """Command steps for 1 s from the hover trim (thrusts, and the tilt angles of position
    servos): every state and effort agrees with our model's; the plant conforms, its trim
    commands hold the hover, and MuJoCo's global callbacks are its own only while it steps."""
    from tiltrotor.model.plant import ModelPlant
    from tiltrotor.sim.mujoco_plant import MujocoPlant

    params = _actuated(case)
    ours, theirs = ModelPlant(params), MujocoPlant(params)
    check_plant(theirs, T=TS)
    tr, trm = ours.trim(), theirs.trim()
    np.testing.assert_allclose(trm.u, tr.u, rtol=0, atol=1e-9)  # angles with position servos
    np.testing.assert_array_equal(theirs.actuator_trim(trm), trm.u[: len(ours.actuator_states)])
    x = np.concatenate([tr.x, ours.actuator_trim(tr)])
    xm, z3 = x.copy(), np.zeros(3)
    # thrust steps, and the servo torque held or (position servos) tilt-angle steps
    steps = [np.array([1.0, -1.0, 0.1, -0.05]), np.array([-0.5, 0.8, -0.1, 0.08])]
    servo = float(isinstance(params.tilt, PositionServo))
    keep = np.array([1.0, 1.0, servo, servo])
    assert mujoco.get_mjcb_control() is None and mujoco.get_mjcb_act_dyn() is None
    worst = 0.0
    for k in range(round(1.0 / TS)):
        u = tr.u + keep * steps[(k // 20) % 2]
        x = ours.step(x, u, z3, z3, TS)
        xm = theirs.step(xm, u, z3, z3, TS)
        worst = max(
            worst, np.abs(x - xm).max(), np.abs(ours.last_effort - theirs.last_effort).max()
        )
    assert mujoco.get_mjcb_control() is None and mujoco.get_mjcb_act_dyn() is None
    assert worst <= 1e-9 * max(1.0, np.abs(x).max()), worst
    assert np.abs(x[:20] - tr.x).max() > 1e-2  # the steps moved the vehicle


def test_mujoco_integrates_the_rotor_lag_with_its_rk4():
    """Thrust steps up on one rotor and down on the other, from the hover: MuJoCo's activation
    follows RK4's amplification factor of each linear lag, 1 - z + z^2/2 - z^3/6 + z^4/24 per
    step of z = dt / tau, exactly; and what the rotors exert is the thrust state."""
    from tiltrotor.sim.mujoco_plant import MujocoPlant

    up, down = 0.03, 0.05
    plant = MujocoPlant(with_lag(physical_params(), up, down), dt=1e-3)
    tr = plant.trim()
    f0 = plant.actuator_trim(tr)
    u = tr.u + np.array([1.0, -1.0, 0.0, 0.0])
    x, z3 = np.concatenate([tr.x, f0]), np.zeros(3)
    z = plant.dt / np.array([up, down])
    rk4 = 1 - z + z**2 / 2 - z**3 / 6 + z**4 / 24
    for k in range(1, 6):
        before = x[20:].copy()
        x = plant.step(x, u, z3, z3, TS)
        np.testing.assert_allclose(x[20:], u[:2] + (f0 - u[:2]) * rk4 ** (12 * k), 0, 1e-12)
        np.testing.assert_array_equal(plant.last_effort, np.concatenate([before, tr.u[2:]]))


def test_the_paper_scenario_with_a_rotor_lag_agrees_on_both_engines():
    """The paper scenario (50 s) on the physical vehicle with PX4's x500 rotor lag (12.5 ms up,
    25 ms down; the cascade does not know it): the compiled loop on our model and the
    scenario's MuJoCo engine fly the same states, thrust states and efforts."""
    p, design = physical_params(), physical_design()
    vehicle = with_lag(p, 0.0125, 0.025)
    sc = load_scenario()
    ours = run_closed_loop(sc, params=p, vehicle=vehicle, design=design)
    theirs = run_closed_loop(_with_engine(sc, "mujoco"), params=p, vehicle=vehicle, design=design)
    assert ours.meta["loop"] == "compiled" and "engine = 'mujoco'" in theirs.meta["loop_reason"]
    assert theirs.metrics["status"] == "completed" and ours["x"].shape == theirs["x"].shape
    for key in ("x", "u", "rotor_thrust", "effort"):
        assert np.nanmax(np.abs(ours[key] - theirs[key])) <= 1e-9, key
    assert ours.meta["counters"] == theirs.meta["counters"]
    # the thrust lags its command on MuJoCo too (the effort is the thrust state)
    lag = np.abs(theirs["rotor_thrust"][1:-1] - theirs["u"][:-2, :2]).max()
    assert lag > 1e-2, lag


def test_export_mjcf_says_when_the_vehicles_actuators_are_not_in_the_file(tmp_path, capsys):
    assert main(["export-mjcf", "--params", "hardware", "--out", str(tmp_path / "hw.xml")]) == 0
    out = capsys.readouterr().out
    assert "note: the file's actuators are ideal" in out and "MujocoPlant" in out
    assert main(["export-mjcf", "--out", str(tmp_path / "paper.xml")]) == 0
    assert "note:" not in capsys.readouterr().out
