"""The cascade in C and the compiled closed loop against their Python references.

The Python loop and :class:`~tiltrotor.control.cascade.CascadeController` (DAQP for the QP) are
the reference implementation; the compiled loop (``tr_sim.c``) with the C cascade
(``tiltrotor.c``, the Goldfarb-Idnani QP of ``tr_qp.c``) must agree on every logged state to
1e-9, on scenarios where the MPC's constraints are active, its fallbacks act, the vehicle is
lost, and with noise, delay, wind and the other planners and shaper.
"""

import copy
import dataclasses

import daqp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tiltrotor._config import ConfigError, from_table
from tiltrotor.control.baselines import builtin_controllers, configure, resolve_factory
from tiltrotor.control.cascade import CascadeController
from tiltrotor.control.config import load_controller_config
from tiltrotor.model import load_parameters
from tiltrotor.native.library import NativeCascade, solve_qp
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, RunInterrupted, RunTimeout, run_closed_loop

TOL = 1e-9


# ---------------------------------------------------------------- the QP against DAQP


def _random_qp(seed: int, n: int, nc: int):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    f = 3 * rng.normal(size=n)
    C = rng.normal(size=(nc, n))
    centre = 0.5 * rng.normal(size=n)  # a feasible point
    lo = C @ centre - rng.uniform(0.0, 1.0, nc)
    up = C @ centre + rng.uniform(0.0, 1.0, nc)
    lo[rng.uniform(size=nc) < 0.2] = -1e30  # one-sided rows
    return H, f, C, lo, up


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 10), nc=st.integers(0, 60))
@example(seed=1413, n=7, nc=17)  # DAQP at its default tolerance was 3.4e-7 from ours
def test_qp_matches_daqp_and_its_kkt_certificate(seed, n, nc):
    H, f, C, lo, up = _random_qp(seed, n, nc)
    x, status, lam, n_active = solve_qp(H, f, C, lo, up)
    assert status == 1
    # DAQP's default primal_tol (1e-6) accepts a point that far outside a weakly active row
    # (seed 1413, n 7, nc 17: 4.2e-7 outside, 3.4e-7 from ours, which is feasible to 4e-16)
    ref, _, ref_status, _ = daqp.solve(
        H, f, C, up, lo, np.zeros(nc, dtype=np.int32), primal_tol=1e-12
    )
    assert ref_status == 1
    scale = 1.0 + np.abs(ref).max()
    assert np.abs(x - ref).max() <= 1e-8 * scale
    # KKT, independent of either solver: feasibility, stationarity, signs, complementarity
    r = C @ x
    assert np.all(r >= lo - 1e-9 * (1 + np.abs(lo))) and np.all(r <= up + 1e-9 * (1 + np.abs(up)))
    grad = H @ x + f + C.T @ lam
    assert np.abs(grad).max() <= 1e-9 * (1 + np.abs(f).max() + np.abs(C.T @ lam).max())
    assert np.all((lam <= 0) | np.isclose(r, up, rtol=1e-9, atol=1e-9))
    assert np.all((lam >= 0) | np.isclose(r, lo, rtol=1e-9, atol=1e-9))
    assert n_active == np.count_nonzero(lam) <= n


def test_qp_reports_infeasible_nonfinite_and_nonconvex_problems():
    H, f = np.eye(2), np.zeros(2)
    C = np.array([[1.0, 0.0], [1.0, 0.0]])
    # x_1 >= 1 and x_1 <= 0
    assert solve_qp(H, f, C, np.array([1.0, -1e30]), np.array([1e30, 0.0]))[1] == -1
    assert solve_qp(H, f, C[:1], np.array([1.0]), np.array([0.0]))[1] == -1  # lo > up
    assert solve_qp(H, np.array([np.nan, 0.0]), C, -np.ones(2), np.ones(2))[1] == -3
    assert solve_qp(-np.eye(2), f, C, -np.ones(2), np.ones(2))[1] == -4
    x, status, _, _ = solve_qp(H, np.array([-3.0, 0.0]), C[:1], np.array([-1.0]), np.array([1.0]))
    assert status == 1 and np.allclose(x, [1.0, 0.0], atol=1e-14)  # the bound is active


