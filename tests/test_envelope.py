"""Issue 9: the safety monitor, the chatter metrics, the hover reference, the MPC's feasible set
and the envelope sweep."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tiltrotor._config import ConfigError, from_table
from tiltrotor.control.feasible import feasible_extent, feasible_slice
from tiltrotor.control.outer import OuterController
from tiltrotor.scenario.scenario import Scenario, SquareTrajectory, load_scenario, peak_acceleration
from tiltrotor.sim.closed_loop import LostControl, run_closed_loop
from tiltrotor.sim.criteria import high_frequency_rms


def _hover(duration=6.0, position=(0.0, 0.0, 0.0), gamma=(0.0, 0.0), safety=None):
    data = load_scenario().to_dict()
    data["trajectory"] = {"type": "hover", "position": [1.0, -2.0, 3.0], "yaw": 0.5}
    data["simulation"]["duration"] = duration
    data["initial"] = {"position": list(position), "load_angles": list(gamma)}
    data["disturbance"] = []
    if safety:
        data["safety"] = safety
    return from_table(Scenario, data)


def test_old_scenarios_are_squares_and_hover_validates():
    assert isinstance(load_scenario().trajectory, SquareTrajectory)
    sc = _hover()
    assert sc.trajectory.type == "hover"
    assert peak_acceleration(sc.reference(), 10.0) == 0.0
    data = sc.to_dict()
    data["trajectory"]["type"] = "spiral"
    with pytest.raises(ConfigError, match="trajectory.type"):
        from_table(Scenario, data)
    data["trajectory"] = {"type": "hover", "position": [0.0, 0.0]}
    with pytest.raises(ConfigError, match="trajectory.position"):
        from_table(Scenario, data)


def test_hover_holds_its_position_and_heading():
    res = run_closed_loop(_hover(duration=4.0))
    x = res["x"]
    np.testing.assert_allclose(x[0, [0, 1, 2, 5]], [1.0, -2.0, 3.0, 0.5])
    assert np.abs(x[:, [0, 1, 2]] - [1.0, -2.0, 3.0]).max() < 1e-3
    assert np.abs(x[:, 5] - 0.5).max() < 1e-3


def test_safety_monitor_stops_with_one_line_and_keeps_the_data():
    sc = _hover(duration=10.0, position=(0.5, 0.0, 0.0), safety={"tilt_max": 0.08})
    with pytest.raises(LostControl) as exc:
        run_closed_loop(sc)
    msg = str(exc.value)
    assert msg.startswith("lost control at t = ") and "tilt = " in msg and "> 0.08 rad" in msg
    assert "\n" not in msg
    res = exc.value.results
    assert res.meta["status"] == "diverged" and res.meta["metrics"]["status"] == "diverged"
    t_stop = float(msg.split("t = ")[1].split(" s")[0])
    assert res["t"][-1] == pytest.approx(t_stop) and t_stop < 10.0
    phi, theta = res["x"][-1, 3], res["x"][-1, 4]
    assert np.arccos(np.cos(phi) * np.cos(theta)) > 0.08  # the last logged state is the violation
    assert np.isfinite(res["x"]).all()


def test_lost_control_cli_exit_3_writes_results(tmp_path):
    from tiltrotor.scenario.scenario import default_scenario_path

    sc = tmp_path / "tight.toml"
    base = default_scenario_path().read_text()
    sc.write_text(
        base.replace("position = [0.0, 0.0, 0.0]", "position = [0.5, 0.0, 0.0]")
        + "\n[safety]\ntilt_max = 0.05\n"
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tiltrotor.cli",
            "run",
            str(sc),
            "--out",
            str(tmp_path / "o"),
            "--quiet",
            "--no-figures",
            "--duration",
            "8",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tiltrotor: lost control at t = ")
    from tiltrotor.sim.results import Results

    assert Results.load(tmp_path / "o" / "results.nc").meta["status"] == "diverged"


def test_high_frequency_rms_of_known_signals():
    dt = 0.012
    t = np.arange(4167) * dt
    fast = 0.3 * np.sin(2 * np.pi * (1 / 0.12) * t)  # the outer-rate ripple, 8.33 Hz
    slow = 2.0 * np.sin(2 * np.pi * 0.5 * t) + 7.0
    sig = np.column_stack([fast + slow, slow])
    assert high_frequency_rms(sig, dt) == pytest.approx(0.3 / np.sqrt(2), rel=2e-2)
    assert high_frequency_rms(slow[:, None], dt) < 1e-2


def test_feasible_set_matches_qp_feasibility(design, plant):
    """Points just inside the computed X_N slice are QP-feasible, points just outside are not."""
    ctl = OuterController(plant.params, design.outer)
    iota, _ = design.outer.lpv.weights(np.zeros(2))
    ext = feasible_extent(ctl.mpc, iota)
    assert np.all(ext > 0) and ext[0] < 3 and ext[2] < 1
    poly = feasible_slice(ctl.mpc, iota, (0, 3), n_directions=24)
    c = poly.mean(axis=0)
    for v in poly[::3]:
        for scale, feasible in ((0.97, True), (1.03, False)):
            x0 = np.zeros(10)
            x0[[0, 3]] = c + scale * (v - c)
            ctl.mpc.reset()
            sol, _, _, _ = ctl.mpc.solve_at(iota, x0)
            # the hard QP: solved with no slack (outside X_N the soft problem has sigma > 0)
            hard_ok = sol.status == 1 and not sol.fallback and sol.slack == 0
            assert hard_ok == feasible, (v, scale, sol.status, sol.slack)


def test_quick_envelope_recovers_and_stops_cleanly(design):
    """The issue's acceptance on the largest cases: every required case recovers; the cases at
    and beyond E's boundary recover or are stopped by the safety monitor with one line."""
    from tiltrotor.analysis.envelope import run_envelope

    env = run_envelope(load_scenario(), design.config, design.params, design, quick=True)
    failed = [r["name"] for r in env["cases"] if r["required"] and not r["recovered"]]
    assert env["all_recovered"], failed
    for r in env["cases"]:
        assert r["status"] in ("completed", "diverged"), r
        if r["status"] == "diverged":
            assert r["message"].startswith("lost control at t = ") and "\n" not in r["message"]
        if r["kind"] == "gust":
            assert r["max_error"] <= 0.5
    names = {r["name"] for r in env["cases"]}
    assert {"x 0.8 m", "y 0.8 m", "diagonal 0.6 m", "gamma_1 0.4 rad", "gamma_2 0.4 rad"} <= names
    assert {"gust +x 4 N", "gust +y 4 N", "gust +z 4 N", "gust -z 4 N"} <= names
    fe = env["feasible_extent"]
    assert 0.2 < fe["dx"] < 3 and 0.1 < fe["dgamma_2"] < 1
    assert len(env["roa"]["points"]) == 15
    assert json.loads(json.dumps(env, default=float))  # serialisable


