"""Where a controller stops flying (issue 31, "robustness is a margin"): the families' cases and
the boundary search."""

from __future__ import annotations

import math

import pytest

from tiltrotor.analysis import actuator_sweeps as sweeps
from tiltrotor.control.config import load_controller_config
from tiltrotor.model.params import load_parameters
from tiltrotor.scenario import load_scenario

PAPER, HW = load_parameters(), load_parameters("hardware")
SC = load_scenario().shortened(1.0)


def test_each_family_changes_what_it_names_and_nothing_else():
    v, sc = sweeps.flown_with("servo_tau", 1.5, HW, SC)
    assert v.tilt.response.tau == pytest.approx(1.5 * HW.tilt.response.tau)
    assert v.tilt.response.velocity_tau == HW.tilt.response.velocity_tau and sc is SC
    v, _ = sweeps.flown_with("servo_tau", 0.5, HW, SC)  # the velocity loop stays 10x faster
    assert v.tilt.response.velocity_tau == pytest.approx(0.5 * HW.tilt.response.velocity_tau)
    v, _ = sweeps.flown_with("servo_slew", 90.0, HW, SC)
    assert v.tilt.slew_deg_s == 90.0 and v.rotor == HW.rotor
    v, _ = sweeps.flown_with("rotor_lag", 60.0, HW, SC)
    assert v.rotor.tau_up == pytest.approx(0.06) and v.rotor.tau_down == pytest.approx(0.1)
    v, _ = sweeps.flown_with("rotor_lag", 0.0, HW, SC)
    assert not v.rotor.lagged
    v, _ = sweeps.flown_with("rotor_lag", 30.0, PAPER, SC)  # no lag of its own: the 5/3 ratio
    assert v.rotor.tau_down == pytest.approx(0.05)
    v, sc = sweeps.flown_with("delay", 12.5, PAPER, SC)
    assert v is PAPER and sc.measurement[-1].delay_ms == 12.5 and sc.measurement[-1].group == "all"
    assert isinstance(sweeps.flown_with("servo_slew", 90.0, PAPER, SC), str)
    v, sc = sweeps.flown_with("gyro_delay", 10.0, HW, SC)
    *_, every, rates = sc.measurement  # the delay on all, then the gyro filter with it
    assert v is HW and (every.group, every.delay_ms, every.filter_order) == ("all", 10.0, 0)
    assert (rates.group, rates.delay_ms, rates.filter_order) == ("body_rates", 10.0, 2)
    assert rates.filter_cutoff_hz == 40.0  # PX4's IMU_GYRO_CUTOFF (params/sensor-chains.toml)


def test_an_unknown_or_bad_sensor_chain_is_refused_naming_it(tmp_path, monkeypatch):
    from tiltrotor._config import ConfigError
    from tiltrotor.scenario import measurement

    with pytest.raises(ConfigError, match="sensor chain 'px5-gyro': expected one of px4-gyro"):
        measurement.shipped_chain("px5-gyro")
    bad = tmp_path / "chains.toml"
    bad.write_text('[[mine]]\ngroup = "body_rates"\nfilter_order = 2\n')
    monkeypatch.setattr(measurement, "SENSOR_CHAINS_PATH", bad)
    with pytest.raises(ConfigError, match=r"mine\[0\]\.filter_cutoff_hz: a filter of order"):
        measurement.shipped_chain("mine")


def test_the_boundary_is_bisected_between_the_last_flight_and_the_first_loss(monkeypatch):
    edge = 13.3  # [ms] the fake controller flies every delay below it
    flown = []

    def fake(vehicle, scenario, params, config, controller):
        d = scenario.measurement[-1].delay_ms
        flown.append(d)
        return (d < edge), {"status": "completed" if d < edge else "diverged"}

    monkeypatch.setattr(sweeps, "_flies", fake)
    r = sweeps.family_boundary("delay", PAPER, {"a": SC}, PAPER, None, bisections=6)
    assert r["flies_to"] < edge <= r["lost_at"]
    assert r["lost_at"] - r["flies_to"] == pytest.approx(5.0 / 2**6)  # grid 10 -> 15 halved 6x
    assert flown[: flown.index(15.0) + 1] == [0.0, 2.5, 5.0, 10.0, 15.0]  # in order, then stops
    monkeypatch.setattr(sweeps, "_flies", lambda *a: (True, {"status": "completed"}))
    never = sweeps.family_boundary("delay", PAPER, {"a": SC}, PAPER, None)
    assert never["lost_at"] is None and never["flies_to"] == sweeps.FAMILIES["delay"].grid[-1]
    text = sweeps.boundary_table(
        [never, sweeps.family_boundary("servo_tau", PAPER, {"a": SC}, PAPER, None)]
    )
    assert text[0]["lost at"] == "never on the grid" and "position servo" in text[1]["lost at"]


def test_a_real_sweep_finds_the_paper_cascades_delay_margin():
    """The paper cascade's computed sensor delay margin at hover is 2.5 ms (issue 31); flown on
    4 s of the paper scenario from a 0.3 m offset, it is lost within a few ms of it."""
    d = SC.to_dict()
    d["initial"]["position"] = [0.3, 0.0, 0.0]
    from tiltrotor._config import from_table
    from tiltrotor.scenario.scenario import Scenario

    sc = from_table(Scenario, {**d, "simulation": {**d["simulation"], "duration": 4.0}})
    r = sweeps.family_boundary(
        "delay", PAPER, {"recovery": sc}, PAPER, load_controller_config(), bisections=2
    )
    assert r["lost_at"] is not None and 1.0 < r["lost_at"] <= 10.0
    assert all(math.isfinite(row["rms_xy"]) for row in r["rows"] if row["status"] == "completed")
