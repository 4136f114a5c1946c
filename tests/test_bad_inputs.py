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

from tiltrotor.cli import _dumps
from tiltrotor.control.guards import ControllerInputError
from tiltrotor.control.outer import OuterController
from tiltrotor.model.params import default_parameter_path
from tiltrotor.sim.scenario import default_scenario_path


def _cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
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
def test_bad_scenarios_fail_before_flying(tmp_path, old, new, field):
    f = _scenario(tmp_path, old, new)
    _one_line_error(_cli("run", f, "--out", tmp_path / "out", "--quiet"), field)
    assert not (tmp_path / "out" / "results.nc").exists()


@pytest.mark.parametrize("value", ["0", "-3", "nan", "1e7"])
def test_bad_duration(tmp_path, value):
    _one_line_error(
        _cli("run", "--duration", value, "--out", tmp_path, "--quiet"), "simulation.duration"
    )


def test_vehicle_that_cannot_hover(tmp_path):
    f = _edited(tmp_path, default_parameter_path(), "thrust_max = 15.0", "thrust_max = 5")
    _one_line_error(_cli("run", "--params", f, "--quiet", "--out", tmp_path), str(f), "hover")
    g = _edited(tmp_path, default_parameter_path(), "beta_deg = 5.0", "beta_deg = 89.9", "b.toml")
    _one_line_error(_cli("trim", "--params", g), "geometry.beta_deg", "cannot hover")


def test_output_paths_checked_before_the_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    t0 = time.perf_counter()
    _one_line_error(_cli("run", "--out", blocker / "sub", "--quiet"), "--out")
    _one_line_error(
        _cli("run", "--out", tmp_path / "o", "--metrics-json", tmp_path, "--quiet"),
        "--metrics-json",
    )
    # not a timing assertion on the product: a run of the paper scenario would take > 30 s
    assert time.perf_counter() - t0 < 30


def test_infeasible_inner_rho_names_the_field(tmp_path):
    from tiltrotor.control.config import default_controller_path

    f = _edited(tmp_path, default_controller_path(), "rho = 9.0", "rho = 0.01")
    _one_line_error(_cli("design", "--controller", f), "inner.rho = 0.01", "infeasible")


def test_plot_of_a_bad_file_names_it(tmp_path):
    junk = tmp_path / "junk.nc"
    junk.write_bytes(b"not hdf5 at all")
    _one_line_error(_cli("plot", junk), str(junk))
    _one_line_error(_cli("plot", tmp_path / "missing.nc"), "missing.nc")


def test_interrupt_keeps_the_results(tmp_path, design):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tiltrotor.cli", "run", "--out", str(out), "--no-figures"]
        + ["--duration", "3600"],  # an hour of flight: still running when interrupted
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a suite started in the background inherits an ignored SIGINT, which Python keeps;
        # a terminal's Ctrl-C is what the test imitates
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # wait until the loop runs (the progress bar prints), then Ctrl-C
    deadline = time.monotonic() + 240
    seen = ""
    while "closed loop" not in seen and time.monotonic() < deadline:
        seen += os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("tiltrotor: interrupted at t = ") and "Traceback" not in err
    from tiltrotor.sim.results import Results

    res = Results.load(out / "results.nc")
    assert res.meta["status"] == "interrupted"
    n = res["t"].size
    assert 1 < n < 3600 / 0.012 and np.isfinite(res["x"]).all()
    assert json.loads((out / "metrics.json").read_text())["status"] == "interrupted"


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


def test_open_loop_tumble_stops_cleanly_and_keeps_its_data(tmp_path):
    import xarray as xr

    proc = _cli("openloop", "--out", tmp_path, "--duration", "3")
    assert proc.returncode == 3 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("tiltrotor: lost control at t = ")
    with xr.open_dataset(tmp_path / "openloop.nc") as ds:
        assert ds.attrs["status"] == "diverged" and list(ds["x"].dims) == ["time", "state"]
        assert np.isfinite(ds["x"].values).all() and ds["time"].size > 10
    ok = _cli("openloop", "--out", tmp_path / "short", "--duration", "1")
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
    from tiltrotor.sim.campaign import load_campaign
    from tiltrotor.sim.scenario import load_scenario

    monkeypatch.chdir(tmp_path)
    (tmp_path / "windy").mkdir()
    (tmp_path / "montecarlo").mkdir()
    assert load_scenario("windy").disturbance[0].type == "wind"
    assert load_campaign("montecarlo")[0].campaign.runs == 200
    with pytest.raises(ConfigError, match="is a directory"):
        read_toml(tmp_path / "windy")