@pytest.mark.parametrize(
    "position,gamma",
    [((-0.18, 0.25, -0.24), (-0.08, -0.28)), ((0.6, -0.4, 0.0), (0.25, -0.25))],
)
def test_combined_offsets_and_swing_recover(position, gamma):
    """Offsets and a load swing together (found by a random sweep: the rate-limit-free plan
    once jumped the attitude by 0.3 rad and tilted past 1 rad in 0.34 s)."""
    from tiltrotor.analysis.envelope import _hover

    res = run_closed_loop(_hover(load_scenario(), position, gamma))
    m = res.metrics
    assert m["status"] == "completed" and m["no_nan"]
    err = np.linalg.norm(res["x"][:, 0:3] - res["ref"][:, 0:3], axis=1)
    assert err[res["t"] > 12.0].max() < 0.05


def test_attitude_commands_stay_within_the_configured_tilt(design, plant):
    import dataclasses

    cfg = dataclasses.replace(design.config.outer, tilt_max=0.1)
    outer = OuterController(plant.params, dataclasses.replace(design.outer, config=cfg))
    x = design.trim.x.copy()
    x[0] = 1.5  # far off: the MPC would command more than 0.1 rad
    out = outer.step(x, np.zeros((2, 3)), design.trim.u)
    assert max(abs(out.phi_d), abs(out.theta_d)) <= 0.1 + 1e-15
    assert outer.stats.attitude_saturated == 1


def test_a_released_swing_is_told_to_the_filter_as_its_prior_only():
    """The envelope's load-angle starts widen an estimator's load prior to the deflection; its
    estimate still starts hanging, every other case keeps the shipped prior, and a scenario
    without an estimator is unchanged (the paper's envelope)."""
    from tiltrotor.analysis.envelope import envelope_cases

    base = load_scenario("paper-mocap")
    shipped = base.estimator.initial_load
    for case in envelope_cases(base, quick=True):
        est = case.scenario.estimator
        if case.kind == "load":
            assert est.initial_load == pytest.approx(case.value)
            assert case.scenario.initial.load_angles != (0.0, 0.0)
        else:
            assert est.initial_load == shipped, case.name
    paper = load_scenario()
    for case in envelope_cases(paper, quick=True):
        assert case.scenario.estimator == paper.estimator, case.name


def test_a_released_swing_settles_through_the_filter(design):
    """gamma_1 0.4 rad on mocap-lab, no load sensor: with the shipped (hanging) prior the load
    settled in 15-17 s, beyond the recovery criterion; told the deflection, it recovers."""
    from tiltrotor.analysis.envelope import envelope_cases, run_case

    base = load_scenario("paper-mocap")
    case = next(c for c in envelope_cases(base, quick=True) if c.name == "gamma_1 0.4 rad")
    row = run_case(case, design.config, design.params, design)
    assert row["status"] == "completed" and row["recovered"], row
