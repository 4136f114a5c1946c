"""Bad input gives one line naming the field, file or argument, and exit code 2; Ctrl-C gives 130
with the results so far; the controllers and the simulator refuse NaN instead of passing it on."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tiltrotor.cli_output import dumps as _dumps
from tiltrotor.control.guards import ControllerInputError
from tiltrotor.control.outer import OuterController
from tiltrotor.model.params import default_parameter_path
from tiltrotor.scenario.scenario import default_scenario_path


def _cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _cli_here(capsys, *args):
    """``tiltrotor ARGS`` in this process, as a finished process: the same parser and commands
    (``python -m tiltrotor.cli`` exits with what ``main`` returns) without the start of an
    interpreter (1-2 CPU-seconds each). A fresh process's one line: test_bad_duration."""
    from tiltrotor.cli import main

    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


def _one_line_error(proc, *needles, code=2):
    assert proc.returncode == code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _edited(tmp_path, source: Path, old: str, new: str, name="edited.toml") -> Path:
    text = source.read_text()
    assert old in text, old
    f = tmp_path / name
    f.write_text(text.replace(old, new))
    return f


def _scenario(tmp_path, old, new):
    return _edited(tmp_path, default_scenario_path(), old, new)


@pytest.mark.parametrize(
    "old,new,field",
    [
        ("plant_dt = 0.003", "plant_dt = 0.005", "simulation.plant_dt"),  # 12 ms / 5 ms
        ("plant_dt = 0.003", "plant_dt = 1e-7", "simulation.plant_dt"),  # below the floor
        ("duration = 50.0", "duration = 1e7", "simulation.duration"),
        (
            "the nominal run.",
            'the nominal run.\n"actuators.thrust_max" = 0.3',
            "actuators.thrust_max",
        ),
    ],
)
def test_bad_scenarios_fail_before_flying(capsys, tmp_path, old, new, field):
    f = _scenario(tmp_path, old, new)
    _one_line_error(_cli_here(capsys, "run", f, "--out", tmp_path / "out", "--quiet"), field)
    assert not (tmp_path / "out" / "results.nc").exists()


@pytest.mark.parametrize("value", ["0", "-3", "nan", "1e7"])
def test_bad_duration(tmp_path, value):
    _one_line_error(
        _cli("run", "--duration", value, "--out", tmp_path, "--quiet"), "simulation.duration"
    )


def test_vehicle_that_cannot_hover(capsys, tmp_path):
    f = _edited(tmp_path, default_parameter_path(), "thrust_max = 15.0", "thrust_max = 5")
    _one_line_error(
        _cli_here(capsys, "run", "--params", f, "--quiet", "--out", tmp_path), str(f), "hover"
    )
    g = _edited(tmp_path, default_parameter_path(), "beta_deg = 5.0", "beta_deg = 89.9", "b.toml")
    _one_line_error(_cli_here(capsys, "trim", "--params", g), "geometry.beta_deg", "cannot hover")


