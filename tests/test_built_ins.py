"""The built-in controllers meet the controller interface, which the runs and the campaigns
check only for a user's controller (``is_built_in``): every built-in factory, on the paper's
vehicle and on the hardware vehicle (position servos), passes ``check_controller`` here; a
subclass of any part, or a user's outer loop, is a user's and is checked in a run."""

import numpy as np
import pytest

from tiltrotor.control.baselines import (
    NominalOuterController,
    builtin_controllers,
    is_built_in,
    resolve_factory,
)
from tiltrotor.control.cascade import CascadeController, TubeMPCOuterLoop
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.control.inner import InnerController
from tiltrotor.interfaces import ConformanceError, check_controller
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim import run_closed_loop

FACTORIES = sorted({s.factory for s in builtin_controllers().values()})


@pytest.mark.parametrize("factory", FACTORIES)
def test_every_built_in_factory_builds_a_built_in_that_meets_the_interface(factory, design, plant):
    ctl = resolve_factory(factory)(plant.params, design, load_controller_config())
    assert is_built_in(ctl)
    check_controller(ctl, design.trim)


def test_the_hardware_cascade_is_a_built_in_that_meets_the_interface():
    params, config = load_parameters("hardware"), load_controller_config("hardware")
    design = get_design(params, config)[0]
    ctl = CascadeController(params, design, config)
    assert is_built_in(ctl)
    check_controller(ctl, design.trim, dt=config.inner.Ts)


class _Inner(InnerController):
    """A user's inner loop: the built-in's, with a step that returns a wrong shape."""

    def step(self, x, ref):
        return np.zeros(3)


class _Cascade(CascadeController):
    pass


def test_a_subclass_of_any_part_is_a_users_and_is_checked_in_a_run(design, plant):
    config = load_controller_config()
    sub = _Cascade(plant.params, design, config)
    outer = CascadeController(
        plant.params,
        design,
        config,
        outer=TubeMPCOuterLoop(plant.params, design, NominalOuterController),
    )
    inner = CascadeController(plant.params, design, config)
    inner.inner = _Inner(plant.params, design.inner)
    assert not is_built_in(sub) and not is_built_in(inner)
    assert is_built_in(outer)  # the built-in outer loop around a built-in planner
    outer.outer = type("UserOuter", (TubeMPCOuterLoop,), {})(plant.params, design)
    assert not is_built_in(outer)
    with pytest.raises(ConformanceError, match="shape"):
        run_closed_loop(load_scenario().shortened(0.5), controller=inner)
