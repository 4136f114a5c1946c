"""The estimator seam (issue 30 item 9, issue 32 item 3): an Estimator between the
measurements and the controller, checked before flight and in flight."""

from __future__ import annotations

import numpy as np
import pytest

from tiltrotor._config import ConfigError
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.interfaces import ConformanceError, check_estimator
from tiltrotor.model.params import load_parameters
from tiltrotor.scenario import load_scenario
from tiltrotor.sim.closed_loop import PluginFailed, run_closed_loop

SC = load_scenario().shortened(0.6)


class Passthrough:
    """The measured state itself: the paper's state feedback, through the seam."""

    def reset(self, trim):
        self.calls = 0

    def step(self, t, y, u):
        self.calls += 1
        return y["state"].copy(), {}


class Permuted(Passthrough):
    def step(self, t, y, u):
        return y["state"][::-1].copy(), {}


class NaNAt(Passthrough):
    def __init__(self, t_bad):
        self.t_bad = t_bad

    def step(self, t, y, u):
        x = y["state"].copy()
        if t >= self.t_bad:
            x[4] = np.nan
        return x, {}


def _trim():
    return get_design(load_parameters(), load_controller_config())[0].trim


def test_a_passthrough_estimator_flies_exactly_the_state_feedback_run():
    est = Passthrough()
    seen = run_closed_loop(SC, estimator=est)
    plain = run_closed_loop(SC, loop="python")
    assert seen.meta["loop"] == "python" and "estimator=Passthrough" in seen.meta["loop_reason"]
    assert est.calls == seen["x"].shape[0] - 1
    np.testing.assert_allclose(seen["x"], plain["x"], rtol=0, atol=1e-12)
    assert np.array_equal(seen["x_estimate"][:-1], seen["x"][:-1])  # no noise: what it measured
    assert list(seen.dataset["x_estimate"].dims) == ["time", "state"]


def test_the_check_catches_a_permuted_layout_and_a_missing_method():
    with pytest.raises(ConformanceError, match="permuted state layout"):
        check_estimator(Permuted(), _trim())
    with pytest.raises(ConformanceError, match=r"no method step\(\)"):
        check_estimator(type("E", (), {"reset": lambda self, trim: None})(), _trim())
    with pytest.raises(ConformanceError, match="permuted"):
        run_closed_loop(SC, estimator=Permuted())


def test_a_nan_in_flight_stops_cleanly_naming_the_estimator():
    with pytest.raises(PluginFailed, match=r"estimator\.step") as exc:
        run_closed_loop(SC, estimator=NaNAt(0.3))
    res = exc.value.results
    assert res.meta["status"] == "plugin_fault"
    assert 0.28 < res["t"][-1] <= 0.3 + 1e-9 and np.isfinite(res["x"]).all()


def test_an_estimator_cannot_fly_the_compiled_loop():
    with pytest.raises(ConfigError, match=r"^loop: 'compiled' impossible"):
        run_closed_loop(SC, estimator=Passthrough(), loop="compiled")