def test_output_paths_checked_before_the_run(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    t0 = time.perf_counter()
    _one_line_error(_cli_here(capsys, "run", "--out", blocker / "sub", "--quiet"), "--out")
    _one_line_error(
        _cli_here(capsys, "run", "--out", tmp_path / "o", "--metrics-json", tmp_path, "--quiet"),
        "--metrics-json",
    )
    # not a timing assertion on the product: a run of the paper scenario would take > 30 s
    assert time.perf_counter() - t0 < 30


def test_infeasible_inner_rho_names_the_field(capsys, tmp_path):
    from tiltrotor.control.config import default_controller_path

    f = _edited(tmp_path, default_controller_path(), "rho = 9.0", "rho = 0.01")
    # a design that fails is exit 4 (EXIT_DESIGN_FAILED), not bad input (issue 19)
    _one_line_error(
        _cli_here(capsys, "design", "--controller", f), "inner.rho = 0.01", "infeasible", code=4
    )


def test_plot_of_a_bad_file_names_it(capsys, tmp_path):
    junk = tmp_path / "junk.nc"
    junk.write_bytes(b"not hdf5 at all")
    _one_line_error(_cli_here(capsys, "plot", junk), str(junk))
    _one_line_error(_cli_here(capsys, "plot", tmp_path / "missing.nc"), "missing.nc")


# Ctrl-C and SIGTERM during a flight (exit 130 or 143, the results so far): test_quiet_interrupt's
# test_run_interrupted_keeps_its_results


def test_controllers_refuse_non_finite_inputs(design, plant):
    outer = OuterController(plant.params, design.outer)
    x, u, ref = design.trim.x, design.trim.u, np.zeros((2, 3))
    for kw, name in (
        ({"x": np.full(20, np.nan)}, "x"),
        ({"ref": np.full((2, 3), np.nan)}, "reference"),
        ({"u": np.array([np.nan, 1, 0, 0])}, "u"),
    ):
        args = {"x": x, "ref": ref, "u": u, **kw}
        with pytest.raises(ControllerInputError, match=f"non-finite {name}"):
            outer.step(**args)
    far = x.copy()
    far[0] = 1e6  # absurd but finite: a finite (saturated) command, never NaN
    out = outer.step(far, ref, u)
    assert np.isfinite([out.phi_d, out.theta_d]).all()

    from tiltrotor.control.inner import InnerController

    inner = InnerController(plant.params, design.inner)
    inner.reset(u)
    bad_ref = np.zeros((4, 5))
    bad_ref[2, 4] = np.inf
    with pytest.raises(ControllerInputError, match="non-finite reference"):
        inner.step(x, bad_ref)


def test_simulator_and_plant_refuse_bad_shapes_and_intervals(plant, trim):
    sim = plant.simulator(dt=1e-3)
    for T in (-0.012, 0.0, np.nan, 0.0125):
        with pytest.raises(ValueError, match="T: |dt: "):
            sim.step(trim.x, trim.u, T=T)
    with pytest.raises(ValueError, match="dt: "):
        plant.simulator(dt=1e-5).step(trim.x, trim.u, T=0.012)  # 1200 substeps
    with pytest.raises(ValueError, match=r"q: expected shape \(10,\)"):
        plant.accelerations(np.zeros((2, 5)), np.zeros(10), trim.u)


def test_the_flown_plant_enforces_its_own_limits(plant):
    weak = plant.__class__(plant.params.replace(**{"actuators.thrust_max": 11.0}))
    ua, sat = weak.saturate(np.array([12.0, 10.0, 2.0, -0.1]))
    np.testing.assert_array_equal(ua, [11.0, 10.0, 1.0, -0.1])
    assert sat
    assert not weak.saturate(np.array([10.5, 10.0, 0.0, 0.0]))[1]


def test_json_output_is_strict():
    text = _dumps({"a": float("nan"), "b": [1.0, float("inf")], "c": "x"})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": "x"}


def test_open_loop_tumble_stops_cleanly_and_keeps_its_data(capsys, tmp_path):
    import xarray as xr

    proc = _cli_here(capsys, "openloop", "--out", tmp_path, "--duration", "3")
    assert proc.returncode == 3 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("tiltrotor: lost control at t = ")
    with xr.open_dataset(tmp_path / "openloop.nc") as ds:
        assert ds.attrs["status"] == "diverged" and list(ds["x"].dims) == ["time", "state"]
        assert np.isfinite(ds["x"].values).all() and ds["time"].size > 10
    ok = _cli_here(capsys, "openloop", "--out", tmp_path / "short", "--duration", "1")
    assert ok.returncode == 0, ok.stderr


def test_plug_in_controllers_are_checked(design, plant):
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.interfaces import ConformanceError, check_controller, check_outer_loop
    from tiltrotor.sim import load_scenario, run_closed_loop

    check_controller(CascadeController(plant.params, design), design.trim)

    class NaNOuter:
        def reset(self):
            pass

        def step(self, x, planar, u):
            return np.array([np.nan, 0.0]), {}

    class NoInfo:
        def reset(self, trim):
            pass

        def step(self, t, x, reference):
            return np.zeros(4)

    with pytest.raises(ConformanceError, match="not finite"):
        check_outer_loop(NaNOuter(), design.trim)
    with pytest.raises(ConformanceError, match="not finite"):
        CascadeController(plant.params, design, outer=NaNOuter())
    with pytest.raises(ConformanceError, match="info dict"):
        run_closed_loop(load_scenario().shortened(1.0), controller=NoInfo())


def test_plug_ins_without_their_methods_are_named(design):
    from tiltrotor.interfaces import (
        ConformanceError,
        check_controller,
        check_disturbance,
        check_outer_loop,
        check_reference,
    )

    class OnlyReset:
        def reset(self, trim=None):
            pass

    with pytest.raises(ConformanceError, match=r"controller \(OnlyReset\): no method step\(\)"):
        check_controller(OnlyReset(), design.trim)
    with pytest.raises(ConformanceError, match=r"no method reset\(\), step\(\)"):
        check_outer_loop(object(), design.trim)
    with pytest.raises(ConformanceError, match="no force"):
        check_disturbance(type("D", (), {"force": 3.0})(), np.zeros(20))
    with pytest.raises(ConformanceError, match="not callable"):
        check_reference(type("R", (), {"duration": 1.0})())


def test_a_directory_named_like_a_shipped_scenario_does_not_shadow_it(tmp_path, monkeypatch):
    from tiltrotor._config import ConfigError, read_toml
    from tiltrotor.campaign import load_campaign
    from tiltrotor.scenario.scenario import load_scenario

    monkeypatch.chdir(tmp_path)
    (tmp_path / "windy").mkdir()
    (tmp_path / "montecarlo").mkdir()
    assert load_scenario("windy").disturbance[0].type == "wind"
    assert load_campaign("montecarlo")[0].campaign.runs == 200
    with pytest.raises(ConfigError, match="is a directory"):
        read_toml(tmp_path / "windy")


# ---------------------------------------------------------------------------------------------
# Issue 24: nothing a user types overwrites their files, hangs, or ends in a traceback
# ---------------------------------------------------------------------------------------------

_CAMPAIGN = """
[campaign]
scenario = "paper"
runs = {runs}
seed = 7
duration = 0.6
controllers = {controllers}
{settings}
[[sample]]
path = "plant.mass.load"
low = 0.5
high = 1.5
{extra}
"""


def _campaign_file(path, runs=2, controllers='["tube"]', settings="", extra=""):
    path.write_text(
        _CAMPAIGN.format(runs=runs, controllers=controllers, settings=settings, extra=extra)
    )
    return path


def _main(capsys, *argv):
    from tiltrotor.cli import main

    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _main_error(capsys, *argv, needles=()):
    """``tiltrotor ARGV`` in this process: exit code 2 and one line holding every needle."""
    code, err = _main(capsys, *argv)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("tiltrotor: error: ") and "Traceback" not in err
    for n in needles:
        assert str(n) in lines[0], lines[0]
    return lines[0]


def _rpi_capped(tmp_path) -> Path:
    """The shipped controller with a terminal-set iteration cap of 2: the design fails in
    seconds (SetComputationError)."""
    from tiltrotor.control.config import default_controller_path

    old = "rpi_max_iter = 400"
    return _edited(tmp_path, default_controller_path(), old, "rpi_max_iter = 2", "rpi.toml")


def test_a_failed_design_exits_4_with_one_line(capsys, tmp_path):
    from tiltrotor.cli import EXIT_BAD_INPUT, EXIT_DESIGN_FAILED

    f = _rpi_capped(tmp_path)
    for argv in (["design", "--controller", f], ["run", "--controller", f, "--out", tmp_path]):
        code, err = _main(capsys, *argv, "--quiet" if argv[0] == "run" else "--json")
        assert code == EXIT_DESIGN_FAILED == 4, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith("tiltrotor: error: ") and "did not converge" in lines[0]
    assert not (tmp_path / "results.nc").exists()
    # bad input is still 2
    code, err = _main(capsys, "design", "--controller", tmp_path / "missing.toml")
    assert code == EXIT_BAD_INPUT == 2, err
    assert len(err.strip().splitlines()) == 1 and "missing.toml" in err


def test_a_wrapped_design_failure_is_still_4(capsys, monkeypatch):
    """A design error re-raised as another type (ValueError from LMIDesignError) stays 4."""
    import tiltrotor.control.design as design_module
    from tiltrotor.control.lmi import LMIDesignError

    def failing(*a, **kw):
        try:
            raise LMIDesignError("P not positive", check="spectral_radius", value=1.2, bound=1.0)
        except LMIDesignError as exc:
            raise ValueError(f"controller design: {exc}") from exc

    monkeypatch.setattr(design_module, "get_design", failing)
    code, err = _main(capsys, "design")
    assert code == 4, err
    assert err.strip() == "tiltrotor: error: controller design: P not positive"


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_shows_the_traceback_with_the_same_exit_code(capsys, tmp_path, where):
    f = _rpi_capped(tmp_path)
    argv = ["design", "--controller", str(f)]
    argv = ["--debug", *argv] if where == "before" else [*argv, "--debug"]
    code, err = _main(capsys, *argv)
    assert code == 4, err
    assert "Traceback (most recent call last)" in err and "SetComputationError" in err
    assert err.strip().splitlines()[-1].startswith("tiltrotor: error: ")
    code, err = _main(capsys, "--debug", "trim", "--psi", "nan")
    assert code == 2 and "Traceback" in err and "--psi" in err.strip().splitlines()[-1], err


def test_a_failed_make_check_exits_4(capsys, here, monkeypatch):
    """``export-c --check``: a build or ``make check`` that fails is a failed build (4)."""
    import tiltrotor.native.export as export_module

    def failing(out, make=None):
        raise RuntimeError("make check failed:\ncc: error: tiltrotor.c: bad\nmake: *** [check]")

    monkeypatch.setattr(export_module, "run_check", failing)
    code, err = _main(capsys, "export-c", here / "S.toml", "--out", here / "ex", "--check")
    assert code == 4, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tiltrotor: error: --check: "), err
    assert "make check failed" in lines[0] and "Traceback" not in err


def test_a_flight_lost_outside_run_is_3_and_an_interrupt_130(capsys, tmp_path, monkeypatch):
    """An incomplete flight that escapes a command (not `run`) keeps its own exit code."""
    import tiltrotor.analysis.robustness as robustness_module
    from tiltrotor.sim.closed_loop import LostControl, RunInterrupted

    for exc, code in (
        (LostControl("lost control at t = 1 s", None), 3),
        (RunInterrupted("interrupted at t = 1 s", None), 130),
    ):

        def failing(*a, _exc=exc, **kw):
            raise _exc

        monkeypatch.setattr(robustness_module, "robustness_table", failing)
        got, err = _main(capsys, "robustness", "--out", tmp_path)
        assert got == code, err
        assert len(err.strip().splitlines()) == 1 and "at t = 1 s" in err


def _digest(path: Path) -> bytes:
    import hashlib

    return hashlib.sha256(path.read_bytes()).digest()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, design):
    """A short scenario, copies of the vehicle and controller files, one short flight's results
    file, a directory and a plain file."""
    from tiltrotor.cli import main
    from tiltrotor.control.config import default_controller_path

    d = tmp_path_factory.mktemp("inputs")
    text = default_scenario_path().read_text().replace("duration = 50.0", "duration = 1.2")
    (d / "S.toml").write_text(text)
    (d / "P.toml").write_text(default_parameter_path().read_text())
    (d / "C.toml").write_text(default_controller_path().read_text())
    assert (
        main(["run", str(d / "S.toml"), "--out", str(d / "flight"), "--quiet", "--no-figures"]) == 0
    )
    (d / "adir").mkdir()
    (d / "afile").write_text("x")
    return d


