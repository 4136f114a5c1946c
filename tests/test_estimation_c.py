"""The EKF in the compiled loop (``tr_ekf.c``) against the Python loop's filter (issue 32).

The Python loop and :class:`~tiltrotor.sim.estimator.ExtendedKalmanFilter` are the reference;
the compiled loop evaluates the same readings (their draws made in Python, handed in as
tables) and runs the same generated functions, with its own buffer, re-run and gate in C.

With the filter's own type subclassed, the Python loop flies it with the compiled cascade:
then only the filter and the sensors differ between the loops, and every log must agree to
1e-9 (in practice they are bit-identical). Against the Python cascade (DAQP), the loops differ
by rounding from the first QP on, and the tilt encoder's quantisation without noise makes the
closed loop amplify that (a 1e-12 change of the start grows about tenfold every 0.15 s on
mocap-lab; with a 1e-12 rad resolution it does not grow): there they agree to 1e-9 on short
flights only.
"""

from __future__ import annotations

import numpy as np
import pytest

from tiltrotor._config import from_table
from tiltrotor.model.params import load_parameters
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.scenario.sensors import delayed_rows
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.estimator import ExtendedKalmanFilter

TOL = 1e-9
_LOGS = ("x", "estimate_", "innovation_", "nis_", "nees_")


class _SameFilter(ExtendedKalmanFilter):
    """The built-in filter under another type: it flies the Python loop."""


def _python_filter(scenario: Scenario, delay_steps: int = 0):
    """The run of ``scenario`` by the Python loop, its filter in Python, the cascade compiled
    (its buffer as deep as the readings' delays, ``delay_steps`` of a noise entry's added)."""
    rows = delayed_rows(scenario.sensors(), delay_steps * 12.0)  # [ms] at Ts = 12 ms
    ekf = _SameFilter(scenario.estimator, rows, load_parameters(), 0.012)
    return run_closed_loop(scenario, estimator=ekf)


def _assert_agree(py, c, nis_rtol=0.0) -> None:
    assert c.meta["loop"] == "compiled" and py.meta["loop"] == "python"
    logs = sorted(k for k in py.arrays if k.startswith(_LOGS))
    assert {"x_estimate", "estimate_variance", "estimate_extra", "nis_imu", "nees_state"} <= set(
        logs
    )
    assert logs == sorted(k for k in c.arrays if k.startswith(_LOGS))
    for key in [*logs, "u"]:
        a, b = py[key], c[key]
        assert a.shape == b.shape, key
        assert np.array_equal(np.isnan(a), np.isnan(b)), f"{key}: other samples logged"
        rtol = nis_rtol if key.startswith("nis_") else 0.0
        np.testing.assert_allclose(
            np.nan_to_num(b), np.nan_to_num(a), rtol=rtol, atol=TOL, err_msg=key
        )
    counters = py.meta["counters"]
    counted = [k for k in counters if k.startswith(("estimator_", "imu_")) or "dropped" in k]
    assert "estimator_rejected_velocity" in counted and "imu_saturated_readings" in counted
    assert {k: counters[k] for k in counted} == {k: c.meta["counters"][k] for k in counted}


@pytest.mark.parametrize(("name", "duration"), [("paper-mocap", 1.5), ("paper-rtk", 1.2)])
def test_the_compiled_filter_is_the_python_filter_on_the_shipped_scenarios(name, duration):
    sc = load_scenario(name).shortened(duration)
    py, c = _python_filter(sc), run_closed_loop(sc)
    _assert_agree(py, c)
    assert c.meta["counters"]["estimator_accepted_imu"] == c["x"].shape[0] - 1
    if name == "paper-rtk":  # fixes 110 ms late: fused at their own step, the filter run again
        assert c.meta["counters"]["estimator_accepted_position"] >= 4


def test_the_compiled_loop_flies_paper_mocap_as_the_python_loop():
    sc = load_scenario("paper-mocap").shortened(0.6)
    py, c = run_closed_loop(sc, loop="python"), run_closed_loop(sc, loop="compiled")
    _assert_agree(py, c, nis_rtol=1e-6)  # the NIS divides by variances of 1e-7


