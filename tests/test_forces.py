"""The force-model switch ``[forces] model = "paper" | "physical"``.

``physical`` must equal an independent Newton-Euler sum of the rotor wrenches (tests/
forces_support.py); ``paper`` must stay eq. (4) as printed, with the left group on its own arms
d_C3; the trim, both closed loops and the C export must work with either model, and the design
cache must tell them apart.
"""

import numpy as np
import pytest
from forces_support import (
    newton_euler_generalized_force,
    physical_design,
    physical_params,
    random_configuration,
)

from tiltrotor._config import ConfigError
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import design_key
from tiltrotor.model import ParameterError, Plant, load_parameters, load_plant
from tiltrotor.model.params import default_parameter_path
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop


def _eq4(q, u, p):
    """Eq. (4) as printed (thrust and torque vectors in B), retyped here, the left group's arms
    from d_C3."""
    sb, cb = np.sin(p.beta), np.cos(p.beta)
    ar, al = q[6], q[7]
    sr, cr, sl, cl = np.sin(ar), np.cos(ar), np.sin(al), np.cos(al)
    dyr, dzr = abs(p.d_C2[1]), p.d_C2[2]
    dyl, dzl = abs(p.d_C3[1]), p.d_C3[2]
    kd = p.k_d
    tr = np.array([-cr * cb * dyr - kd * sr, sr * dzr + kd * cr * sb, sr * dyr + kd * cr * cb])
    tl = np.array([cl * cb * dyl + kd * sl, sl * dzl - kd * cl * sb, -sl * dyl - kd * cl * cb])
    phi, th = q[3], q[4]
    W = np.array(
        [
            [1, 0, -np.sin(th)],
            [0, np.cos(phi), np.sin(phi) * np.cos(th)],
            [0, -np.sin(phi), np.cos(phi) * np.cos(th)],
        ]
    )
    return W.T @ (tr * u[0] + tl * u[1])


def test_physical_generalized_forces_equal_the_newton_euler_sum():
    p = physical_params()
    plant = Plant(p)
    rng = np.random.default_rng(23)
    for _ in range(100):
        q = random_configuration(rng)
        u = np.concatenate([rng.uniform(0, 15, 2), rng.uniform(-0.2, 0.2, 2)])
        ours = plant.input_matrix(q) @ u
        ref = newton_euler_generalized_force(q, u, p)
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_the_paper_model_is_eq4_as_printed_and_differs_from_the_physical_one():
    paper, phys = Plant(load_parameters()), Plant(physical_params())
    rng = np.random.default_rng(4)
    diff = []
    for _ in range(50):
        q = random_configuration(rng)
        u = np.concatenate([rng.uniform(0, 15, 2), rng.uniform(-0.2, 0.2, 2)])
        Bp, Bf = paper.input_matrix(q), phys.input_matrix(q)
        np.testing.assert_allclose((Bp @ u)[3:6], _eq4(q, u, paper.params), rtol=0, atol=1e-13)
        # only the moments on phi, theta, psi differ: forces and servo columns agree exactly
        np.testing.assert_array_equal(np.delete(Bp, [3, 4, 5], axis=0), np.delete(Bf, [3, 4, 5], 0))
        np.testing.assert_array_equal(Bp[:, 2:], Bf[:, 2:])
        diff.append(np.abs((Bp - Bf)[3:6] @ u).max())
    assert max(diff) > 0.05  # tenths of a newton-metre at large tilts (issue 23: up to 0.65)


def test_the_left_group_uses_its_own_arms():
    """A vehicle whose left group sits elsewhere (d_C3) moves the left thrust's arms, in both
    models (the paper's d^y, d^z of eq. (4) came from d_C2 for both groups before)."""
    base = load_parameters()
    moved = base.replace(**{"geometry.d_C3": [0.00077, 0.30, 0.06]})
    q = np.zeros(10)
    q[6:8] = 0.2, -0.3
    u = np.array([0.0, 10.0, 0.0, 0.0])  # the left rotor alone
    for forces in ("paper", "physical"):
        a = Plant(base.with_forces(forces)).input_matrix(q) @ u
        b = Plant(moved.with_forces(forces)).input_matrix(q) @ u
        assert np.abs(a[3:6] - b[3:6]).max() > 1e-2, forces
    np.testing.assert_allclose(
        (Plant(moved).input_matrix(q) @ u)[3:6], _eq4(q, u, moved), rtol=0, atol=1e-13
    )


