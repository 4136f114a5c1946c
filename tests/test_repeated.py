"""The Python loop's plant over an interval of n substeps: a loop of n calls of one RK4 step
(``compile_repeated``), whose object every n shares, gives what the unrolled function of n
steps gives (``compile_native`` of ``rk4_interval_function(n)``), bit for bit."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tiltrotor.build.compiler import compile_native, compile_repeated
from tiltrotor.model import load_parameters
from tiltrotor.model.actuators import (
    actuated_interval_function,
    actuated_rk4_step,
    pack_actuators,
)
from tiltrotor.model.dynamics import pack_parameters
from tiltrotor.model.simulate import _rk4_step, rk4_interval_function


def _inputs(rng, fun, params):
    """Random dense inputs of ``fun``'s sizes: a state near hover, thrusts near the weight."""
    x = rng.normal(size=fun.size_in(0)[0]) * 0.3
    u = np.array([9.0, 9.0, 0.01, -0.01]) + rng.normal(size=4)
    return [x, u, rng.normal(size=6), *params, 1e-3]


@pytest.mark.parametrize("n", [1, 2, 5])
def test_the_loop_of_steps_is_the_unrolled_interval_bit_for_bit(n, rng):
    p = pack_parameters(load_parameters())
    fun = rk4_interval_function(n)
    loop, unrolled = compile_repeated(fun, _rk4_step(), n), compile_native(fun)
    for _ in range(5):
        args = _inputs(rng, fun, [p])
        np.testing.assert_array_equal(loop(*args), unrolled(*args))


def test_the_actuated_loop_keeps_the_first_steps_effort_bit_for_bit(rng):
    hw = load_parameters("hardware")
    fun = actuated_interval_function(3)
    loop, unrolled = compile_repeated(fun, actuated_rk4_step(), 3), compile_native(fun)
    for _ in range(5):
        args = _inputs(rng, fun, [pack_parameters(hw), pack_actuators(hw)])
        for a, b in zip(loop(*args), unrolled(*args), strict=True):
            np.testing.assert_array_equal(a, b)


def test_another_count_compiles_only_its_loop(test_cache_dir):
    """The step's object is compiled once: a count not built before adds a loop object and no
    step object."""

    def objects(stem: str = "") -> set:
        return set(Path(test_cache_dir).glob(f"{stem}*.o"))

    compile_repeated(rk4_interval_function(2), _rk4_step(), 2)
    assert objects("plant_rk4_step_")
    before = objects()
    f = compile_repeated(rk4_interval_function(37), _rk4_step(), 37)
    # the count's loop object, and nothing else new (a kept test cache may hold it already)
    assert objects("plant_rk4_x37_") and objects() - before <= objects("plant_rk4_x37_")
    p = pack_parameters(load_parameters())
    x = np.zeros(20)
    x[[3, 4]] = 0.05
    args = [x, np.array([9.0, 9.0, 0.0, 0.0]), np.zeros(6), p, 1e-3]
    one = compile_repeated(rk4_interval_function(1), _rk4_step(), 1)
    y = args[0]
    for _ in range(37):  # the same as 37 single steps
        y = one(y, *args[1:])
    np.testing.assert_array_equal(f(*args), y)


def test_a_step_whose_first_output_is_not_its_state_is_refused():
    x, h = ca.SX.sym("x", 3), ca.SX.sym("h")
    step = ca.Function("bad_step", [x, h], [ca.vertcat(x, h)])
    X, H = ca.MX.sym("x", 3), ca.MX.sym("h")
    fun = ca.Function("bad_x2", [X, H], [step(X, H)])
    with pytest.raises(ValueError, match="first output"):
        compile_repeated(fun, step, 2)
