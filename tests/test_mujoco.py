"""MuJoCo as a second engine: the exported MJCF has our dynamics (physical force model) and the
paper scenario flies the same on both engines; on the physical plant, with the cascade designed
for it, the paper scenario meets issue 23's bounds."""

import dataclasses

import numpy as np
import pytest
from forces_support import physical_design, physical_params, random_configuration

from tiltrotor._config import ConfigError, from_table
from tiltrotor.cli import main
from tiltrotor.interfaces import check_plant
from tiltrotor.model import Q_NAMES, Plant, load_parameters
from tiltrotor.model.mjcf import QPOS_FROM_Q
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