@pytest.fixture
def here(tmp_path, inputs):
    """A private copy of the inputs (a case may damage them)."""
    import shutil

    shutil.copytree(inputs, tmp_path / "in")
    shutil.copy(tmp_path / "in" / "flight" / "results.nc", tmp_path / "in" / "R.nc")
    return tmp_path / "in"


_QUIET = ("--quiet", "--no-figures")


_OVERWRITES = [
    (
        "I1",
        ["run", "S.toml", "--metrics-json", "S.toml", "--out", "o", *_QUIET],
        "S.toml",
        ["--metrics-json", "SCENARIO"],
    ),
    ("I2", ["report", "R.nc", "--out", "R.nc"], "R.nc", ["--out", "RESULTS"]),
    (
        "P1",
        ["run", "S.toml", "--out", "o", "--metrics-json", "o/results.nc", *_QUIET],
        None,
        ["--metrics-json", "--out (results.nc)"],
    ),
    (
        "P2",
        ["run", "S.toml", "--params", "P.toml", "--metrics-json", "P.toml", "--out", "o", *_QUIET],
        "P.toml",
        ["--metrics-json", "--params"],
    ),
    (
        "P3",
        [
            "run",
            "S.toml",
            "--controller",
            "C.toml",
            "--metrics-json",
            "C.toml",
            "--out",
            "o",
            *_QUIET,
        ],
        "C.toml",
        ["--metrics-json", "--controller"],
    ),
    (
        "P4",
        ["run", "S.toml", "--metrics-json", "link.json", "--out", "o", *_QUIET],
        "S.toml",
        ["--metrics-json", "SCENARIO"],
    ),
    ("P5", ["report", "R.nc", "--out", "adir/../R.nc"], "R.nc", ["--out", "RESULTS"]),
    ("P6", ["animate", "R.nc", "--out", "R.nc"], "R.nc", ["--out", "RESULTS"]),
    ("P8", ["report", "R.nc", "--out", "hard.html"], "R.nc", ["--out", "RESULTS"]),
    ("P9", ["plot", "R.nc", "--out", "R.nc"], "R.nc", ["--out", "R.nc"]),
    (
        "P14",
        ["campaign", "c.toml", "--store", "c.toml", "--quiet"],
        "c.toml",
        ["--store", "CAMPAIGN"],
    ),
    (
        "P25",
        ["compare", "c.toml", "--controllers", "tube", "--store", "c.toml", "--quiet"],
        "c.toml",
        ["--store", "CAMPAIGN"],
    ),
    (
        "P28",
        ["export-c", "--out", "ex", "--params", "ex/README.md"],
        "ex/README.md",
        ["--out", "--params"],
    ),
    ("M1", ["margins", "S.toml", "--out", "S.toml", "--quick"], "S.toml", ["--out", "SCENARIO"]),
    ("D1", ["describe", "S.toml", "--plot", "S.toml"], "S.toml", ["--plot", "SCENARIO"]),
    (
        "X1",
        ["export-mjcf", "--params", "P.toml", "--out", "P.toml"],
        "P.toml",
        ["--out", "--params"],
    ),
    (
        "E1",
        ["envelope", "--params", "envelope.csv", "--out", ".", "--quick"],
        "envelope.csv",
        ["--out", "--params"],
    ),
    (
        "H1",
        ["hover", "--params", "hover.nc", "--out", ".", "--duration", "1"],
        "hover.nc",
        ["--out (hover.nc)", "--params"],
    ),
    (
        "O1",
        ["openloop", "--params", "openloop.nc", "--out", "."],
        "openloop.nc",
        ["--out (openloop.nc)", "--params"],
    ),
    (
        "R1",
        ["robustness", "--controller", "robustness.json", "--out", "."],
        "robustness.json",
        ["--out (robustness.json)", "--controller"],
    ),
]


