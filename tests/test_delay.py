"""A known measurement delay, compensated by prediction (issue 20): the controller carries each
measurement forward over the delay with its nominal model and the inputs it applied."""

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tiltrotor._config import from_table
from tiltrotor.control.config import load_controller_config
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop


def _config(steps: int, measured: bool = True):
    cfg = load_controller_config()
    inner = dataclasses.replace(cfg.inner, predict_steps=steps, predict_measured_delay=measured)
    return dataclasses.replace(cfg, inner=inner)


def _delayed(name: str, duration: float, delay: int, noise=None) -> Scenario:
    data = copy.deepcopy(load_scenario(name).to_dict())
    entry = {"type": "noise", "delay_steps": delay}
    entry.update(noise or {})
    data["disturbance"] = [*data.get("disturbance", []), entry]
    data["simulation"] = {**data["simulation"], "duration": duration}
    return from_table(Scenario, data)


def _fly(sc, config, loop="auto"):
    try:
        return run_closed_loop(sc, config, loop=loop)
    except IncompleteRun as exc:
        return exc.results


@pytest.mark.parametrize("delay", [1, 2])
def test_a_compensated_delay_flies_as_if_there_were_none(delay):
    """On the nominal vehicle without forces the prediction is exact: the delayed,
    compensated flight equals the undelayed one (the square's climb and turns included)."""
    data = copy.deepcopy(load_scenario().to_dict())
    data["disturbance"] = []
    data["simulation"] = {**data["simulation"], "duration": 12.0}
    plain = from_table(Scenario, data)
    ref = _fly(plain, load_controller_config())
    data["disturbance"] = [{"type": "noise", "delay_steps": delay}]
    delayed = from_table(Scenario, data)
    res = _fly(delayed, _config(delay))  # the delay configured
    assert res.meta["status"] == ref.meta["status"] == "completed"
    scale = np.abs(ref["x"]).max()
    assert np.abs(res["x"] - ref["x"]).max() <= 1e-9 * scale
    # by default the controller compensates the delay the sensor reports: the same flight
    measured = _fly(delayed, load_controller_config())
    assert measured.meta["controller_config"]["inner"]["predict_steps"] == delay
    assert np.abs(measured["x"] - ref["x"]).max() <= 1e-9 * scale
    # and without the compensation the same delay is lost or far worse
    bare = _fly(delayed, _config(0, measured=False))
    assert bare.meta["status"] != "completed" or bare.metrics["rms_xy"] > 2 * ref.metrics["rms_xy"]


def test_both_loops_compensate_alike_under_wind_noise_and_gusts():
    sc = _delayed("windy", 8.0, 2, {"position": 0.005, "rate": 0.01})
    a, b = (_fly(sc, _config(2), loop) for loop in ("python", "compiled"))
    assert a.meta["loop"] == "python" and b.meta["loop"] == "compiled"
    assert a.meta["status"] == b.meta["status"] == "completed"
    scale = max(1.0, np.abs(a["x"]).max())
    assert np.abs(a["x"] - b["x"]).max() <= 1e-9 * scale
    assert np.abs(a["u"] - b["u"]).max() <= 1e-9 * max(1.0, np.abs(a["u"]).max())


def test_the_export_carries_the_predictor_and_matches_python(tmp_path, test_cache_dir):
    """The C99 export with the predictor builds warning-free and replays the Python
    controller's commands (the harness predicts as the library's callers must)."""
    from export_support import run_check_reusing

    from tiltrotor.control.design import get_design
    from tiltrotor.model import load_parameters
    from tiltrotor.native.export import PREDICTOR_FILES, export_c

    params, cfg = load_parameters(), _config(2)
    design, _ = get_design(params, cfg)
    sc = _delayed("paper", 1.2, 2)
    res = _fly(sc, cfg)
    reference = sc.reference()
    t = res["t"][:-1]
    refs = np.array([reference(float(tk)) for tk in t])
    export_c(tmp_path, params, design, cfg, res["x"][:-1], refs)
    assert all((tmp_path / f).exists() for f in PREDICTOR_FILES)
    assert "#define TR_PRED 2" in (tmp_path / "tr_config.h").read_text()
    # the library's objects of the session's other paper-vehicle exports (export_support)
    report, _ = run_check_reusing(tmp_path, Path(test_cache_dir) / "export-objects")
    assert report["max_abs_difference"] <= 1e-9 and report["faults"] == 0


def test_the_predictor_is_told_the_delay_only_without_sensors():
    """One rule for the loops and the export's replay (``Sensor.told_delay``): a scenario that
    reads the state through a noise delay tells its predictor that delay; a scenario with
    sensors delays their readings instead and tells it nothing (the EKF's estimate is of now)."""
    from tiltrotor.sim.measuring import Sensor

    assert Sensor.told_delay(load_scenario(), 2) == 2
    assert Sensor.told_delay(load_scenario("paper-mocap"), 2) == 0
    assert Sensor.told_delay(load_scenario(), 0) == 0