def test_qp_edge_cases_of_bounds_and_scaling():
    H, f = np.eye(2), np.array([-3.0, 0.0])
    row = np.array([[1.0, 0.0]])
    # a lower bound of +inf (or an upper bound of -inf) cannot be met
    assert solve_qp(H, f, row, np.array([np.inf]), np.array([np.inf]))[1] == -1
    assert solve_qp(H, f, row, np.array([-np.inf]), np.array([-np.inf]))[1] == -1
    # a badly scaled row is still met to its own tolerance: 1e8 x_1 >= 1e8
    x, status, _, _ = solve_qp(H, np.array([-(1 - 5e-5), 0.0]), 1e8 * row, [1e8], [1e30])
    assert status == 1 and abs(x[0] - 1.0) <= 1e-12
    # an overflowing unconstrained minimiser is reported, not returned as optimal
    assert solve_qp(1e-310 * np.eye(2), np.ones(2), row, [-1.0], [1.0])[1] in (-3, -4)


def test_qp_on_the_mpc_problems_with_active_constraints(design):
    """The tube MPC's own QPs (tightened, terminal rows), far from the origin so that rows are
    active: the same optimum as DAQP."""
    ctrl = CascadeController(load_parameters(), design)
    mpc = ctrl.outer.controller.mpc
    rng = np.random.default_rng(3)
    n_active = n_solved = 0
    for _ in range(150):
        iota = rng.dirichlet(np.ones(4))
        x0 = rng.normal(size=10) * np.array([0.6, 0.6, 0.1, 0.1, 0.8, 0.8, 0.3, 0.3, 0.2, 0.2])
        prob, _ = mpc.problem_at(iota, x0)
        x, status, lam, na = solve_qp(prob.H, prob.f, prob.C, prob.lower, prob.upper)
        ref, _, ref_status, _ = daqp.solve(
            prob.H, prob.f, prob.C, prob.upper, prob.lower, np.zeros(prob.C.shape[0], np.int32)
        )
        assert (status == 1) == (ref_status == 1)
        if status == 1:
            assert np.abs(x - ref).max() <= 1e-9 * (1 + np.abs(ref).max())
            n_active += na
            n_solved += 1
    # the sample really exercised active constraints (and infeasible problems)
    assert n_active >= 20 and 30 <= n_solved < 150


# ---------------------------------------------------------------- the loops against each other


def _scenario(**tables) -> Scenario:
    data = copy.deepcopy(load_scenario().to_dict())
    for key, value in tables.items():
        data[key] = value
    return from_table(Scenario, data)


