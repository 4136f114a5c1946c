"""identify-w (issue 21): W fitted from the loop's own residuals, written with its provenance."""

import json

import numpy as np
import pytest

from tiltrotor.analysis.identify import ERROR_NAMES, identify_w, write_controller
from tiltrotor.control.config import default_controller_path, load_controller_config


def test_w_is_the_per_component_quantile_and_says_what_it_covers():
    rng = np.random.default_rng(2)
    a = rng.normal(0, 0.01, (500, 10))
    b = rng.normal(0, 0.02, (300, 10))
    ident = identify_w([("a", a), ("b", b), ("empty", np.zeros((0, 10)))], 0.99, np.full(10, 0.01))
    pooled = np.abs(np.vstack([a, b]))
    np.testing.assert_allclose(ident.W, np.quantile(pooled, 0.99, axis=0, method="higher"))
    assert ident.n_steps == 800 and ident.flights == ["a", "b"]
    inside = (pooled <= ident.W).all(axis=1).mean()
    assert ident.joint_coverage == pytest.approx(inside)
    for j, name in enumerate(ERROR_NAMES):  # each component covers at least its quantile
        assert ident.per_component[name]["inside"] >= 0.99
        assert ident.per_component[name]["max"] == pytest.approx(pooled[:, j].max())
    assert ident.shipped_inside == pytest.approx((pooled <= 0.01).all(axis=1).mean())
    with pytest.raises(ValueError, match="coverage"):
        identify_w([("a", a)], 1.5)
    with pytest.raises(ValueError, match="no residuals"):
        identify_w([("a", np.zeros((0, 10)))])


def test_the_written_controller_carries_w_and_its_provenance(tmp_path):
    rng = np.random.default_rng(3)
    ident = identify_w([("f", rng.normal(0, 0.05, (200, 10)))], 0.999)
    path = write_controller(default_controller_path(), ident, tmp_path / "c.toml")
    cfg = load_controller_config(path)
    np.testing.assert_allclose(cfg.outer.W, ident.W, rtol=1e-5)
    text = path.read_text()
    assert "identified by `tiltrotor identify-w`" in text and "200 outer steps" in text
    side = json.loads((tmp_path / "c.toml.json").read_text())
    assert side["n_steps"] == 200 and side["revision"] == ident.revision
    # everything else as shipped
    shipped = load_controller_config()
    assert cfg.outer.E == shipped.outer.E and cfg.inner == shipped.inner