def test_glitches_are_gated_and_counted_alike_in_both_loops():
    d = load_scenario("paper-mocap").shortened(1.0).to_dict()
    row = dict(type="position", source="mocap", rate_hz=120.0, delay_ms=5.0, noise=[0.001] * 3)
    d["sensor"] = [row | dict(velocity_noise=0.034, glitch_probability=0.1, glitch_velocity=5.0)]
    sc = from_table(Scenario, d)
    py, c = _python_filter(sc), run_closed_loop(sc)
    _assert_agree(py, c)
    assert c.meta["counters"]["estimator_rejected_velocity"] >= 3


def _mocap(duration: float, **changes) -> Scenario:
    d = load_scenario("paper-mocap").shortened(duration).to_dict()
    for key, value in changes.items():
        d[key] = d.get(key, {}) | value if isinstance(value, dict) else value
    return from_table(Scenario, d)


def test_both_loops_reset_alike_on_fixes_the_gate_rejects():
    # (nearly) every fix jumps 2 cm (20 sigmas) in a random direction: each is rejected until the
    # timeout, then one resets the position, and so on
    row = dict(type="position", source="mocap", rate_hz=120.0, delay_ms=5.0, noise=[0.001] * 3)
    row |= dict(velocity_noise=0.034, glitch_probability=0.99, glitch_position=0.02)
    sc = _mocap(0.8, sensor=[row], estimator={"reset_timeout": 0.1})
    py, c = _python_filter(sc), run_closed_loop(sc)
    _assert_agree(py, c)
    counters = c.meta["counters"]
    assert counters["estimator_reset_position"] >= 4 and counters["estimator_rejected_position"]


def test_both_loops_agree_with_the_sensors_delayed():
    sc = _mocap(0.8, disturbance=[{"type": "noise", "delay_steps": 2}])
    py, c = _python_filter(sc, delay_steps=2), run_closed_loop(sc)
    _assert_agree(py, c)
    assert c.meta["counters"]["estimator_accepted_imu"] == c["x"].shape[0] - 1 - 2


def _mass_case(factor: float):
    from tiltrotor.analysis.envelope import envelope_cases

    name = f"mass.main_body x{factor:g}"
    (case,) = [c for c in envelope_cases(load_scenario("paper-mocap")) if c.name == name]
    return case.scenario


def test_a_body_mass_20_percent_heavier_flies_on_mocap_lab():
    """The envelope's ``mass.main_body x1.2`` (the paper square, 50 s, compiled): before the
    reset the filter rejected nearly every fix from about 1 s on and the vehicle was lost at
    7.1 s. It flies on each of 10 seeds (rms_xy 0.09-0.10)."""
    res = run_closed_loop(_mass_case(1.2))
    assert res.meta["status"] == "completed"
    assert res.meta["counters"]["estimator_reset_position"] >= 1
    assert res.metrics["rms_xy"] <= 0.15  # the envelope's mismatch criterion


def test_a_body_mass_20_percent_lighter_flies_on_most_seeds_and_stops_cleanly_otherwise():
    """``mass.main_body x0.8`` on mocap-lab is the filter's edge (issue 32, open): of seeds 0-9
    it flew 5 before the shared Jacobian and 6 after (lost at 4-8 s, tilt past 1 rad, the fixes
    rejected against a model 20 % heavier). A regression below 5 fails; a lost flight stops
    with the monitor's one line and finite data."""
    import dataclasses

    from tiltrotor.sim.closed_loop import LostControl

    base, flown = _mass_case(0.8), 0
    for seed in range(10):
        sim = dataclasses.replace(base.simulation, seed=seed)
        try:
            res = run_closed_loop(dataclasses.replace(base, simulation=sim))
        except LostControl as exc:
            assert str(exc).startswith("lost control at t = ") and "\n" not in str(exc)
            assert np.isfinite(exc.results["x"]).all()
            continue
        flown += res.meta["status"] == "completed" and res.metrics["rms_xy"] <= 0.15
    assert flown >= 5, flown