def _hover(duration, position=(0.0, 0.0, 0.0), load=(0.0, 0.0), disturbance=()):
    return _scenario(
        trajectory={"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.3},
        disturbance=list(disturbance),
        initial={"position": list(position), "load_angles": list(load)},
        simulation={"duration": duration, "plant_dt": 0.003, "seed": 7},
    )


def _both(scenario, config=None, controller=None, **kw):
    """(python, compiled) runs, or the IncompleteRun results when a run stops early."""
    out = []
    for loop in ("python", "compiled"):
        ctrl = controller() if controller else None
        try:
            res = run_closed_loop(scenario, config, controller=ctrl, loop=loop, **kw)
        except IncompleteRun as exc:
            res = exc.results
        out.append(res)
    assert out[0].meta["loop"] == "python" and out[1].meta["loop"] == "compiled"
    return out


def _assert_agree(a, b, tol=TOL):
    assert a.meta["status"] == b.meta["status"], (
        a.meta["status_message"],
        b.meta["status_message"],
    )
    assert a.meta["status_message"] == b.meta["status_message"]
    for name in a.arrays:
        if name.startswith("t_") and name != "t_outer_log":
            continue  # wall-clock timings
        x, y = a[name], b[name]
        assert x.shape == y.shape, name
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            finite = np.isfinite(x)
            np.testing.assert_array_equal(finite, np.isfinite(y), err_msg=name)
            scale = max(1.0, float(np.abs(x[finite]).max(initial=0.0)))
            assert np.abs(x[finite] - y[finite]).max(initial=0.0) <= tol * scale, name
    assert a.meta["counters"] == b.meta["counters"]


def test_loops_agree_on_the_shortened_paper_scenario():
    a, b = _both(load_scenario().shortened(14.0))
    _assert_agree(a, b)
    assert a.meta["status"] == "completed"


def _tuned(**outer):
    """The shipped configuration with these outer settings."""
    cfg = load_controller_config()
    return dataclasses.replace(cfg, outer=dataclasses.replace(cfg.outer, **outer))


def _hard_config():
    """The shipped configuration without the soft problem: an infeasible QP falls back."""
    return _tuned(soft_penalty=0.0)


#: The tuning before issue 20's (a 3 N rate limit, no rate weight): its rate rows bind more often
LEGACY = {"rate_limit": 3.0, "rate_weight": (0.0, 0.0)}


def test_loops_agree_with_active_constraints_and_rate_rows():
    """A 0.97 m offset (E_x = 1 m) and a 0.27 rad swing: tightened rows and rate rows are
    active at 5 steps, the rate rows make the QP infeasible 7 times (dropped, then the fallback
    acts; with the soft problem, that solves it)."""
    sc = _hover(6.0, position=(0.8, -0.5, 0.2), load=(0.25, -0.1))
    a, b = _both(sc, _tuned(soft_penalty=0.0, **LEGACY))
    _assert_agree(a, b)
    assert a.meta["status"] == "completed"
    assert np.count_nonzero(a["outer_active"]) >= 5
    assert a.meta["counters"]["outer_rate_dropped"] >= 1
    assert a.meta["counters"]["outer_fallbacks"] >= 1
    _assert_agree(*_both(sc))  # the shipped tuning
    a, b = _both(sc, _tuned(**LEGACY))
    _assert_agree(a, b)
    c = a.meta["counters"]
    assert c["outer_fallbacks"] == 0 and c["outer_soft_steps"] >= 1
    assert 1 <= c["outer_feasibility_lost"] <= c["outer_soft_steps"]
    assert np.count_nonzero(a["outer_slack"]) == c["outer_soft_steps"]


def test_loops_agree_with_the_disturbance_estimate_and_it_finds_a_held_force():
    """The offset-free estimate (issue 21) in both loops: a held 3 N push along y, under a yaw
    of 0.3 rad (the estimate is kept inertial), is estimated to 2 % within 6 s of its start, and
    the residual the tube sees after the transient is a tenth of the one without the estimate."""
    from tiltrotor.sim.criteria import tube_residuals

    sc = _hover(
        12.0, disturbance=[{"type": "step", "channel": "y", "start": 2.0, "amplitude": 3.0}]
    )
    a, b = _both(sc, _tuned(disturbance_gain=0.1))
    _assert_agree(a, b)
    assert a.meta["status"] == "completed"
    d = a["outer_disturbance"]
    t = a["t_outer_log"]
    assert np.abs(d[t < 2.0]).max() < 1e-12  # at rest, nothing to estimate
    late = t >= 8.0
    np.testing.assert_allclose(d[late], np.tile([0.0, 3.0], (late.sum(), 1)), atol=0.06)
    plain = run_closed_loop(sc, _tuned(disturbance_gain=0.0), loop="compiled")
    w, w0 = np.abs(tube_residuals(a.arrays)), np.abs(tube_residuals(plain.arrays))
    calm = t[1:] >= 8.0
    assert w[calm][:, 4:8].max() < 0.1 * w0[calm][:, 4:8].max()
    assert not plain["outer_disturbance"].any()


def test_loops_stay_close_at_the_edge_of_the_envelope():
    """A 1.2 m offset (beyond E) and a 0.32 rad swing: the QP is infeasible at 17 outer steps
    (feedback and shifted-plan fallbacks, or the soft problem). The flight is chaotic there, and
    the 1e-13 differences of the two QP solvers' roundings grow over 6 s; the two loops still
    take the same decisions at every step."""
    sc = _hover(6.0, position=(1.1, -0.5, 0.2), load=(0.3, -0.1))
    a, b = _both(sc, _tuned(soft_penalty=0.0, **LEGACY))
    _assert_agree(a, b, tol=1e-6)
    assert a.meta["counters"]["outer_fallbacks"] >= 12
    a, b = _both(sc)  # the shipped tuning, with the soft problem
    _assert_agree(a, b, tol=1e-6)
    assert a.meta["counters"]["outer_fallbacks"] == 0
    assert a.meta["counters"]["outer_soft_steps"] >= 8


def test_loops_agree_with_wind_noise_delay_and_gusts():
    sc = _scenario(
        disturbance=[
            {"type": "wind", "mean_speed": 3.0, "direction": 40.0, "intensity": "moderate"},
            {"type": "noise", "position": 0.002, "attitude": 0.002, "rate": 0.01, "delay_steps": 1},
            {"type": "step", "channel": "y", "start": 2.0, "amplitude": 3.0},
            {"type": "sine", "channel": "z", "amplitude": 0.5, "frequency": 0.4},
        ],
        simulation={"duration": 8.0, "plant_dt": 0.003, "seed": 11},
    )
    a, b = _both(sc)
    _assert_agree(a, b)
    assert np.abs(a["d_load"]).max() > 0  # the wind's drag on the load was applied


def test_loops_agree_across_input_blocks_with_noise(monkeypatch):
    """The compiled loop computes its inputs in blocks; a chunk that crosses a block's end must
    keep the noise already drawn (one draw per step, in order, as the Python loop)."""
    from tiltrotor.sim import compiled_loop as compiled

    monkeypatch.setattr(compiled.NativeFlight, "BLOCK", 300)  # chunks of 200 steps cross it
    sc = _scenario(
        disturbance=[{"type": "noise", "position": 0.003, "rate": 0.02, "delay_steps": 1}],
        simulation={"duration": 8.0, "plant_dt": 0.003, "seed": 3},
    )
    _assert_agree(*_both(sc))


def test_loops_agree_when_the_vehicle_is_lost():
    """An offset far outside the envelope's reach: both stop at the same step, same message,
    and keep the data up to it."""
    a, b = _both(_hover(8.0, position=(2.4, 2.4, 0.0), load=(0.6, 0.6)))
    _assert_agree(a, b)
    assert a.meta["status"] == "diverged" and "lost control" in a.meta["status_message"]
    assert a["x"].shape[0] < int(8.0 / 0.012)


def test_loops_agree_with_the_fifth_order_filter_and_the_baselines():
    cfg = load_controller_config()
    table = dataclasses.asdict(cfg)
    table["inner"]["reference_shaper"] = "filter"
    table["outer"]["rate_limit"] = 3.0  # the filter's transients lose a 5 N step at once
    # and a QP cost on the command's change other than the shipped one (one edit of
    # tr_outer_pre serves both loops): in the same flight, so one design and one library
    # serve both (the inner shaper and the outer QP are separate steps of both loops)
    table["outer"]["rate_weight"] = [0.05, 0.05]
    filt = from_table(type(cfg), table)
    assert filt.outer.rate_weight != cfg.outer.rate_weight
    sc = _hover(4.0, position=(0.3, 0.0, 0.0), load=(0.2, 0.0))
    _assert_agree(*_both(sc, filt))
    params = load_parameters()
    for name in ("lqr", "nominal"):
        spec = builtin_controllers()[name]
        conf = configure(cfg, spec.config, f"controllers.{name}")
        from tiltrotor.control.design import get_design

        des = get_design(params, conf)[0]

        def make(spec=spec, conf=conf, des=des):
            return resolve_factory(spec.factory)(params, des, conf)

        a, b = _both(sc, conf, controller=make, design=des)
        _assert_agree(a, b)
        # every planner is rate limited, the gain-only one (no QP, no rate rows) by its clip
        steps = np.abs(np.diff(a["outer_delta_upsilon"], axis=0))
        assert steps.max() <= conf.outer.rate_limit * (1 + 1e-12)
        # the one-step delay: the plan starts from the prediction of the next measurement
        if conf.outer.delay_steps:
            np.testing.assert_array_equal(a["outer_prediction"], a["outer_error"])


@pytest.mark.parametrize("soft", [False, True])
def test_the_c_outer_step_falls_back_like_the_python_one(design, soft):
    """States from which the QP is infeasible: the shifted plan, then feedback only (or the
    soft problem, with the same slack), with the same commands as the Python reference, step
    by step."""
    from tiltrotor.control.design import get_design

    params = load_parameters()
    if not soft:
        design = get_design(params, _hard_config())[0]
    py = CascadeController(params, design)
    nat = NativeCascade(params, design)
    py.reset(design.trim)
    nat.reset()
    ref = np.zeros((4, 5))
    ref[2, 0] = 0.0
    x = design.trim.x.copy()
    fallbacks, slacks = [], []
    for k, offset in enumerate([0.0, 0.1, 3.0, 3.2, 0.2, 0.1]):
        xk = x.copy()
        xk[0] += offset
        xk[11] = -0.5 * offset
        for _ in range(10):  # one outer step and its nine inner steps
            u1, i1 = py.step(0.0, xk, ref)
            u2, i2 = nat.step(0.0, xk, ref)
            np.testing.assert_allclose(u2, u1, rtol=0, atol=TOL * (1 + np.abs(u1).max()))
            if "outer" in i1:
                for key in ("cmd", "upsilon", "delta_upsilon", "x_nom", "error"):
                    np.testing.assert_allclose(i2["outer"][key], i1["outer"][key], atol=1e-9)
                assert i1["outer"]["fallback"] == i2["outer"]["fallback"]
                assert i2["outer"]["slack"] == pytest.approx(i1["outer"]["slack"], abs=1e-9)
                fallbacks.append(i1["outer"]["fallback"])
                slacks.append(i1["outer"]["slack"])
        assert py.counters() == nat.counters(), k
    if soft:
        assert set(fallbacks) == {0} and sum(s > 0 for s in slacks) >= 2
        assert py.counters()["outer_feasibility_lost"] >= 1
    else:
        assert 1 in fallbacks and 2 in fallbacks  # shifted plan, then feedback only


def test_nothing_non_finite_reaches_the_actuators(design):
    from tiltrotor.control.guards import ControllerInputError

    params = load_parameters()
    nat = NativeCascade(params, design)
    x = design.trim.x.copy()
    x[4] = np.nan
    with pytest.raises(ControllerInputError, match="non-finite"):
        nat.step(0.0, x, np.zeros((4, 5)))
    # A finite state whose command overflows to NaN is a fault in C as in Python, not a
    # saturated command (C's fmin/fmax would drop the NaN: the clips keep it).
    x = design.trim.x.copy()
    x[18:20] = 1e200
    py = CascadeController(params, design)
    py.reset(design.trim)
    nat.reset()
    with pytest.raises(ControllerInputError):
        py.step(0.0, x, np.zeros((4, 5)))
    with pytest.raises(ControllerInputError, match="non-finite command"):
        nat.step(0.0, x, np.zeros((4, 5)))


def test_compiled_runs_are_deterministic():
    sc = _scenario(
        disturbance=[{"type": "noise", "position": 0.003, "rate": 0.01}],
        simulation={"duration": 3.0, "plant_dt": 0.003, "seed": 5},
    )
    a = run_closed_loop(sc, loop="compiled")
    b = run_closed_loop(sc, loop="compiled")
    for name in ("x", "u", "outer_x_nom", "ref"):
        np.testing.assert_array_equal(a[name], b[name])


def test_compiled_loop_timeout_and_ctrl_c_keep_the_data(monkeypatch):
    sc = load_scenario().shortened(6.0)
    with pytest.raises(RunTimeout) as exc:
        run_closed_loop(sc, loop="compiled", timeout=0.0)
    res = exc.value.results
    assert res.meta["status"] == "timeout" and 0 < res["x"].shape[0] < 500
    assert np.isfinite(res["x"]).all()

    from tiltrotor.sim import compiled_loop as compiled

    real = compiled.NativeFlight.run
    calls = []

    def interrupted(self, k0, m, reference, Ts):
        calls.append(k0)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, k0, m, reference, Ts)

    monkeypatch.setattr(compiled.NativeFlight, "run", interrupted)
    with pytest.raises(RunInterrupted) as exc:
        run_closed_loop(sc, loop="compiled")
    res = exc.value.results
    assert res.meta["status"] == "interrupted"
    assert res["x"].shape[0] == calls[2] + 1 and np.isfinite(res["x"]).all()