@pytest.mark.parametrize(
    "case,argv,watched,needles", [pytest.param(*c, id=c[0]) for c in _OVERWRITES]
)
def test_no_output_is_an_input(capsys, here, monkeypatch, case, argv, watched, needles):
    monkeypatch.chdir(here)
    (here / "link.json").symlink_to(here / "S.toml")
    os.link(here / "R.nc", here / "hard.html")
    _campaign_file(here / "c.toml")
    (here / "ex" / "check").mkdir(parents=True)
    (here / "ex" / "check" / "export.json").write_text("{}")
    (here / "ex" / "README.md").write_text(default_parameter_path().read_text())
    for name in ("hover.nc", "openloop.nc", "robustness.json", "envelope.csv"):
        (here / name).write_text(default_parameter_path().read_text())  # inputs named as outputs
    before = _digest(here / watched) if watched else None
    _main_error(capsys, *argv, needles=needles)
    if watched:
        assert _digest(here / watched) == before
    assert not (here / "o" / "results.nc").exists()  # refused before flying


def test_export_refuses_a_foreign_directory_unless_forced(capsys, here, monkeypatch):
    monkeypatch.chdir(here)
    project = here / "project"
    project.mkdir()
    (project / "Makefile").write_text("all:\n\techo mine\n")
    (project / "README.md").write_text("mine\n")
    mine = _digest(project / "Makefile")
    _main_error(
        capsys,
        "export-c",
        "--out",
        project,
        "--duration",
        "0.6",
        needles=["--out", "not empty", "Makefile", "check/export.json", "--force"],
    )
    assert _digest(project / "Makefile") == mine
    # the same with the flight file inside the directory (P18)
    (here / "d").mkdir()
    (here / "d" / "R.nc").write_bytes((here / "R.nc").read_bytes())
    _main_error(capsys, "export-c", "--flight", "d/R.nc", "--out", "d", needles=["not empty"])
    # an earlier export is recognised and written again; --force writes into anything
    assert _main(capsys, "export-c", "--out", "ex", "--duration", "0.6")[0] == 0
    assert (here / "ex" / "check" / "export.json").is_file()
    assert _main(capsys, "export-c", "--out", "ex", "--duration", "0.6")[0] == 0
    assert _main(capsys, "export-c", "--out", project, "--duration", "0.6", "--force")[0] == 0
    assert (project / "check" / "export.json").is_file()


_PATH_KINDS = [
    ("I24a", ["plot", "R.nc", "--out", "afile"], ["--out", "is a file, not a directory"]),
    ("I24b", ["campaign", "c.toml", "--store", "afile", "--quiet"], ["--store", "is a file"]),
    ("I24c", ["report", "R.nc", "--out", "adir"], ["--out", "is a directory, not a file"]),
    ("P7", ["animate", "R.nc", "--out", "adir"], ["--out", "adir"]),
    ("P10", ["hover", "--out", "afile", "--duration", "1"], ["--out", "is a file"]),
    ("P11", ["robustness", "--out", "afile", "--quiet"], ["--out", "is a file"]),
    ("P12", ["envelope", "--quick", "--out", "afile"], ["--out", "is a file"]),
    ("P13", ["openloop", "--out", "afile", "--duration", "0.5"], ["--out", "is a file"]),
    ("P15", ["campaign-report", "st", "--out", "afile"], ["--out", "is a file"]),
    ("P16", ["campaign-report", "st", "--out", "st"], ["--out", "campaign store"]),
    ("P17", ["export-c", "--out", "afile", "--duration", "0.6"], ["--out", "is a file"]),
    ("P21", ["plot", "adir"], ["adir", "a directory, not a results file"]),
    ("P22", ["report", "nope.nc"], ["nope.nc", "no such results file"]),
    ("P24", ["run", "S.toml", "--out", "S.toml", "--quiet"], ["--out", "is a file"]),
    ("P26", ["campaign-report", "R.nc"], ["R.nc", "not a campaign store"]),
    (
        "P27",
        ["run", "S.toml", "--metrics-json", "adir", "--out", "o", "--quiet"],
        ["--metrics-json", "is a directory"],
    ),
    ("P29", ["run", "S.toml", "--out", "o2", *_QUIET], ["--out", "results.nc", "directory"]),
    ("P30", ["report", "R.nc", "--out", "/proc/x.html"], ["--out", "cannot write"]),
]


