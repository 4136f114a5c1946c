"""Closed loop on a shortened paper scenario: acceptance bounds, results files, plotting, scenarios."""

import copy

import numpy as np
import pytest

from tiltrotor._config import ConfigError, from_table, read_toml
from tiltrotor.analysis.robustness import within_bounds
from tiltrotor.scenario.scenario import Scenario, default_scenario_path, load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.results import Results

# First leg with the climb, the first corner with its 90 deg yaw turn, and the x disturbance.
SHORT = 16.0


@pytest.fixture(scope="module")
def short_run():
    return run_closed_loop(load_scenario().shortened(SHORT))


def test_acceptance_on_shortened_paper_scenario(short_run):
    m = short_run.meta["metrics"]
    assert m["no_nan"]
    assert m["saturation_seconds"] == 0.0
    assert m["qp_fallbacks"] == 0
    assert m["E_violations"] == 0 and m["V_violations"] == 0
    assert within_bounds(m)  # rms_xy <= 0.15, rms_z <= 0.05, rms_psi <= 0.05, max|dgamma| <= 0.3
    # issue 9: paper-scenario bounds, and no servo chatter above 5 Hz
    assert m["rms_xy"] <= 0.06 and m["rms_z"] <= 0.012 and m["rms_psi"] <= 0.015
    assert m["tilt_torque_hf_rms"] <= 5e-4 and m["status"] == "completed"
    # The run really moved: the first leg (4 m), the climb (1 m) and the yaw turn happened.
    x = short_run["x"]
    assert x[:, 0].max() > 3.9 and x[-1, 2] > 0.95 and x[-1, 5] > 1.5
    assert np.abs(short_run["d"][:, 0]).max() >= 1.0


def test_integration_step_does_not_change_the_result():
    sc = load_scenario().shortened(6.0)
    import dataclasses

    fine = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, plant_dt=0.001))
    a = run_closed_loop(sc).meta["metrics"]
    b = run_closed_loop(fine).meta["metrics"]
    for k in ("rms_xy", "rms_z", "rms_psi", "max_gamma_dev"):
        assert abs(a[k] - b[k]) < 1e-6 * max(1.0, b[k])


def test_results_file_round_trip_and_plot_without_simulating(
    short_run, tmp_path, monkeypatch, capsys
):
    path = short_run.save(tmp_path / "r.nc")
    loaded = Results.load(path)
    # every metric kept, a NaN (one not defined for the run: no estimator) as a NaN
    np.testing.assert_equal(loaded.meta["metrics"], short_run.meta["metrics"])
    for k, v in short_run.arrays.items():
        np.testing.assert_array_equal(loaded[k], v)
    for key in (
        "scenario",
        "controller_config",
        "plant_parameters",
        "versions",
        "git_revision",
        "seed",
    ):
        assert key in loaded.meta
    import tiltrotor.model.simulate as simulate
    import tiltrotor.sim.closed_loop as cascade
    from tiltrotor.cli import main

    def forbidden(*a, **k):
        raise AssertionError("plotting must not simulate")

    monkeypatch.setattr(cascade, "run_closed_loop", forbidden)
    monkeypatch.setattr(simulate.PlantSimulator, "step", forbidden)
    # `tiltrotor plot` in this process (the file alone draws every figure, nothing simulates);
    # the command's own process, `python -m tiltrotor.cli`, is what every other CLI test runs
    assert main(["plot", str(path), "--out", str(tmp_path / "f")]) == 0
    assert "12 figures" in capsys.readouterr().out
    names = {p.name for p in (tmp_path / "f").iterdir()}
    for fig in (
        "fig2_flight3d",
        "fig3_disturbances",
        "fig4_regulated",
        "fig5_other_dof",
        "fig6_inputs",
        "tube",
    ):
        assert f"{fig}.png" in names and f"{fig}.pdf" in names


def test_results_file_is_a_self_describing_dataset(short_run, tmp_path):
    import xarray as xr

    path = short_run.save(tmp_path / "r.nc")
    with xr.open_dataset(path) as ds:
        # named coordinates and units, one time base and the outer-step axis
        assert list(ds["x"].dims) == ["time", "state"]
        assert ds["state"].values[8] == "gamma_1" and ds["state_units"].values[18] == "rad/s"
        np.testing.assert_array_equal(ds["x"].sel(state="z").values, short_run["x"][:, 2])
        assert ds["u"].sel(input="f_R").size == ds["time"].size
        assert ds["time"].attrs["units"] == "s" and ds["d"].attrs["units"] == "N"
        assert list(ds["outer_tight_E"].dims) == ["outer_time", "horizon", "E_axis"]
        assert ds["outer_time"].size == ds["outer_error"].shape[0]
        np.testing.assert_allclose(ds["outer_time"].values[1] - ds["outer_time"].values[0], 0.12)
        # provenance as attributes
        assert ds.attrs["status"] == "completed" and ds.attrs["seed"] == 0
        assert len(ds.attrs["git_revision"]) > 0 and "meta_controller_config" in ds.attrs
    # that the saved file alone draws every figure: the round trip's `tiltrotor plot` above


@pytest.fixture
def paper_table():
    return read_toml(default_scenario_path())


def _bad(table, path, value):
    t = copy.deepcopy(table)
    node = t
    *head, last = path
    for key in head:
        node = node[key]
    node[last] = value
    return t


@pytest.mark.parametrize(
    "path,value,field",
    [
        (("simulation", "duration"), -5.0, "simulation.duration"),
        (("trajectory", "side"), float("nan"), "trajectory.side"),
        (("trajectory", "leg_time"), 2.0, "trajectory.leg_time"),  # 4 m in 2 s: |a| > 1 m/s^2
        (("trajectory", "sidee"), 1.0, "trajectory.sidee"),
        (("disturbance", 0, "channel"), "w", "disturbance[0].channel"),
        (("initial", "position"), [0.0, 0.0], "initial.position"),
    ],
)
def test_bad_scenarios_name_the_field(paper_table, path, value, field):
    with pytest.raises(ConfigError) as exc:
        from_table(Scenario, _bad(paper_table, path, value))
    assert field in str(exc.value)


def test_unknown_section(paper_table):
    t = copy.deepcopy(paper_table)
    t["wind"] = {}
    with pytest.raises(ConfigError, match="wind: unknown key"):
        from_table(Scenario, t)


def test_paper_scenario_is_demanding():
    sc = load_scenario()
    tr = sc.trajectory
    assert tr.side >= 4 and tr.side / tr.leg_time >= 0.5 and tr.climb >= 1
    for ch in ("x", "y", "z"):
        pulses = [p for p in sc.disturbance if p.channel == ch]
        assert pulses and max(abs(p.amplitude) for p in pulses) >= 1.0
        assert max(p.hold + p.ramp for p in pulses) >= 10.0


def test_two_runs_of_a_scenario_are_bit_identical():
    sc = load_scenario().shortened(3.0)
    a, b = run_closed_loop(sc), run_closed_loop(sc)
    assert a.arrays.keys() == b.arrays.keys()
    for name in a.arrays:
        if name.startswith("t_") and name != "t_outer_log":
            continue  # wall-clock timings
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
