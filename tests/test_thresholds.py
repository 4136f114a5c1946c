"""Pass/fail thresholds in one validated TOML (issue 30, item 5): ``params/thresholds.toml``
loads into frozen dataclasses, a bad value is refused naming its field, a user's file is merged
over the shipped one, and every user (criteria, report, envelope, margins, campaigns) judges by
the thresholds it is given."""

import dataclasses

import numpy as np
import pytest

from tiltrotor._config import ConfigError, defaults_in_code
from tiltrotor.sim.thresholds import (
    Thresholds,
    default_thresholds_path,
    load_thresholds,
    shipped_thresholds,
    threshold,
    vehicle_thresholds,
    vehicle_thresholds_path,
)


def _with(th: Thresholds, section: str, **values) -> Thresholds:
    return dataclasses.replace(th, **{section: dataclasses.replace(getattr(th, section), **values)})


def test_the_shipped_file_loads_with_todays_values():
    th = load_thresholds()
    assert th == shipped_thresholds()
    assert th.acceptance.table()["rms_xy"] == (0.15, "m")
    assert th.acceptance.table()["E_violations"] == (0, "outer steps")
    assert th.robustness.perturbed_relax == 2.0
    assert dataclasses.asdict(th.margins) == {
        "delay_margin": 0.036,
        "hover_gain_db": 6.0,
        "hover_phase_deg": 35.0,
        "gain_db": 4.0,
        "phase_deg": 25.0,
    }
    assert defaults_in_code(Thresholds) == []  # the file is the only source
    # every value of the file has its unit in a comment
    for line in default_thresholds_path().read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "# [" in line, line


@pytest.mark.parametrize(
    "text, message",
    [
        ("[acceptance]\nrms_xy = -0.1\n", "acceptance.rms_xy: must be > 0, got -0.1"),
        ("[margins]\ndelay_margin = 'long'\n", "margins.delay_margin: expected a number"),
        ("[margins]\nphase_deg = 95.0\n", "margins.phase_deg: must be < 90"),
        ("[acceptance]\nE_violations = 0.5\n", "acceptance.E_violations: expected an integer"),
        ("[recovery]\nsettle = 3.0\n", "recovery.settle: unknown key"),
        ("recovery = 3.0\n", "recovery: expected a table, as in the shipped file"),
    ],
)
def test_a_bad_value_is_refused_in_one_line_naming_the_field(tmp_path, text, message):
    f = tmp_path / "t.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_thresholds(f)
    assert message in str(err.value) and str(f) in str(err.value)
    assert "\n" not in str(err.value)