class ConstantDisturbance:
    """A user's disturbance plug-in: no compiled form."""

    def force(self, t, x):
        return np.array([0.5, 0.0, 0.0])


def test_what_has_no_compiled_form_flies_the_python_loop():
    sc = load_scenario().shortened(1.0)
    res = run_closed_loop(sc, disturbance=ConstantDisturbance())
    assert res.meta["loop"] == "python"
    assert run_closed_loop(sc).meta["loop"] == "compiled"
    with pytest.raises(ConfigError, match="loop"):
        run_closed_loop(sc, disturbance=ConstantDisturbance(), loop="compiled")
    with pytest.raises(ConfigError, match="loop"):
        run_closed_loop(sc, loop="fast")


def test_path_references_are_sampled_vectorised(monkeypatch):
    """A path reference has a vectorised ``sample`` (issue 22): the compiled loop asks it for
    each block of steps directly (no table kept), and the run equals the Python loop's."""
    from tiltrotor.scenario.references import ReferenceBase
    from tiltrotor.sim import compiled_loop as compiled

    sc = load_scenario("figure8").shortened(5.0)
    calls = []
    real = compiled._sampled
    monkeypatch.setattr(compiled, "_sampled", lambda *a: calls.append(a[1:3]) or real(*a))
    a, b = _both(sc)
    _assert_agree(a, b)
    assert calls and calls[0][0] == 0  # in blocks, from the first step on
    ref = sc.reference()
    assert type(ref).sample is not ReferenceBase.sample
    np.testing.assert_array_equal(b["ref"][123, [0, 1, 2, 5]], ref(123 * 0.012)[:, 0])


def test_the_compiled_loop_flies_a_design_edited_in_memory(design):
    """A design changed with dataclasses.replace keeps its key; the compiled loop must still
    fly its own gains, not a library built earlier in the process for the original."""
    sc = _hover(2.0, position=(0.3, 0.0, 0.0), load=(0.1, 0.0))
    a = run_closed_loop(sc, loop="compiled")  # builds (and keeps) the shipped library
    K = np.array(design.inner.K) * 0.8
    K.setflags(write=False)
    edited = dataclasses.replace(design, inner=dataclasses.replace(design.inner, K=K))
    py, nat = _both(sc, design=edited)
    _assert_agree(py, nat)
    assert np.abs(nat["u"] - a["u"]).max() > 1e-3  # the edited gains flew
