"""Issue 35 (reliability, round three): messages that name the culprit, results that end in
NaN drawn up to their last finite sample, arguments that cannot act together, bounded designs."""

import json
import math

import numpy as np
import pytest

from tiltrotor.cli import main
from tiltrotor.model import Plant, TrimError, load_parameters
from tiltrotor.model.plant import TRIM_TOL
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.results import DrawWarning, Results, ResultsFileError


def _one_line(capsys, code, expected, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == expected, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# -- the trim names the parameter behind its failure, and states its tolerance ---------------


def test_a_trim_that_cannot_converge_names_the_parameter_and_the_tolerance():
    params = load_parameters().replace(**{"aerodynamics.k_d": 1e6})
    with pytest.raises(TrimError) as info:
        Plant(params).trim()
    msg = str(info.value)
    assert "\n" not in msg
    assert f"> the tolerance {TRIM_TOL:g}" in msg
    assert "aerodynamics.k_d = 1000000.0" in msg and "shipped 0.01789" in msg
    # the paper's vehicle: unchanged and well inside the tolerance
    trim = Plant(load_parameters()).trim()
    assert trim.residual < TRIM_TOL * 1e-3


def test_the_trim_names_only_the_parameters_that_matter():
    # the load mass changed too, but it does not keep the trim from converging
    params = load_parameters().replace(**{"aerodynamics.k_d": 1e6, "mass.load": 0.6})
    with pytest.raises(TrimError) as info:
        Plant(params).trim()
    assert "aerodynamics.k_d" in str(info.value) and "mass.load" not in str(info.value)


def test_the_cli_trim_error_names_the_drag_constant(tmp_path, capsys):
    from tiltrotor.model.params import default_parameter_path

    text = default_parameter_path().read_text()
    old = "k_d = 0.01789"
    assert old in text
    f = tmp_path / "kd.toml"
    f.write_text(text.replace(old, "k_d = 1e6"))
    code = main(["trim", "--params", str(f)])
    _one_line(capsys, code, 2, "tiltrotor: error:", "aerodynamics.k_d", "tolerance")


# -- results that end in NaN ---------------------------------------------------------------


@pytest.fixture(scope="module")
def short_flight():
    sc = load_scenario().shortened(0.6)
    return run_closed_loop(sc, loop="python")


def _broken(res: Results, k: int, name="x", col=3) -> Results:
    arrays = {key: np.array(v, copy=True) for key, v in res.arrays.items()}
    arrays[name][k:, col] = np.nan
    return Results(arrays=arrays, meta={k2: v for k2, v in res.meta.items()})


def test_a_run_that_ends_in_nan_is_drawn_up_to_its_last_finite_sample(short_flight):
    k = 30
    res = _broken(short_flight, k)
    cut, note = res.drawable("R.nc")
    t = short_flight["t"]
    assert cut["t"].size == k and cut["x"].shape == (k, 20) and cut["t_inner"].size == k - 1
    assert np.isfinite(cut["x"]).all()
    assert note == f"R.nc: x[3] is not finite from t = {t[k]:g} s; drawing up to t = {t[k - 1]:g} s"
    assert (
        cut["t_outer_log"][-1] <= t[k - 1] and cut["outer_status"].size == cut["t_outer_log"].size
    )
    # a finite run is drawn whole, with nothing said
    same, note = short_flight.drawable()
    assert same is short_flight and note == ""


def test_the_earliest_non_finite_series_is_the_one_named(short_flight):
    res = _broken(_broken(short_flight, 40, "x", 3), 20, "u", 1)
    _, note = res.drawable()
    assert "u[1] is not finite from t" in note


def test_a_run_with_nothing_finite_to_draw_is_refused_naming_the_variable(short_flight):
    with pytest.raises(ResultsFileError, match=r"^R.nc: variable 'x' is not finite from t = 0 s"):
        _broken(short_flight, 0).drawable("R.nc")


def test_plot_and_animate_draw_a_nan_run_and_say_so(short_flight, tmp_path, capsys):
    path = _broken(short_flight, 30).save(tmp_path / "R.nc")
    code = main(["plot", str(path), "--out", str(tmp_path / "figs")])
    err = capsys.readouterr().err
    assert code == 0, err
    warned = [ln for ln in err.splitlines() if "warning" in ln]
    assert warned == [
        f"tiltrotor: warning: {path}: x[3] is not finite from t = 0.36 s; drawing up to t = 0.348 s"
    ], err
    assert (tmp_path / "figs" / "fig2_flight3d.png").stat().st_size > 0
    code = main(["animate", str(path), "--out", str(tmp_path / "a.gif"), "--fps", "5"])
    err = capsys.readouterr().err
    assert code == 0 and "drawing up to t = 0.348 s" in err and "Traceback" not in err
    assert "Axis limits" not in err


def test_the_library_warns_with_its_own_category(short_flight, tmp_path):
    from tiltrotor.plots.figures import plot_all

    with pytest.warns(DrawWarning, match=r"drawing up to"):
        plot_all(_broken(short_flight, 30), tmp_path, formats=("png",))


# -- arguments that cannot act together ----------------------------------------------------


def test_export_c_refuses_a_scenario_beside_a_flight(short_flight, tmp_path, capsys):
    path = short_flight.save(tmp_path / "R.nc")
    for extra in (["windy"], ["--duration", "2"]):
        code = main(["export-c", "--out", str(tmp_path / "c"), "--flight", str(path), *extra])
        what = "SCENARIO" if extra == ["windy"] else "--duration"
        _one_line(capsys, code, 2, f"{what}: cannot act with --flight")
    assert not (tmp_path / "c").exists()  # refused before anything was written


def test_metrics_of_a_flight_are_json_and_finite(short_flight):
    m = short_flight.metrics
    json.dumps(m)
    assert m["no_nan"] is True
    assert all(math.isfinite(v) for k, v in m.items() if k.startswith("rms"))


# -- bounded designs -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "key, value, field",
    [
        ("Np = 5 ", "Np = 200 ", "outer.Np: must be <= 50"),
        ("Nc = 2 ", "Nc = 60 ", "outer.Nc: must be <= 50"),
        ("rpi_max_iter = 400 ", "rpi_max_iter = 100000 ", "outer.rpi_max_iter: must be <= 5000"),
        ("shaper_box = 10 ", "shaper_box = 1000 ", "inner.shaper_box: must be <= 100"),
    ],
)
def test_size_like_keys_are_bounded_before_anything_runs(tmp_path, capsys, key, value, field):
    from tiltrotor.control.config import default_controller_path

    text = default_controller_path().read_text()
    assert "\n" + key in text, key
    f = tmp_path / "c.toml"
    f.write_text(text.replace("\n" + key, "\n" + value, 1))
    code = main(["design", "--controller", str(f)])
    _one_line(capsys, code, 2, field)