@pytest.mark.parametrize("case,argv,needles", [pytest.param(*c, id=c[0]) for c in _PATH_KINDS])
def test_wrong_kinds_of_path_name_the_argument(capsys, here, monkeypatch, case, argv, needles):
    monkeypatch.chdir(here)
    _campaign_file(here / "c.toml")
    _synthetic_store(here / "st", here)
    (here / "o2" / "results.nc").mkdir(parents=True)
    _main_error(capsys, *argv, needles=needles)


_METRICS = ["rms_xy", "max_gamma_dev", "max_tilt", "saturation_seconds", "no_nan"]


def _synthetic_store(path: Path, where: Path, rows: int = 3) -> Path:
    """A campaign store written by the store's own code, with synthetic rows (no flight)."""
    from tiltrotor.campaign import Plan, Store, load_campaign

    plan = Plan(*load_campaign(_campaign_file(where / "store-campaign.toml")))
    store = Store.open(path, plan, _METRICS, resume=False)
    store.append(
        [
            {
                "run": i,
                "controller": "tube",
                "grid_point": 0,
                "seed": i,
                "plant.mass.load": 1.0 + 0.1 * i,
                "status": "completed",
                "message": "",
                "success": True,
                "wall_seconds": 0.1,
                "loop": "compiled",
                **{m: 0.01 * (i + 1) for m in _METRICS},
            }
            for i in range(rows)
        ]
    )
    return path


def _first_part(store: Path) -> Path:
    return sorted(store.glob("part-*.parquet"))[0]


def _manifest_edit(store: Path, edit) -> None:
    m = json.loads((store / "_campaign.json").read_text())
    edit(m)
    (store / "_campaign.json").write_text(json.dumps(m))


def _drop(key):
    return lambda m: m.pop(key)


def _damage_part(store):
    p = _first_part(store)
    p.write_bytes(p.read_bytes()[:-20])


def _empty_part(store):
    _first_part(store).write_bytes(b"")


def _part_without_controller(store):
    import pyarrow.parquet as pq

    p = _first_part(store)
    pq.write_table(pq.read_table(p).drop(["controller"]), p)


def _manifest_dir(store):
    (store / "_campaign.json").unlink()
    (store / "_campaign.json").mkdir()


_STORE_DAMAGE = [
    ("I19", _damage_part, ["part-", "not a readable Parquet file", "--resume"]),
    (
        "I20",
        lambda s: (s / "_campaign.json").write_text('{"digest":\n'),
        ["_campaign.json", "not valid JSON", "line 2"],
    ),
    ("I14", lambda s: _manifest_edit(s, _drop("columns")), ["_campaign.json", "'columns'"]),
    ("C8", _empty_part, ["part-", "not a readable Parquet file"]),
    (
        "C9",
        lambda s: (s / "_campaign.json").write_bytes(b'{"a": "\xec"}'),
        ["_campaign.json", "not UTF-8", "0xec"],
    ),
    (
        "C10",
        lambda s: (s / "_campaign.json").write_text("[1, 2]"),
        ["_campaign.json", "JSON object"],
    ),
    ("C11", lambda s: _manifest_edit(s, _drop("description")), ["'description'"]),
    ("C12", _part_without_controller, ["part-", "'controller'"]),
    ("C22", _manifest_dir, ["_campaign.json", "a directory"]),
    ("C23", lambda s: _manifest_edit(s, lambda m: m.update(columns=3)), ["'columns'"]),
]


@pytest.mark.parametrize("case,damage,needles", [pytest.param(*c, id=c[0]) for c in _STORE_DAMAGE])
def test_damaged_stores_are_named_by_every_reader(capsys, tmp_path, case, damage, needles):
    from tiltrotor._config import ConfigError
    from tiltrotor.campaign import Plan, Store, load_campaign, read_store

    store = _synthetic_store(tmp_path / "st", tmp_path)
    assert len(read_store(store)) == 3
    damage(store)
    line = _main_error(capsys, "campaign-report", store, needles=needles)
    assert not (store / "_report").exists()  # validated before anything is written
    # --resume reads the store through the same validator
    plan = Plan(*load_campaign(tmp_path / "store-campaign.toml"))
    with pytest.raises(ConfigError) as err:
        Store.open(store, plan, _METRICS, resume=True)
    assert needles[0] in str(err.value) and needles[0] in line