def test_a_partial_file_takes_the_shipped_values_otherwise(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text("[margins]\ngain_db = 3.0\n")
    mine = load_thresholds(f)
    assert mine.margins.gain_db == 3.0
    assert mine == _with(shipped_thresholds(), "margins", gain_db=3.0)


def test_a_threshold_by_name():
    assert threshold("recovery.load_settle") == 12.0
    with pytest.raises(ConfigError, match="acceptance.rms_xx: no such entry"):
        threshold("acceptance.rms_xx")
    with pytest.raises(ConfigError, match="a section"):
        threshold("acceptance")


def test_the_criteria_judge_by_the_thresholds_given():
    from tiltrotor.sim.criteria import acceptance, recovery_metrics, within_bounds

    shipped = shipped_thresholds()
    metrics = {k: 0.5 * b for k, (b, _) in shipped.acceptance.table().items()} | {"no_nan": True}
    assert all(row[-1] for row in acceptance(metrics, "completed"))
    tight = _with(shipped, "acceptance", rms_z=0.01)
    rows = {row[0]: row for row in acceptance(metrics, "completed", tight)}
    assert not rows["rms_z"][-1] and rows["rms_z"][3] == "<= 0.01" and rows["rms_xy"][-1]
    assert within_bounds(metrics) and not within_bounds(metrics, thresholds=tight)
    # the recovery tolerances give the settle times
    t = np.linspace(0.0, 10.0, 101)
    x = np.zeros((101, 20))
    x[:, 0] = 0.1 * np.exp(-t)  # 0.05 m at t = ln 2
    arrays, meta = {"t": t, "x": x, "ref": np.zeros((101, 6))}, {"gamma_eq": [0, 0]}
    meta["status"] = "completed"
    assert recovery_metrics(arrays, meta)["position_settle_s"] == pytest.approx(0.7)
    loose = _with(shipped, "recovery", position_tol=0.2)
    assert recovery_metrics(arrays, meta, loose)["position_settle_s"] == 0.0


def test_the_margins_verdict_reads_its_targets():
    from tiltrotor.analysis.margins import meets_targets

    loop = {"gain_db": 5.0, "phase_deg": 30.0, "delay_margin": 0.05}
    m = {"stable": True, "min_delay_margin": 0.05, "loops": {"f_R": loop}}
    assert meets_targets(m, hover=False) and not meets_targets(m, hover=True)
    th = _with(shipped_thresholds(), "margins", gain_db=5.5)
    assert not meets_targets(m, hover=False, targets=th.margins)
    th = _with(shipped_thresholds(), "margins", hover_gain_db=4.0, hover_phase_deg=20.0)
    assert meets_targets(m, hover=True, targets=th.margins)


def test_a_vehicle_with_position_servos_is_judged_by_its_own_margin_target():
    from tiltrotor.model.params import load_parameters

    paper, hardware = load_parameters(), load_parameters("hardware")
    assert vehicle_thresholds_path(paper) is None
    assert vehicle_thresholds(paper) == shipped_thresholds()
    th = vehicle_thresholds(hardware)
    assert vehicle_thresholds_path(hardware).parent == default_thresholds_path().parent
    # issue 31's 20 ms; every other key is the shipped one
    assert th.margins.delay_margin == 0.020 < shipped_thresholds().margins.delay_margin
    assert th == _with(shipped_thresholds(), "margins", delay_margin=0.020)


def test_campaign_bounds_may_name_a_threshold(tmp_path):
    from tiltrotor.campaign.plan import load_campaign

    assert load_campaign("montecarlo")[0].campaign.success["rms_xy"] == 0.15
    envelope = load_campaign("envelope")[0].campaign.success
    rec = shipped_thresholds().recovery
    assert envelope == {"position_settle_s": rec.position_settle, "load_settle_s": rec.load_settle}
    f = tmp_path / "c.toml"
    f.write_text('[campaign]\n[campaign.success]\nrms_xy = "acceptance.rms_xx"\n')
    with pytest.raises(ConfigError, match=r"campaign\.success\.rms_xy: acceptance\.rms_xx"):
        load_campaign(f)


def test_the_report_and_the_envelope_judge_by_the_thresholds_given(tmp_path, design):
    from tiltrotor.analysis.envelope import envelope_cases, run_case
    from tiltrotor.plots.report import run_report
    from tiltrotor.sim import load_scenario, run_closed_loop

    shipped = shipped_thresholds()
    res = run_closed_loop(load_scenario().shortened(1.0), design=design)
    rms_xy = res.metrics["rms_xy"]
    ok = run_report(res, tmp_path / "ok.html").read_text()
    tight = _with(shipped, "acceptance", rms_xy=0.5 * rms_xy)
    bad = run_report(res, tmp_path / "bad.html", thresholds=tight).read_text()
    assert "<td>FAIL</td>" not in ok and "<td>rms_xy</td>" in ok
    assert "<td>rms_xy</td>" in bad and bad.count("<td>FAIL</td>") == 2  # rms_xy and overall
    case = next(c for c in envelope_cases(load_scenario(), quick=True) if c.name == "x 0.8 m")
    row = run_case(case, design.config, design.params, design)
    assert row["recovered"]
    hurry = _with(shipped, "recovery", position_settle=0.5 * row["settle_time"])
    assert not run_case(case, design.config, design.params, design, hurry)["recovered"]