def test_a_budget_stops_a_design_step_and_names_it():
    import time

    from tiltrotor.build.progress import BudgetExceeded, budget, check, remaining, stage

    assert remaining() is None
    with budget(0.05):
        assert 0 < remaining() <= 0.05
        with pytest.raises(BudgetExceeded, match=r"^--timeout: .* 0.05 s, in a step"):
            with stage("a step", total=10, show=False) as st:
                st.advance()
                time.sleep(0.06)
                st.advance()
        with pytest.raises(BudgetExceeded, match=r"in later"):
            check("later")
    check("outside the budget")  # no budget: nothing to stop
    with pytest.raises(ValueError, match=r"^--timeout: a wall-clock budget"):
        with budget(0):
            pass


def test_design_timeout_exits_4_with_one_line(tmp_path, capsys, monkeypatch):
    # a fresh cache: the design (tens of seconds) is computed, and stopped after 1 s
    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path / "cache"))
    code = main(["design", "--no-cache", "--timeout", "1"])
    line = _one_line(capsys, code, 4, "tiltrotor: error: --timeout: the design stopped after")
    assert "1 s, in " in line
    code = main(["design", "--timeout", "-3"])
    _one_line(capsys, code, 2, "--timeout: a wall-clock budget [s] > 0")


def test_a_long_step_shows_progress_after_two_seconds_on_a_terminal(monkeypatch):
    import io
    import sys
    import time

    from tiltrotor.build import progress
    from tiltrotor.build.progress import stage

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert progress.SHOW_AFTER == 2.0  # the shipped threshold; flown here at a tenth of it
    after = progress.SHOW_AFTER / 10
    monkeypatch.setattr(progress, "SHOW_AFTER", after)
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    with stage("quick"):
        pass
    assert "quick" not in term.getvalue()
    with stage("slow step"):
        time.sleep(after + 0.5)
    assert "slow step" in term.getvalue()
    log = io.StringIO()  # not a terminal: no progress lines
    monkeypatch.setattr(sys, "stderr", log)
    with stage("slow again"):
        time.sleep(after + 0.5)
    assert log.getvalue() == ""