def test_trims_of_both_models():
    """Issue 23's numbers: the physical trim pitches less (theta -0.0275 rad vs -0.0412)."""
    tp = load_plant().trim().as_dict()
    tf = load_plant(forces="physical").trim().as_dict()
    assert tp["theta"] == pytest.approx(-0.04125, abs=1e-4)
    assert tp["gamma_2"] == pytest.approx(0.04125, abs=1e-4)
    assert tf["theta"] == pytest.approx(-0.0275, abs=1e-4)
    assert tf["alpha_R"] == pytest.approx(0.0276, abs=1e-4)
    assert tf["alpha_L"] == pytest.approx(0.0271, abs=1e-4)
    assert tf["gamma_2"] == pytest.approx(0.0275, abs=1e-4)
    for key in ("f_R", "f_L"):
        assert abs(tp[key] - tf[key]) < 5e-4
    # the net pitch moment eq. (4) omits at its own trim [N m]
    paper = load_plant()
    tr = paper.trim()
    phys = Plant(physical_params())
    extra = (phys.input_matrix(tr.q) - paper.input_matrix(tr.q)) @ tr.u
    assert extra[4] == pytest.approx(0.0238, abs=5e-4)


def test_the_force_model_is_a_validated_parameter(tmp_path):
    p = load_parameters()
    assert p.forces == "paper" and list(p.spin) == [-1, 1]
    f = p.with_forces("physical")
    assert f.forces == "physical" and f != p and f.fingerprint() != p.fingerprint()
    assert type(p).from_dict(f.to_dict()) == f
    config = load_controller_config()
    assert design_key(p, config) != design_key(f, config)
    with pytest.raises(ParameterError, match=r"forces\.model"):
        p.replace(**{"forces.model": "exact"})
    with pytest.raises(ParameterError, match=r"forces\.spin\[1\]"):
        p.replace(**{"forces.spin": [1, 0]})
    # a file without [forces] is the paper's model (the shipped file's, the one source of defaults)
    text = default_parameter_path().read_text()
    assert text.count("[forces]") == 1
    no_forces = tmp_path / "no_forces.toml"
    no_forces.write_text(text.split("[forces]")[0])
    assert load_parameters(no_forces) == p
    with pytest.raises((ParameterError, ConfigError), match="forces"):
        load_parameters(forces="fast")


def test_the_design_for_the_physical_plant_uses_its_trim_and_model():
    d = physical_design()
    tf = Plant(physical_params()).trim()
    np.testing.assert_array_equal(d.trim.q, tf.q)
    assert d.params.forces == "physical"
    np.testing.assert_allclose(d.outer.lpv.gamma_eq[1], tf.q[9], atol=1e-6)


def test_both_loops_fly_the_physical_model_alike():
    sc = load_scenario().shortened(3.0)
    p = physical_params()
    a = run_closed_loop(sc, params=p, design=physical_design(), loop="python")
    b = run_closed_loop(sc, params=p, design=physical_design(), loop="compiled")
    assert b.meta["loop"] == "compiled" and a.meta["loop"] == "python"
    assert np.abs(a["x"] - b["x"]).max() <= 1e-9 * max(1.0, np.abs(a["x"]).max())
    assert a.meta["plant_parameters"]["forces"]["model"] == "physical"
    # the loop starts at the physical trim: no initial pitch acceleration
    assert np.abs(a["x"][1, 13]) < 1e-6


def test_the_c_export_carries_the_physical_design(tmp_path):
    """export-c writes the library the compiled loop flew above (its commands equal the Python
    controller's there, and test_export.py builds and checks that code with ``make check``),
    with the physical design's trim and the Python controller's replayed commands."""
    from tiltrotor.native.export import export_c
    from tiltrotor.native.library import NativeCascade

    sc = load_scenario().shortened(0.5)
    p, d, config = physical_params(), physical_design(), load_controller_config()
    res = run_closed_loop(sc, params=p, design=d)
    ref = sc.reference()
    refs = np.array([ref(float(t)) for t in res["t"][:-1]])
    export_c(tmp_path, p, d, config, res["x"][:-1], refs)
    native = NativeCascade(p, d, config)
    for name in ("tiltrotor.c", "tr_config.h", "tr_gen_outer.c", "tr_gen_inner.c"):
        assert (tmp_path / name).read_text() == native.sources.files[name], name
    paper = NativeCascade(load_parameters(), _paper_design(), config)
    assert paper.sources.files["tr_config.h"] != native.sources.files["tr_config.h"]
    rows = np.loadtxt(tmp_path / "check" / "flight.txt", skiprows=1)
    np.testing.assert_allclose(rows[:, 40:44], res["u"][:-1], rtol=0, atol=1e-9)


def _paper_design():
    from tiltrotor.control.design import get_design

    return get_design(load_parameters(), load_controller_config())[0]
