"""Parity of every branch of logic written in both Python and C: the flown plant's actuator clip
(with limits below the controller's), each condition of the safety monitor, and each way a
flight stops (the envelope, a non-finite state, a plug-in fault)."""

import copy
import dataclasses

import numpy as np
import pytest

from tiltrotor._config import from_table
from tiltrotor.build.compiler import compiler_available
from tiltrotor.control.baselines import cascade
from tiltrotor.control.config import load_controller_config
from tiltrotor.model import load_parameters
from tiltrotor.native.loop import closed_loop_library, safety_code
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, SafetyMonitor, run_closed_loop

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler")


def _scenario(**tables) -> Scenario:
    data = copy.deepcopy(load_scenario().to_dict())
    data.update(tables)
    return from_table(Scenario, data)


def _both(scenario, **kw):
    out = []
    for loop in ("python", "compiled"):
        try:
            res = run_closed_loop(scenario, loop=loop, **kw)
        except IncompleteRun as exc:
            res = exc.results
        assert res.meta["loop"] == loop
        out.append(res)
    return out


def _monitor_key(message: str) -> str:
    if not message:
        return "safe"
    if message == "non-finite state":
        return "nonfinite"
    if message.startswith("tilt"):
        return "tilt"
    if message.startswith("load angle"):
        return "load"
    return message[1]  # "|x error| = ..."


def test_safety_monitor_conditions_agree(design):
    """Every condition of the envelope, each on the states around its own boundary (and
    NaN anywhere): tr_sim_unsafe names the same first broken condition as SafetyMonitor."""
    config = load_controller_config()
    native = closed_loop_library(cascade(load_parameters(), design, config)).native
    sc = load_scenario()
    monitor = SafetyMonitor(sc.safety, config.outer.E)
    safety = (monitor.tilt_max, monitor.load_max, monitor.pos_max)
    rng = np.random.default_rng(5)
    seen = set()
    x0 = design.trim.x
    for k in range(3000):
        x = x0.copy()
        which = k % 6
        if which == 0:  # tilt around its bound
            x[3:5] = rng.normal(0, monitor.tilt_max / 1.2, 2)
        elif which == 1:  # rope around its bound
            x[8:10] = rng.normal(0, monitor.load_max / 1.2, 2)
        elif which in (2, 3, 4):
            x[which - 2] += rng.uniform(-1.2, 1.2) * monitor.pos_max[which - 2]
        else:
            x[rng.integers(20)] = rng.choice([np.nan, np.inf, -np.inf])
        x[3:5] += rng.normal(0, 0.02, 2)
        x[8:10] += rng.normal(0, 0.02, 2)
        r = np.zeros((4, 5))
        r[0:3, 0] = rng.normal(0, 0.05, 3)
        key = _monitor_key(monitor(x, r[2:4], r[0:2]))
        assert safety_code(native, safety, x, r) == key, (k, x)
        seen.add(key)
    assert seen == {"safe", "nonfinite", "tilt", "load", "x", "y", "z"}


def test_actuator_clip_with_limits_below_the_controllers():
    """The flown vehicle has less thrust and servo torque than the controller assumes: both
    loops clip the same steps to the same values and count them alike. Without the disturbance
    estimate: the vehicle is lost within a second, and an estimate read from the residuals of
    that flight amplifies the two QP solvers' 1e-13 roundings a thousandfold per outer step
    (2e-8 at the loss; the estimate's parity is pinned on a flight that holds, in
    test_compiled_loop)."""
    sc = _scenario(
        trajectory={"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.0},
        initial={"position": [0.4, -0.3, 0.15], "load_angles": [0.1, 0.0]},
        plant={"actuators.thrust_max": 0.85, "actuators.tilt_torque_max": 0.02},
        simulation={"duration": 4.0, "plant_dt": 0.003, "seed": 2},
    )
    cfg = load_controller_config()
    cfg = dataclasses.replace(cfg, outer=dataclasses.replace(cfg.outer, disturbance_gain=0.0))
    a, b = _both(sc, config=cfg)
    assert a.meta["status"] == b.meta["status"]
    assert a.meta["counters"] == b.meta["counters"]
    assert a.meta["counters"]["plant_saturated_steps"] > 0
    lo, hi = load_parameters().scaled(sc.plant).actuator_limits()
    for res in (a, b):
        assert np.all(res["u"] >= lo - 1e-15) and np.all(res["u"] <= hi + 1e-15)
    np.testing.assert_array_equal(a["saturated"], b["saturated"])
    scale = np.abs(a["u"]).max()
    assert np.abs(a["u"] - b["u"]).max() <= 1e-9 * scale
    assert np.abs(a["x"] - b["x"]).max() <= 1e-9 * max(1.0, np.abs(a["x"]).max())


def _stopped_alike(a, b, status="diverged"):
    assert a.meta["status"] == b.meta["status"] == status
    assert a["x"].shape == b["x"].shape  # the same step
    ta = a.meta["status_message"].split(":")[0]
    assert ta == b.meta["status_message"].split(":")[0]  # "lost control at t = ... s"
    return a.meta["status_message"], b.meta["status_message"]


def test_each_stop_code_stops_both_loops_at_the_same_step():
    # the envelope (the position bound)
    hover = {"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.3}
    sim = {"duration": 8.0, "plant_dt": 0.003, "seed": 7}
    lost = _scenario(
        trajectory=hover,
        initial={"position": [2.4, 2.4, 0.0], "load_angles": [0.6, 0.6]},
        simulation=sim,
    )
    ma, mb = _stopped_alike(*_both(lost))
    assert ma == mb and "lost control" in ma
    # a non-finite plant state (a force no vehicle survives)
    blown = _scenario(
        trajectory=hover,
        disturbance=[{"type": "step", "channel": "z", "start": 1.0, "amplitude": 1e306}],
        simulation=sim,
    )
    ma, mb = _stopped_alike(*_both(blown))
    assert "non-finite" in ma and "non-finite" in mb

    # a plug-in fault: a user's reference that turns non-finite beyond its own duration
    # (stopped before it reaches the controller, with its own status)
    class Failing:
        duration = 1.5

        def __call__(self, t):
            r = np.zeros((4, 5))
            return r * np.nan if t >= 2.0 else r

    a, b = _both(_scenario(trajectory=hover, simulation=sim), reference=Failing())
    assert a["x"].shape == b["x"].shape
    ma, mb = a.meta["status_message"], b.meta["status_message"]
    assert a.meta["status"] == b.meta["status"] == "plugin_fault"
    assert ma == mb and ma.startswith("reference at t = 2.004 s returned a non-finite value")