def test_an_empty_store_reports_without_warnings(capsys, tmp_path):
    # I21: no rows and a grid gave "Number of columns must be a positive integer, not 0"
    import warnings

    store = _synthetic_store(tmp_path / "st", tmp_path, rows=0)
    _manifest_edit(store, lambda m: m.update(grid={"plant.mass.main_body": [1.0, 1.1]}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code, err = _main(capsys, "campaign-report", store, "--html")
    assert code == 0 and err == "", err
    assert (store / "_report" / "summary.csv").is_file()
    assert (store / "_report" / "report.html").is_file()


def _results_variant(src: Path, dst: Path, change) -> Path:
    import xarray as xr

    with xr.open_dataset(src) as ds:
        ds = change(ds.load())
    ds.to_netcdf(dst, engine="netcdf4")
    return dst


def _without_attr(name):
    def change(ds):
        attrs = dict(ds.attrs)
        attrs.pop(f"meta_{name}", None)
        keys = [k for k in json.loads(attrs["meta_keys"]) if k != name]
        attrs["meta_keys"] = json.dumps(keys)
        return _with_attrs(ds, attrs)

    return change


def _with_attrs(ds, attrs):
    out = ds.copy()
    out.attrs = attrs
    return out


def _one_sample(ds):
    return ds.isel(time=slice(0, 1), step=slice(0, 1), outer_time=slice(0, 1))


_BAD_RESULTS = [
    ("I10a", "plot", lambda ds: ds.drop_vars("x"), ["no variable 'x'"]),
    ("I10b", "export-c", lambda ds: ds.drop_vars("x"), ["no variable 'x'"]),
    ("I11", "report", _without_attr("plant_parameters"), ["meta_plant_parameters"]),
    ("I12", "animate", lambda ds: ds.drop_vars("u"), ["no variable 'u'"]),
    ("I13", "report", _one_sample, ["time: 1 sample"]),
    ("I18c", "plot", lambda ds: ds.isel(step=slice(0, 3)), ["step: 3 entries"]),
    (
        "C3",
        "animate",
        lambda ds: _with_attrs(ds, {k: v for k, v in ds.attrs.items() if k != "meta_keys"}),
        ["'meta_keys'"],
    ),
    (
        "C4",
        "report",
        lambda ds: _with_attrs(ds, {**ds.attrs, "meta_scenario": "{no"}),
        ["'meta_scenario'", "not JSON"],
    ),
    ("C5", "plot", lambda ds: ds.isel(state=slice(0, 19)), ["'state'", "19 entries"]),
    (
        "C6",
        "report",
        lambda ds: _with_attrs(
            ds, {**ds.attrs, "format": "tiltrotor-openloop-1", "kind": "openloop"}
        ),
        ["openloop run"],
    ),
    ("C7", "export-c", _one_sample, ["time: 1 sample"]),
    ("C24", "animate", lambda ds: ds.drop_vars("ref"), ["no variable 'ref'"]),
    (
        "C25",
        "report",
        lambda ds: ds.assign_coords(time=ds["time"].values[::-1]),
        ["time: not finite and strictly increasing"],
    ),
    ("C26", "plot", lambda ds: ds.transpose("state", "time", ...), ["'x'", "dimensions"]),
]


@pytest.mark.parametrize(
    "case,command,change,needles", [pytest.param(*c, id=c[0]) for c in _BAD_RESULTS]
)
def test_every_reader_validates_results_files(capsys, here, case, command, change, needles):
    bad = _results_variant(here / "R.nc", here / "bad.nc", change)
    out = here / "out"
    argv = {
        "plot": ["plot", bad, "--out", out],
        "report": ["report", bad, "--out", out / "r.html"],
        "animate": ["animate", bad, "--out", out / "a.gif"],
        "export-c": ["export-c", "--flight", bad, "--out", out],
    }[command]
    _main_error(capsys, *argv, needles=[str(bad), *needles])
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(
    "case,content,needles",
    [
        pytest.param("C1", lambda raw: raw[: len(raw) // 2], ["not a readable"], id="C1"),
        pytest.param("C2", lambda raw: b"", ["not a readable"], id="C2"),
    ],
)
def test_truncated_results_files_are_named(capsys, here, case, content, needles):
    bad = here / "bad.nc"
    bad.write_bytes(content((here / "R.nc").read_bytes()))
    _main_error(capsys, "report", bad, "--out", here / "r.html", needles=[str(bad), *needles])


def test_a_failed_save_leaves_no_temporary(here, monkeypatch):
    import xarray as xr

    from tiltrotor.sim.results import Results

    res = Results.load(here / "R.nc")

    def broken(self, path, *a, **kw):
        Path(path).write_bytes(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError, match="No space"):
        res.save(here / "again.nc")
    assert not list(here.glob("again.nc*"))


_SIZES = [
    ("I8", ["hover", "--duration", "1e6", "--out", "h"], ["--duration", "3600"]),
    ("S1", ["openloop", "--duration", "1e6", "--out", "o"], ["--duration", "3600"]),
    ("S2", ["openloop", "--duration", "-1", "--out", "o"], ["--duration"]),
    ("S3", ["openloop", "--dt", "0", "--duration", "0.1", "--out", "o"], ["--dt"]),
    ("S4", ["openloop", "--dt", "nan", "--duration", "0.1", "--out", "o"], ["--dt"]),
    ("S4b", ["openloop", "--swing", "inf", "--out", "o"], ["--swing"]),
    ("S5", ["hover", "--duration", "0", "--out", "h"], ["--duration"]),
    ("S6", ["hover", "--duration", "nan", "--out", "h"], ["--duration"]),
    ("S7", ["hover", "--duration", "inf", "--out", "h"], ["--duration"]),
    ("S9", ["animate", "R.nc", "--fps", "1e9", "--out", "a.gif"], ["--fps", "at most"]),
    ("S9b", ["animate", "R.nc", "--speed", "1e-9", "--out", "a.gif"], ["--speed", "frames"]),
    ("S22", ["run", "--duration", "3601", "--out", "o", "--quiet"], ["simulation.duration"]),
    ("S19", ["trim", "--psi", "nan"], ["--psi"]),
    ("S24", ["robustness", "--duration", "1e6", "--out", "o", "--quiet"], ["--duration"]),
    ("S21", ["export-c", "--out", "e", "--duration", "1e6"], ["simulation.duration"]),
]


@pytest.mark.parametrize("case,argv,needles", [pytest.param(*c, id=c[0]) for c in _SIZES])
def test_sizes_are_bounded_before_anything_runs(capsys, here, monkeypatch, case, argv, needles):
    import time as _time

    monkeypatch.chdir(here)
    t0 = _time.perf_counter()
    _main_error(capsys, *argv, needles=needles)
    assert _time.perf_counter() - t0 < 60  # they hung (hover, openloop, animate) before


@pytest.mark.parametrize(
    "case,old,new,needles",
    [
        pytest.param(
            "I5",
            "seed = 0 ",
            "seed = 99999999999999999999 ",
            ["simulation.seed: must be an integer in [0, 2**63)"],
            id="I5",
        ),
        pytest.param(
            "S17", "seed = 0 ", "seed = 9223372036854775808 ", ["simulation.seed"], id="S17"
        ),
        pytest.param(
            "I26",
            "the nominal run.",
            'the nominal run.\n[[disturbance]]\ntype = "sine"\nchannel = "x"\n'
            "amplitude = 0.5\nfrequency = 1e9\n",
            ["disturbance[3].frequency", "Nyquist", "plant_dt"],
            id="I26",
        ),
        pytest.param(
            "G1",
            "the nominal run.",
            'the nominal run.\n[[disturbance]]\ntype = "sine"\nchannel = "x"\n'
            "amplitude = 0.5\nfrequency = 166.67\n",
            ["disturbance[3].frequency", "Nyquist"],
            id="G1",
        ),
        pytest.param(
            "G1b",
            "the nominal run.",
            'the nominal run.\n[[disturbance]]\ntype = "sine"\nchannel = "x"\n'
            "amplitude = 0.5\nfrequency = 50.0\n",
            ["disturbance[3].frequency", "inner period"],
            id="G1b",
        ),
        pytest.param(
            "I17",
            "the nominal run.",
            'the nominal run.\n[[disturbance]]\ntype = "wind"\nmean_speed = 1e300\n',
            ["disturbance[3].mean_speed", "<= 100"],
            id="I17",
        ),
        pytest.param(
            "G5",
            "the nominal run.",
            'the nominal run.\n[[disturbance]]\ntype = "wind"\nmean_speed = 1e6\n',
            ["disturbance[3].mean_speed"],
            id="G5",
        ),
    ],
)
def test_signals_and_seeds_out_of_range(capsys, here, case, old, new, needles):
    f = _edited(here, here / "S.toml", old, new, name="bad.toml")
    _main_error(capsys, "run", f, "--out", here / "o", *_QUIET, needles=needles)
    assert not (here / "o").exists() or not list((here / "o").iterdir())


def test_the_largest_seed_and_a_slow_sine_fly(capsys, here):
    # S18, G2: the accepted ends of the ranges
    text = (here / "S.toml").read_text().replace("seed = 0 ", "seed = 9223372036854775807 ")
    text = text.replace(
        "the nominal run.",
        'the nominal run.\n[[disturbance]]\ntype = "sine"\nchannel = "x"\n'
        "amplitude = 0.2\nfrequency = 10.0\n",
    )
    (here / "ok.toml").write_text(text)
    code, err = _main(capsys, "run", here / "ok.toml", "--out", here / "o", *_QUIET)
    assert code == 0, err
    from tiltrotor.sim.results import Results

    assert Results.load(here / "o" / "results.nc").meta["seed"] == 2**63 - 1


@pytest.mark.parametrize("case", ["I23", "C14", "C15", "C16"])
def test_files_that_are_not_utf8_are_named(capsys, here, case):
    from tiltrotor.control.config import default_controller_path

    f = here / "latin1.toml"
    source = {
        "I23": here / "S.toml",
        "C14": _campaign_file(here / "c.toml"),
        "C15": default_parameter_path(),
        "C16": default_controller_path(),
    }[case]
    f.write_bytes(b"# caf\xe9 \xec\n" + source.read_bytes())
    argv = {
        "I23": ["run", f, "--out", here / "o", "--quiet"],
        "C14": ["campaign", f, "--store", here / "st", "--quiet"],
        "C15": ["trim", "--params", f],
        "C16": ["design", "--controller", f],
    }[case]
    _main_error(capsys, *argv, needles=[str(f), "not UTF-8", "0xe9"])


_PLANS = [
    (
        "I6",
        {"extra": '[[grid]]\npath = "plant.mass.main_body"\nlinspace = [0.0, 0.1, 1e9]\n'},
        [],
        ["campaign: 2000000000 flights", "campaign.max_flights"],
    ),
    ("S12", {}, ["--runs", str(10**12)], ["campaign.max_flights"]),
    (
        "S13",
        {
            "extra": '[[grid]]\npath = "plant.mass.main_body"\nlinspace = [0.9, 1.1, 1e5]\n'
            '[[grid]]\npath = "plant.geometry.rope_length"\nlinspace = [0.9, 1.1, 1e5]\n'
        },
        [],
        ["20000000000 flights"],
    ),
    ("S14", {"runs": 10**7, "controllers": '["tube", "lqr"]'}, [], ["20000000 flights"]),
    ("S14b", {"settings": "max_flights = 1"}, [], ["2 flights", "max_flights = 1"]),
    ("I27", {"controllers": "[]"}, [], ["campaign.controllers"]),
    ("I27b", {}, ["--controllers", ","], ["--controllers: no controller"]),
    (
        "I22",
        {"extra": '[[grid]]\npath = "plant.source.paper"\nvalues = [1.0]\n'},
        [],
        ["plant.source.paper", "not a numeric parameter"],
    ),
    ("S15", {}, ["--workers", "100000"], ["--workers", "--scheduler"]),
    ("S20", {"settings": "timeout = nan"}, [], ["campaign.timeout", "finite"]),
    (
        "S25",
        {"extra": '[[grid]]\npath = "plant.mass.main_body"\nlinspace = [0.9, 1.1, 2.5]\n'},
        [],
        ["linspace", "positive integer"],
    ),
    ("I28a", {}, ["--scheduler", "not an address"], ["--scheduler", "not a scheduler address"]),
    ("I28c", {}, ["--scheduler", "tcp://host"], ["--scheduler", "SCHEME://HOST:PORT"]),
    ("I28d", {}, ["--scheduler", "tcp://127.0.0.1:99999"], ["--scheduler"]),
    (
        "I28e",
        {},
        ["--scheduler", "tcp://127.0.0.1:8786", "--connect-timeout", "0"],
        ["--connect-timeout"],
    ),
]


@pytest.mark.parametrize("case,kw,argv,needles", [pytest.param(*c, id=c[0]) for c in _PLANS])
def test_campaign_plans_refused_at_once(capsys, tmp_path, case, kw, argv, needles):
    import time as _time

    f = _campaign_file(tmp_path / "c.toml", **kw)
    t0 = _time.perf_counter()
    _main_error(
        capsys, "campaign", f, "--store", tmp_path / "st", "--quiet", *argv, needles=needles
    )
    assert _time.perf_counter() - t0 < 20  # no design, no flight, no cluster
    assert not (tmp_path / "st").exists()


def test_an_unreachable_scheduler_fails_within_the_connect_timeout():
    import time as _time

    from tiltrotor._config import ConfigError
    from tiltrotor.campaign.runner import _cluster

    t0 = _time.perf_counter()
    with pytest.raises(ConfigError, match=r"--scheduler: no Dask scheduler answered .* 1 s"):
        _cluster(None, "tcp://127.0.0.1:9", connect_timeout=1.0)
    assert _time.perf_counter() - t0 < 10  # 30 s before, whatever the wait


@pytest.mark.parametrize(
    "case,factory,needles",
    [
        pytest.param("I15", "os:getcwd", ["not a controller factory", "os:getcwd"], id="I15"),
        pytest.param("C17", "nonexistent_module_24:make", ["cannot import"], id="C17"),
        pytest.param("C18", "os.path", ["cannot import"], id="C18"),
        pytest.param("C19", "builtins:slice", ["did not build a controller", "slice"], id="C19"),
        pytest.param("C19b", "math:pi", ["not callable"], id="C19b"),
    ],
)
def test_a_factory_that_is_not_a_controller_factory(case, factory, needles, design, plant):
    from tiltrotor.campaign import build_controller

    with pytest.raises(ValueError) as err:  # ConfigError, or ConformanceError: exit code 2
        build_controller("mine", factory, plant.params, design, design.config)
    msg = str(err.value)
    assert msg.startswith("controllers.mine.factory: ") and "\n" not in msg
    for n in needles:
        assert n in msg, msg


def test_a_tiny_timeout_marks_the_row_timeout(tmp_path, design):
    # I9: with timeout = 1e-6 the flights completed anyway
    from tiltrotor.campaign import Plan, execute, load_campaign

    f = _campaign_file(tmp_path / "c.toml", settings="timeout = 1e-6")
    plan = Plan(*load_campaign(f))
    for i in range(2):
        task = plan.task(i, "tube", design.key, None)
        row = execute(task, design, plan.params.to_dict(), _METRICS)
        assert row["status"] == "timeout" and "timeout" in row["message"], row
        assert np.isfinite(row["rms_xy"])  # what flew is measured


def _symbol_less_library(tmp_path: Path) -> bytes:
    import subprocess as sp

    src = tmp_path / "empty.c"
    src.write_text("int nothing_here(void) { return 0; }\n")
    sp.run(["cc", "-shared", "-fPIC", str(src), "-o", str(tmp_path / "empty.so")], check=True)
    return (tmp_path / "empty.so").read_bytes()


@pytest.mark.parametrize("case", ["I16", "C20"])
def test_a_cached_library_without_its_symbols_is_rebuilt(tmp_path, monkeypatch, case):
    # a valid size/hash record, but the library lacks the symbols (I16) or is not one (C20)
    from tiltrotor.build.cache import CacheWarning, write_verified
    from tiltrotor.build.compiler import compile_sources, load_library

    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path / "cache"))
    name = f"symbol_probe_{case.lower()}"
    files = {f"{name}.c": "int tiltrotor_init(int x) { return 2 * x; }\n"}
    path = compile_sources(name, files)  # compiled, not loaded by this process
    data = _symbol_less_library(tmp_path) if case == "I16" else os.urandom(4096)
    write_verified(path, data)  # what passes the record check, yet is no such library
    with pytest.warns(CacheWarning, match=f"damaged cache entry .*{name}.* rebuilding it"):
        lib = load_library(name, files, symbols=("tiltrotor_init",))
    assert lib.tiltrotor_init(21) == 42
    assert path.read_bytes() != data


def test_a_compiled_function_without_its_symbols_is_rebuilt(tmp_path, monkeypatch):
    import casadi as ca

    from tiltrotor.build.cache import CacheWarning, write_verified
    from tiltrotor.build.compiler import _compile_library, _densified, compile_native

    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path / "cache"))
    x = ca.SX.sym("x", 2)
    fun = ca.Function("symbol_probe_fn", [x], [ca.densify(2 * x)], ["x"], ["y"])
    path = _compile_library(_densified(fun))  # the library compile_native loads, not loaded yet
    write_verified(path, _symbol_less_library(tmp_path))
    with pytest.warns(CacheWarning, match="symbol_probe_fn"):
        f = compile_native(fun)
    np.testing.assert_allclose(f([1.0, 2.0]), [2.0, 4.0])