def test_identify_w_cli_flies_the_set_and_fits_w(tmp_path, monkeypatch, capsys):
    """The command on two short flights (the full set is the shipped scenarios and the
    envelope's recoveries): the residuals of a flight are e_{k+1} - prediction_k."""
    from tiltrotor import cli
    from tiltrotor.analysis import identify
    from tiltrotor.scenario.scenario import load_scenario

    short = [
        ("paper 6 s", load_scenario().shortened(6.0)),
        ("windy 4 s", load_scenario("windy").shortened(4.0)),
    ]
    monkeypatch.setattr(identify, "identification_flights", lambda quick=False: short)
    out = tmp_path / "c.toml"
    assert cli.main(["identify-w", "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)["identification"]
    assert res["flights"] == ["paper 6 s", "windy 4 s"]
    assert res["n_steps"] == (50 - 1) + (34 - 1)  # outer steps minus one per flight
    assert load_controller_config(out).outer.W == pytest.approx(res["W"], rel=1e-5)


def test_the_tightening_left_of_e_and_v_matches_the_reachable_sets(design):
    """E minus R_Np and V minus K R_{Np-1} from the online QP's tightening, against the supports
    of the vertex reachable sets summed directly; a W too large leaves them empty."""
    from tiltrotor.analysis.identify import tightening_with

    o = design.outer
    cfg = o.config
    W = np.array(cfg.W) * 3.0
    Np = cfg.Np
    hE, hV = np.zeros((4, 4)), np.zeros((4, 2))
    for i in range(4):
        Af = o.lpv.A[i] + o.lpv.B[i] @ o.K_vertices[i]
        M = np.eye(10)
        for j in range(Np):
            if j < Np - 1:
                hV[i] += np.abs(o.K_vertices[i] @ M) @ W
            hE[i] += np.abs(M[:4]) @ W
            M = Af @ M
    t = tightening_with(design, W)
    np.testing.assert_allclose(t["E_left"], np.array(cfg.E) - hE.max(axis=0), atol=1e-10)
    np.testing.assert_allclose(t["V_left"], np.array(cfg.V) - hV.max(axis=0), atol=1e-9)
    assert not t["empty"]
    assert tightening_with(design, np.array(cfg.W) * 40.0)["empty"]


@pytest.fixture(scope="module")
def shipped_residuals():
    """The residuals of the identification flights with the shipped controller (once)."""
    from tiltrotor.analysis.identify import fly_residuals, identification_flights
    from tiltrotor.control.design import get_design
    from tiltrotor.model import load_parameters

    cfg, params = load_controller_config(), load_parameters()
    return fly_residuals(identification_flights(), cfg, params, get_design(params, cfg)[0])


@pytest.mark.parametrize(("name", "coverage"), [("corridor", 0.86), ("fragile-load", 0.79)])
def test_the_demonstration_campaigns_fly_the_w_they_say_and_it_designs(
    name, coverage, shipped_residuals
):
    """The corridor and fragile-load campaigns (issue 21, item 5): the tube's W is the one
    ``identify-w --coverage`` fits with the shipped controller (to the 4 digits written), every
    controller shares one design that exists with the campaign's E, and the three are judged on
    that E (not the shipped one)."""
    from tiltrotor.campaign import Plan, load_campaign
    from tiltrotor.control.design import get_design

    camp, base = load_campaign(name)
    plan = Plan(camp, base, runs=1)
    assert set(plan.controller_names) == {"tube", "nominal", "lqr"}
    cfgs = {c: plan.config_table(c, plan.values(0)) for c in plan.controller_names}
    shipped = load_controller_config()
    for c, cfg in cfgs.items():
        assert cfg.outer.E != shipped.outer.E
        assert cfg.outer.E == cfgs["tube"].outer.E and cfg.outer.W == cfgs["tube"].outer.W, c
    design, _ = get_design(plan.params, cfgs["tube"])  # raises if the terminal set is empty
    assert design.outer.summary()["terminal_certified"]
    ident = identify_w(shipped_residuals, coverage)
    np.testing.assert_allclose(cfgs["tube"].outer.W, ident.W, rtol=5e-4, atol=1e-9)


def test_best_coverage_finds_the_edge_where_the_design_stops():
    """The bisection against a design criterion known in closed form (W designs iff its first
    component is at most 0.3, on residuals uniform in [0, 1]): the edge is the 0.3 quantile,
    found to the bracket's resolution; a bracket that designs at its top, or not at its bottom,
    says so."""
    from tiltrotor.analysis.identify import best_coverage

    rng = np.random.default_rng(5)
    sets = [("a", rng.uniform(-1, 1, (4000, 10)))]
    res = best_coverage(
        sets, None, None, lo=0.05, hi=0.999, steps=10, designs=lambda W: W[0] <= 0.3
    )
    assert res["coverage"] <= res["upper"] and res["upper"] - res["coverage"] < 1e-3
    w = np.abs(sets[0][1][:, 0])
    assert np.quantile(w, res["coverage"], method="higher") <= 0.3
    assert np.quantile(w, res["upper"], method="higher") > 0.3
    assert abs(res["coverage"] - 0.3) < 0.02
    assert res["tried"][0] == (0.999, False)
    top = best_coverage(sets, None, None, designs=lambda W: True)
    assert top["coverage"] == 0.999 and top["upper"] is None and len(top["tried"]) == 1
    none = best_coverage(sets, None, None, designs=lambda W: False)
    assert none["coverage"] is None and none["W"] is None
    with pytest.raises(ValueError, match="bracket"):
        best_coverage(sets, None, None, lo=0.9, hi=0.5)


def test_the_shipped_residual_second_moment_is_the_one_identify_w_fits(shipped_residuals):
    """``[outer] w_second_moment`` (the stochastic tube's residual distribution, issue 34) is
    E[w w'] over the identification flights with the shipped controller (to the 6 digits
    written), and those residuals are far from Gaussian (the reason for the Chebyshev PRS)."""
    ident = identify_w(shipped_residuals, 0.999)
    shipped = np.array(load_controller_config().outer.w_second_moment)
    np.testing.assert_allclose(shipped, ident.second_moment, rtol=1e-5, atol=1e-11)
    assert ident.excess_kurtosis.min() > 20.0


def test_the_identification_flies_the_state_feedback_scenarios_only():
    """W is the full-state loop's: every shipped scenario whose controller reads the state is
    flown, none that flies through an estimator (its residuals hold the estimation error)."""
    from tiltrotor.analysis.identify import identification_flights
    from tiltrotor.scenario.scenario import load_scenario, shipped_scenarios

    names = {n for n, _ in identification_flights(quick=True) if not n.startswith("envelope: ")}
    estimated = {n for n in shipped_scenarios() if load_scenario(n).estimator.type != "none"}
    assert estimated  # the shipped sensor profiles' scenarios exist
    assert names == set(shipped_scenarios()) - estimated
