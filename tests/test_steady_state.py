"""The margins' flights to their steady states (issue 33): the state the compiled cascade ends
in, read out of its C context, is the Python cascade's after the same flight in the Python
loop; the vehicles whose servos quantise settle without their encoder step and dead band."""

import dataclasses
import math

import numpy as np

from tiltrotor.analysis.envelope import HELD
from tiltrotor.analysis.steady_state import (
    Cruise,
    OperatingPoint,
    settle,
    settle_scenario,
    smooth_vehicle,
)
from tiltrotor.control.baselines import cascade
from tiltrotor.model.params import load_parameters
from tiltrotor.native.cascade_state import read_state
from tiltrotor.sim import load_scenario
from tiltrotor.sim.closed_loop import fly_prepared, prepare


def test_the_compiled_cascade_s_state_is_the_python_cascade_s(design):
    """A cruise under a held push (every part of the state away from its start: integrals,
    Upsilon, the disturbance estimate, a shaper transition in flight), flown by both loops:
    the state read out of the C context equals the Python cascade's."""
    config, params = design.config, design.params
    duration = 30 * config.outer.Ts
    sc = settle_scenario(load_scenario(), duration, HELD.along("diagonal"))
    assert HELD.start < duration - 1.0  # the push acts for a while
    ref = Cruise((0.6, -0.3), 0.4, duration, config.inner.Ts)
    states = {}
    for loop in ("compiled", "python"):
        ctrl = cascade(params, design, config)
        setup = prepare(
            sc, config, params, reference=ref, controller=ctrl, design=design, loop=loop
        )
        fly_prepared(setup)
        if loop == "compiled":
            states[loop] = read_state(setup.native)
        else:
            oc = ctrl.outer.controller
            states[loop] = (ctrl.inner.state, ctrl.shaped_attitude(), oc.snapshot())
    c, (s, shaped, memory) = states["compiled"], states["python"]
    np.testing.assert_allclose(c.inner, s, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c.shaped_attitude, shaped, rtol=1e-9, atol=1e-9)
    assert np.abs(shaped[:, 1:]).max() > 1e-3  # a transition in flight
    assert memory.ups is not None and c.outer.ups is not None
    for f in dataclasses.fields(memory):
        ours, theirs = getattr(c.outer, f.name), getattr(memory, f.name)
        np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12, err_msg=f.name)
    assert np.abs(memory.integral).max() > 1e-4 and np.abs(memory.dhat).max() > 0


def test_a_settle_flight_ends_where_the_cascade_state_says(design):
    """settle() flies the paper vehicle compiled: the held input of the state read out is the
    input the flight applied last, and the outer memory is the controller's."""
    flight = settle(
        OperatingPoint("held", force=(4.0, 0.0, 0.0), yaw=math.pi / 4),
        load_scenario(),
        design.config,
        design.params,
        design,
    )
    assert flight.results.meta["loop"] == "compiled" and not flight.lost
    u_last = flight.results.arrays["u"][-2]  # the last step's input (the final row repeats it)
    np.testing.assert_array_equal(flight.state.inner[8:12], u_last)
    snap = flight.controller.outer.controller.snapshot()
    np.testing.assert_array_equal(snap.dhat, flight.state.outer.dhat)


def test_servos_that_quantise_settle_without_their_encoder_step_and_dead_band():
    """The settle flights fly the vehicle the linearisation takes: a servo's encoder step and
    dead band off, everything else the vehicle's own."""
    paper = load_parameters()
    assert smooth_vehicle(paper) is paper
    hw = load_parameters("hardware")
    smooth = smooth_vehicle(hw)
    assert hw.tilt.encoder_resolution_deg > 0 and hw.tilt.deadband_deg > 0
    assert smooth.tilt.encoder_resolution_deg == 0 and smooth.tilt.deadband_deg == 0
    assert (
        smooth.replace(
            **{
                "actuators.tilt.deadband_deg": hw.tilt.deadband_deg,
                "actuators.tilt.encoder_resolution_deg": hw.tilt.encoder_resolution_deg,
            }
        )
        == hw
    )
    assert smooth_vehicle(smooth) is smooth


def test_a_settle_flight_lost_every_time_ends_in_one_line_and_ctrl_c_is_not_retried(
    design, monkeypatch
):
    """A point whose settle flight is lost at every attempt raises LostControl naming the
    point (it failed with a NameError); Ctrl-C during a settle flight is not taken for a lost
    flight and flown again."""
    import pytest

    from tiltrotor.analysis import steady_state
    from tiltrotor.analysis.steady_state import SETTLE_ATTEMPTS, operating_points
    from tiltrotor.sim.closed_loop import LostControl, RunInterrupted

    flights = []

    def lost(setup):
        flights.append(setup.scenario.simulation.duration)
        res = fly_prepared(setup)  # a real flight's data, then the loss
        raise LostControl("lost control at t = 1.000 s: tilt = 1.1 rad > 1 rad", res)

    point = operating_points(quick=True)[0]
    monkeypatch.setattr(steady_state, "fly_prepared", lost)
    with pytest.raises(LostControl, match=f"{point.name!r} was lost {SETTLE_ATTEMPTS} times"):
        settle(point, load_scenario(), design.config, design.params, design)
    assert len(flights) == SETTLE_ATTEMPTS and flights == sorted(flights, reverse=True)

    def interrupted(setup):
        flights.append(None)
        raise RunInterrupted("interrupted", None)

    flights.clear()
    monkeypatch.setattr(steady_state, "fly_prepared", interrupted)
    with pytest.raises(RunInterrupted):
        settle(point, load_scenario(), design.config, design.params, design)
    assert flights == [None]