# I4 (SIGTERM gave exit 143 and no results.nc): test_quiet_interrupt's
# test_run_interrupted_keeps_its_results. I7 (--runs 1000000 stored nothing in 150 s, held 717
# MB and ignored Ctrl-C for 120 s): test_quiet_interrupt's test_campaign_interrupted_mid_flight,
# a million runs interrupted mid-flight by Ctrl-C to the process group or SIGTERM to the group
# or the command alone


def test_a_closed_stdout_is_not_a_traceback(tmp_path):
    # G9: `tiltrotor trim --json | head -c 0`
    r, w = os.pipe()
    os.close(r)
    proc = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "trim", "--json"],
        stdout=w,
        stderr=subprocess.PIPE,
        text=True,
        timeout=120,
    )
    os.close(w)
    assert "Traceback" not in proc.stderr and proc.stderr.strip() == "", proc.stderr
    assert proc.returncode == 1


def test_an_interrupted_cluster_start_finishes_then_is_closed():
    # SIGTERM during the LocalCluster's start left worker processes that hung the exit
    from tiltrotor.campaign.runner import _uninterrupted

    undone = []

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.2)
        t0 = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            _uninterrupted(lambda: (time.sleep(1.0), "cluster")[1], undone.append)
        assert time.perf_counter() - t0 >= 1.0  # the start ran to its end ...
        assert undone == ["cluster"]  # ... and what it made was closed
        assert _uninterrupted(lambda: "again", undone.append) == "again"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_a_plant_override_on_a_text_entry_names_the_key(tmp_path, capsys):
    """Issue 24 C21: a [plant] factor on a string entry was `could not convert string to
    float: 'Tube-based MPC...'`."""
    from tiltrotor.cli import main
    from tiltrotor.scenario.scenario import default_scenario_path

    text = (
        Path(default_scenario_path())
        .read_text()
        .replace("[plant]", '[plant]\n"source.paper" = 2.0')
    )
    sc = tmp_path / "s.toml"
    sc.write_text(text)
    assert main(["run", str(sc), "--quiet", "--no-figures", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "source.paper: not a numeric parameter" in err[0], err
