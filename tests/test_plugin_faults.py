"""A plug-in that returns, in flight, what its protocol forbids stops the run cleanly (issue 35,
items 0 and 8): a reference, a disturbance or a controller that returns NaN, a wrong shape or a
wrong type ends the run with status ``plugin_fault`` and one line naming the component, the
time, what it returned and what the protocol expects; the run until then is kept, in both
loops, and no metric is NaN beside ``no_nan``."""

import copy
import math

import numpy as np
import pytest

from tiltrotor._config import ConfigError, from_table
from tiltrotor.build.compiler import compiler_available
from tiltrotor.control.config import load_controller_config
from tiltrotor.interfaces import (
    ConformanceError,
    PluginFault,
    controller_output,
    first_bad_reference,
    force_value,
    reference_value,
)
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import PluginFailed, run_closed_loop
from tiltrotor.sim.criteria import run_metrics

HOVER = {"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.0}


def _scenario(duration: float = 2.0) -> Scenario:
    data = copy.deepcopy(load_scenario().to_dict())
    data.update(
        trajectory=HOVER,
        disturbance=[],
        simulation={"duration": duration, "plant_dt": 0.003, "seed": 3},
    )
    return from_table(Scenario, data)


class NaNWindow:
    """Hover at the origin whose x is NaN for t in [t0, t1) (a broken user reference: it passes
    the conformance check at its sample times)."""

    duration = 2.0

    # between the conformance check's samples (every 0.05 s over [0, 2]), as in the report
    def __init__(self, t0=1.205, t1=1.245, bad=np.nan):
        self.t0, self.t1, self.bad = t0, t1, bad

    def __call__(self, t):
        r = np.zeros((4, 5))
        if self.t0 <= t < self.t1:
            r[0, 0] = self.bad
        return r


def _fly(reference=None, loop="auto", **kw):
    with pytest.raises(PluginFailed) as info:
        run_closed_loop(_scenario(), reference=reference, loop=loop, **kw)
    return info.value


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_reference_stops_the_python_loop_with_its_own_status(bad):
    exc = _fly(NaNWindow(bad=bad), loop="python")
    res = exc.results
    Ts = res.meta["controller_config"]["inner"]["Ts"]
    k_bad = math.ceil(1.205 / Ts - 1e-9)  # the first inner step at or after 1.205 s
    assert res.meta["status"] == "plugin_fault"
    msg = str(exc)
    assert "\n" not in msg and msg == res.meta["status_message"]
    assert msg.startswith(f"reference at t = {k_bad * Ts:.3f} s returned a non-finite value")
    assert "row x" in msg and "(4, 5)" in msg
    assert res["x"].shape[0] == k_bad + 1  # flown until the step before, kept
    m = res.metrics
    assert m["no_nan"] is True
    assert all(
        not (isinstance(v, float) and math.isnan(v))
        for k, v in m.items()
        if k.startswith(("rms", "max_"))
    )


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_both_loops_stop_a_non_finite_reference_at_the_same_step_with_the_same_line():
    py = _fly(NaNWindow(), loop="python").results
    cc = _fly(NaNWindow(), loop="auto").results
    assert cc.meta["loop"] == "compiled"
    assert py.meta["status_message"] == cc.meta["status_message"]
    assert py["x"].shape == cc["x"].shape
    scale = np.abs(py["x"]).max()
    assert np.abs(py["x"] - cc["x"]).max() <= 1e-9 * scale
    assert not np.isnan(cc["ref"][:, [0, 1, 2, 5]]).any()


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_a_fault_inside_a_later_block_of_the_compiled_loop_stops_there():
    # beyond the first block of inputs the compiled loop samples ahead (2048 steps)
    ref = NaNWindow(t0=25.01, t1=25.05)
    ref.duration = 30.0
    with pytest.raises(PluginFailed) as info:
        run_closed_loop(_scenario(30.0), reference=ref)
    res = info.value.results
    Ts = res.meta["controller_config"]["inner"]["Ts"]
    assert res.meta["loop"] == "compiled"
    assert res["x"].shape[0] == math.ceil(25.01 / Ts - 1e-9) + 1


def test_a_reference_that_returns_nested_lists_flies_as_arrays():
    class Lists:
        duration = 1.0

        def __call__(self, t):
            return np.zeros((4, 5)).tolist()

    sc = _scenario(0.6)
    a = run_closed_loop(sc, reference=Lists(), loop="python")
    b = run_closed_loop(sc, loop="python")
    assert a.meta["status"] == "completed"
    assert np.array_equal(a["x"], b["x"])


class _Hover:
    """A user controller: the trim input, then (from ``t_bad`` on) what ``bad(u)`` returns."""

    def __init__(self, bad, t_bad=0.5):
        self.bad, self.t_bad = bad, t_bad

    def reset(self, trim):
        self.u = np.array(trim.u, dtype=float)

    def step(self, t, x, reference):
        if t >= self.t_bad:
            return self.bad(self.u)
        return self.u.copy(), {}


@pytest.mark.parametrize(
    "bad, said",
    [
        (lambda u: (u, None), "info = None (NoneType)"),
        (lambda u: (u, {}, 0), "a 3-tuple"),
        (lambda u: ("u", {}), "u = 'u' (str)"),
        (lambda u: (u[:3], {}), "u of shape (3,)"),
        (lambda u: (u * np.nan, {}), "u a non-finite value (nan) at index 0"),
        (lambda u: u, "an array of shape (4,)"),
        (lambda u: None, "None (NoneType)"),
        (lambda u: ([1.0, "x", 0.0, 0.0], {}), "u [1.0, 'x', 0.0, 0.0] (list)"),
    ],
)
def test_a_controller_that_returns_the_wrong_thing_in_flight_is_named(bad, said):
    exc = _fly(controller=_Hover(bad), loop="python")
    msg = str(exc)
    assert msg.startswith("controller.step at t = 0.504 s returned ")
    assert said in msg and "Controller protocol expects (u, info)" in msg
    assert exc.results.meta["status"] == "plugin_fault"
    assert exc.results["x"].shape[0] == 43  # 42 steps of 12 ms flown (t < 0.5 s)


def test_a_disturbance_that_returns_nan_in_flight_is_named():
    class Gust:
        def force(self, t, x):
            # between the conformance check's samples (every 0.5 s)
            return np.array([0.0, np.nan if 1.01 <= t < 1.04 else 0.0, 0.0])

    exc = _fly(disturbance=Gust())
    assert exc.results.meta["loop"] == "python"  # a user disturbance has no compiled form
    assert str(exc).startswith("disturbance[0].force at t = 1.020 s returned a non-finite")
    assert "at index 1" in str(exc)

    class LoadGust:
        def force(self, t, x):
            return np.zeros(3)

        def load_force(self, t, x):
            return np.zeros(2) if 1.01 <= t < 1.04 else np.zeros(3)

    exc = _fly(disturbance=LoadGust())
    assert "disturbance[0].load_force at t = 1.020 s returned of shape (2,)" in str(exc)


def test_the_api_applies_the_cli_duration_bound_to_a_user_reference():
    ref = NaNWindow(t0=-1.0, t1=-1.0)
    ref.duration = 1e11
    with pytest.raises(ConformanceError, match=r"reference.duration: 1e\+11 s is longer"):
        run_closed_loop(_scenario(), reference=ref)


@pytest.mark.parametrize("bad", [[[0.0] * 5] * 4, "paper", 3.0])
def test_what_is_not_a_reference_is_named_as_such(bad):
    with pytest.raises(ConformanceError, match=r"^reference: .* is not a Reference"):
        run_closed_loop(_scenario(), reference=bad)


@pytest.mark.parametrize("timeout", [-1.0, "10", float("nan"), True])
def test_a_timeout_that_is_not_a_budget_is_refused(timeout):
    with pytest.raises(ConfigError, match=r"^timeout: "):
        run_closed_loop(_scenario(), timeout=timeout)


def test_the_single_call_checks_against_their_protocols():
    r = reference_value(lambda t: np.ones((4, 5)), 0.0)
    assert r.dtype == float and r.shape == (4, 5)
    with pytest.raises(PluginFault, match=r"row psi"):
        reference_value(lambda t: np.vstack([np.zeros((3, 5)), np.full((1, 5), np.nan)]), 1.0)
    values = np.zeros((5, 4, 5))
    assert first_bad_reference(values, np.arange(5.0)) is None
    values[3, 2, 4] = np.inf
    i, exc = first_bad_reference(values, np.arange(5.0) * 0.5)
    assert i == 3 and exc.t == 1.5 and "row z" in str(exc)
    assert np.array_equal(force_value([1, 2, 3], "d", 0.0), [1.0, 2.0, 3.0])
    with pytest.raises(PluginFault, match=r"^d at t = 0.000 s returned of shape \(4,\)"):
        force_value(np.zeros(4), "d", 0.0)
    u, info = controller_output((np.zeros(4), {"a": 1}), 0.0)
    assert info == {"a": 1} and u.shape == (4,)


def test_no_nan_sees_a_non_finite_reference_in_a_log():
    # a log whose position reference holds NaN (as a user's own loop could write) is not
    # reported as finite, while an attitude reference a plug-in controller does not log is
    res = run_closed_loop(_scenario(0.6), loop="python")
    arrays = {k: np.array(v) for k, v in res.arrays.items()}
    arrays["ref"][:, 3:5] = np.nan
    assert run_metrics(arrays, res.meta)["no_nan"] is True
    arrays["ref"][5, 0] = np.nan
    assert run_metrics(arrays, res.meta)["no_nan"] is False


class _BadLater:
    """A user's outer loop (the README's PD) that returns ``bad(cmd, info)`` from t_bad on (the
    cascade counts its own steps: the outer loop gets no time, so it counts calls)."""

    def __init__(self, params, bad, calls_ok=10):
        import sys

        sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
        from plugin_controllers import PDOuter

        self.pd, self.bad, self.calls_ok, self.calls = PDOuter(params), bad, calls_ok, 0

    def reset(self):
        self.calls = 0

    def step(self, x, planar, u):
        self.calls += 1
        cmd, info = self.pd.step(x, planar, u)
        return (cmd, info) if self.calls <= self.calls_ok else self.bad(cmd, info)


@pytest.mark.parametrize(
    "bad, said",
    [
        (lambda c, i: (c * np.nan, i), "command a non-finite value (nan) at index 0"),
        (lambda c, i: (c, None), "info = None (NoneType)"),
        (lambda c, i: (c[:1], i), "command of shape (1,)"),
        (lambda c, i: c, "an array of shape (2,)"),
    ],
)
def test_a_user_outer_loop_that_returns_the_wrong_thing_in_flight_is_named(bad, said):
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.control.design import get_design
    from tiltrotor.model import load_parameters

    params = load_parameters()
    design, _ = get_design(params, load_controller_config())
    outer = _BadLater(params, bad)
    # the conformance check calls it 2 x 4 times at reset; then 10 good outer steps in flight
    ctrl = CascadeController(params, design, outer=outer)
    outer.calls_ok = 10
    exc = _fly(controller=ctrl, loop="python")
    assert str(exc).startswith("outer_loop.step at t = ")
    assert said in str(exc) and "OuterLoop protocol expects (command, info)" in str(exc)
    Ts_o = design.config.outer.Ts
    assert f"t = {10 * Ts_o:.3f} s" in str(exc)


class _Plant:
    """Our model behind the Plant protocol, returning ``bad`` from ``t_bad`` on."""

    def __init__(self, bad_step=None, bad_saturate=None, after=30):
        from tiltrotor.model import Plant, load_parameters

        self.params = load_parameters()
        self._model = Plant(self.params)
        self._sim = self._model.simulator(dt=0.003)
        self.bad_step, self.bad_saturate, self.after, self.calls = bad_step, bad_saturate, after, 0

    def trim(self):
        return self._model.trim()

    def step(self, x, u, d, d_load, T):
        xn = self._sim.step(x, u, np.concatenate([d, d_load]), T)
        self.calls += 1
        return self.bad_step(xn) if self.bad_step and self.calls > self.after else xn

    def saturate(self, u):
        out = self._model.saturate(u)
        return self.bad_saturate(out) if self.bad_saturate and self.calls > self.after else out


@pytest.mark.parametrize(
    "plant, said",
    [
        (_Plant(bad_step=lambda x: x[:10]), "plant.step at t = "),
        (_Plant(bad_step=lambda x: "x"), "plant.step at t = "),
        (_Plant(bad_saturate=lambda o: o[0]), "plant.saturate at t = "),
        (_Plant(bad_saturate=lambda o: (o[0], "no")), "saturated = 'no' (str)"),
        (_Plant(bad_saturate=lambda o: (o[0] * np.nan, False)), "u_applied a non-finite"),
    ],
)
def test_a_user_plant_that_breaks_its_protocol_in_flight_is_named(plant, said):
    plant.calls = -(10**6)  # the conformance check's calls are not counted
    from tiltrotor.interfaces import check_plant

    check_plant(plant)
    plant.calls = 0
    exc = _fly(plant=plant)
    assert said in str(exc) and "Plant protocol expects" in str(exc)
    assert exc.results.meta["status"] == "plugin_fault"


def test_a_user_plant_whose_state_turns_nan_diverges_as_before():
    plant = _Plant(bad_step=lambda x: x * np.nan)
    plant.calls = -(10**6)
    from tiltrotor.sim.closed_loop import LostControl

    with pytest.raises(LostControl, match="non-finite state"):
        plant.calls = 0
        run_closed_loop(_scenario(), plant=plant)


@pytest.mark.parametrize(
    "bad, said", [(lambda r: r[:, :4], "of shape (4, 4)"), (lambda r: None, "None (NoneType)")]
)
def test_a_reference_misshapen_between_the_check_samples_is_named_before_the_flight(bad, said):
    # the conformance check samples every 0.05 s; the polytope check every 0.01 s finds it
    ref = NaNWindow()
    ref.__class__ = type(
        "Misshapen",
        (NaNWindow,),
        {"__call__": lambda s, t: bad(np.zeros((4, 5))) if 0.51 <= t < 0.54 else np.zeros((4, 5))},
    )
    with pytest.raises(PluginFault, match=r"^reference at t = 0.5[1-3]0 s returned ") as info:
        run_closed_loop(_scenario(), reference=ref)
    assert said in str(info.value)
