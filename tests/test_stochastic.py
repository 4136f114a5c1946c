"""The chance-constrained (stochastic) tube MPC by indirect feedback (issue 34).

Configuration, the probabilistic reachable set (PRS) and its certificates, the QP of the
indirect-feedback form against an independent formulation, its recursive feasibility under any
disturbance on the linear model, and the two loops against each other.
"""

import copy
import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from scipy import stats

from tiltrotor._config import ConfigError, from_table
from tiltrotor._stats import clopper_pearson
from tiltrotor.control.baselines import configure
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.outer import OuterController
from tiltrotor.control.prs import (
    error_second_moments,
    quantile_factor,
    row_tightening,
    stationary_second_moment,
)
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop

TOL = 1e-9


def _stochastic_config(level=0.9, **outer):
    base = load_controller_config()
    cfg = configure(base, {"outer.guarantee": "stochastic", "outer.chance_level": level}, "t")
    return dataclasses.replace(cfg, outer=dataclasses.replace(cfg.outer, **outer))


@pytest.fixture(scope="module")
def stochastic_design():
    from tiltrotor.control.design import get_design

    return get_design(load_parameters(), _stochastic_config())[0]


# ---------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("outer.guarantee", "chance", "outer.guarantee: expected one of"),
        ("outer.chance_level", 1.0, "outer.chance_level: must be < 1"),
        ("outer.chance_level", 0.0, "outer.chance_level: must be > 0"),
        ("outer.prs", "scenario", "outer.prs: expected one of"),
    ],
)
def test_bad_stochastic_settings_name_their_field(key, value, message):
    with pytest.raises(ConfigError, match=message) as exc:
        configure(load_controller_config(), {key: value}, "t")
    assert "\n" not in str(exc.value)


def test_the_residual_second_moment_must_be_a_second_moment():
    cfg = load_controller_config()
    M = np.array(cfg.outer.w_second_moment)
    asym = M.copy()
    asym[0, 1] += 1e-3
    with pytest.raises(ConfigError, match="outer.w_second_moment: must be symmetric"):
        configure(cfg, {"outer.w_second_moment": asym.tolist()}, "t")
    with pytest.raises(ConfigError, match="outer.w_second_moment: must be positive semidefinite"):
        configure(cfg, {"outer.w_second_moment": (-M).tolist()}, "t")
    with pytest.raises(ConfigError, match=r"outer.w_second_moment\[0\]: expected 10 entries"):
        configure(cfg, {"outer.w_second_moment": [[0.0] * 9] + M.tolist()[1:]}, "t")


def test_robust_is_the_shipped_guarantee():
    assert load_controller_config().outer.guarantee == "robust"


# ---------------------------------------------------------------- the PRS


def test_quantile_factors():
    assert quantile_factor(0.99, "chebyshev", 10) == pytest.approx(10.0)
    assert quantile_factor(0.9, "gaussian", 10) == pytest.approx(1.6448536269514722)
    assert quantile_factor(0.9, "chi2", 2) == pytest.approx(np.sqrt(-2 * np.log(0.1)))


def test_the_stationary_second_moment_bounds_every_step():
    rng = np.random.default_rng(3)
    A = 0.8 * np.linalg.qr(rng.normal(size=(4, 4)))[0]
    L = rng.normal(size=(4, 4))
    M = L @ L.T
    one, margin = stationary_second_moment([A], M)
    np.testing.assert_allclose(one, sla.solve_discrete_lyapunov(A, M), rtol=1e-9)
    maps = [A + 0.01 * rng.normal(size=(4, 4)) for _ in range(4)]
    sigma, margin = stationary_second_moment(maps, M)
    assert margin >= 0.0
    for a in maps:  # the step of every vertex from sigma stays below it
        assert np.linalg.eigvalsh(sigma - a @ sigma @ a.T - M).min() >= 0.0
        for s in error_second_moments(a, M, 60):
            assert np.linalg.eigvalsh(sigma - s).min() >= -1e-9 * np.abs(sigma).max()


def test_clopper_pearson_is_the_exact_binomial_interval():
    for k, n in ((0, 50), (3, 100), (97, 100), (100, 100)):
        ref = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        np.testing.assert_allclose(clopper_pearson(k, n), (ref.low, ref.high), rtol=1e-9)


def test_the_design_certifies_its_prs(stochastic_design):
    prs = stochastic_design.outer.prs
    cfg = stochastic_design.config.outer
    assert prs.certified and prs.lyapunov_margin >= 0.0
    assert np.all(prs.mc_levels >= 0.9) and np.all(prs.mc_intervals[:, 1] >= 0.9)
    np.testing.assert_allclose(
        prs.tight_E, row_tightening(np.eye(10)[:4], prs.sigma, 1 / np.sqrt(0.1)), rtol=1e-12
    )
    assert stochastic_design.outer.omega.certified
    s = stochastic_design.summary()
    assert s["guarantee"] == "stochastic" and s["prs"]["level"] == cfg.chance_level


def test_the_design_key_holds_the_stochastic_settings():
    from tiltrotor.control.design import design_key

    p = load_parameters()
    keys = {
        design_key(p, c)
        for c in (
            load_controller_config(),
            _stochastic_config(0.9),
            _stochastic_config(0.99),
            _stochastic_config(0.9, prs="gaussian"),
        )
    }
    assert len(keys) == 4


# ---------------------------------------------------------------- the QP of the indirect feedback


def _qp_at(mpc, iota, z, x):
    # the CasADi function itself, as analyses read it (1 ms a call): the QP is what these tests
    # check, and a compile of it (4-6 CPU-s in a fresh cache, a second for the robust variant)
    # is the compiled wrapper's, which test_outer checks against this evaluation
    o = mpc.evaluate(iota, z, compiled=False)
    o["f"] = o["f"] + o["Fd"] @ (x - z)
    return o


def _measured_cost(mpc, A, B, K, z0, x0, g):
    """The cost of the plan g from the measured x0 with the nominal z0, written out: x_bar_{i+1}
    = A x_bar_i + B (K (x_bar_i - z_i) + v_i), z_{i+1} = A z_i + B v_i, v_i = g_i (i < Nc), else
    K z_i (the terminal controller)."""
    g = g.reshape(mpc.Nc, mpc.m)
    z, xb, J = z0.copy(), x0.copy(), 0.0
    for i in range(mpc.Np):
        v = g[i] if i < mpc.Nc else K @ z
        if i < mpc.Nc:
            J += v @ mpc.R @ v
        xb = A @ xb + B @ (K @ (xb - z) + v)
        z = A @ z + B @ v
        J += xb @ (mpc.P if i == mpc.Np - 1 else mpc.Q) @ xb
    return J


def test_the_qp_is_the_indirect_feedback_problem(stochastic_design):
    """H and C are the robust QP's, the bounds depend on the nominal state only, and the cost is
    that of the prediction from the measured error (checked against the written-out cost)."""
    d = stochastic_design
    outer = OuterController(load_parameters(), d.outer)
    mpc = outer.mpc
    assert mpc.stochastic
    iota, _ = d.outer.lpv.weights(np.array([0.3, -0.2]))
    rng = np.random.default_rng(5)
    z = 0.05 * rng.normal(size=10)
    x = z + 0.05 * rng.normal(size=10)
    o = _qp_at(mpc, iota, z, x)
    robust = OuterController(load_parameters(), dataclasses.replace(d.outer, prs=None)).mpc
    r = robust.evaluate(iota, z, compiled=False)
    np.testing.assert_array_equal(o["H"], r["H"])
    np.testing.assert_array_equal(o["C"], r["C"])
    o2 = _qp_at(mpc, iota, z, x + 0.3 * rng.normal(size=10))
    np.testing.assert_array_equal(o["lower"], o2["lower"])
    np.testing.assert_array_equal(o["upper"], o2["upper"])
    A, B, K = o["A"], o["B"], o["K"]
    nv = mpc.m * mpc.Nc
    for j in range(nv):
        e = np.eye(nv)[j]
        grad = (_measured_cost(mpc, A, B, K, z, x, e) - _measured_cost(mpc, A, B, K, z, x, -e)) / 2
        assert grad == pytest.approx(o["f"][j], rel=1e-8, abs=1e-10)
    prob = mpc.problem_from(o)
    prs = d.outer.prs
    np.testing.assert_allclose(
        prob.tightened_E,
        np.tile(np.array(d.config.outer.E) - prs.tight_E, (mpc.Np + 1, 1)),
        rtol=1e-12,
    )
    tV = np.asarray(d.config.outer.V) - row_tightening(K, prs.sigma, prs.factor)
    np.testing.assert_allclose(prob.tightened_V, np.tile(tV, (mpc.Np, 1)), rtol=1e-10)
    np.testing.assert_array_equal(prob.terminal_rhs, d.outer.omega.polytope.b)


def test_recursively_feasible_under_any_disturbance(stochastic_design):
    """On the linear model at a fixed zeta, with disturbances 20 times the identified ones and
    an initial offset, the hard QP is feasible at every step (the nominal state does not see
    them), while the measured error leaves the tightened set."""
    d = stochastic_design
    mpc = OuterController(load_parameters(), d.outer).mpc
    iota, _ = d.outer.lpv.weights(np.zeros(2))
    M = np.array(d.config.outer.w_second_moment)
    L = np.linalg.cholesky(M + 1e-12 * np.eye(10))
    rng = np.random.default_rng(11)
    x = np.zeros(10)
    x[0], x[2] = 0.6, 0.2
    z = x.copy()
    outside = 0
    for _ in range(80):
        o = _qp_at(mpc, iota, z, x)
        sol = mpc._solve_problem(mpc.problem_from(o), o["PhiX"].reshape(-1, 10), z, False)
        assert sol is not None and sol.status == 1
        u = o["K"] @ (x - z) + sol.g[0]
        x = o["A"] @ x + o["B"] @ u + 20 * L @ rng.normal(size=10)
        z = sol.x_nom[1]
        outside += bool(np.any(np.abs(x[:4]) > np.array(d.config.outer.E) - d.outer.prs.tight_E))
    assert outside > 0


def test_the_fallback_from_z_stays_feasible_whatever_the_error_and_heading(stochastic_design):
    """The recovery initialisation on the real step at hover (zeta = 0): each step the
    measured state jumps (offsets far outside the tightened E) and the yaw turns at random.
    The QP from the measured error is then often infeasible; the indirect-feedback QP from the
    nominal state the last plan predicted (not rotated to the new heading) is feasible at every
    step after the first feasible one: no soft problem, no fallback, no rate row dropped when
    the rate rows are absent."""
    d = stochastic_design
    cfg = dataclasses.replace(d.outer.config, rate_limit=0.0)
    outer = OuterController(load_parameters(), dataclasses.replace(d.outer, config=cfg))
    rng = np.random.default_rng(3)
    ref = np.zeros((2, 3))
    recoveries = measured = 0
    for k in range(60):
        x = np.zeros(20)
        x[:10] = d.trim.q
        x[0:2] = rng.uniform(-1.5, 1.5, 2)  # planar offsets [m]
        x[5] = rng.uniform(-np.pi, np.pi)  # yaw [rad]
        x[8:10] += rng.uniform(-0.4, 0.4, 2)  # load angles [rad]
        x[10:12] = rng.uniform(-1.0, 1.0, 2)  # planar velocity [m/s]
        out = outer.step(x, ref, d.trim.u)
        if k > 0 and (recoveries + measured) > 0:
            assert out.solution.slack == 0.0 and out.solution.fallback == "", k
        if out.solution.slack == 0.0 and not out.solution.fallback:
            recoveries += int(out.recovery)
            measured += int(not out.recovery)
    assert recoveries > 5 and measured > 0
    assert outer.stats.recoveries >= recoveries


# ---------------------------------------------------------------- both loops


def _hover(duration, position=(0.0, 0.0, 0.0), load=(0.0, 0.0), disturbance=()):
    data = copy.deepcopy(load_scenario().to_dict())
    data |= {
        "trajectory": {"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.3},
        "disturbance": list(disturbance),
        "initial": {"position": list(position), "load_angles": list(load)},
        "simulation": {"duration": duration, "plant_dt": 0.003, "seed": 7},
    }
    return from_table(Scenario, data)


def _both(scenario, config):
    out = []
    for loop in ("python", "compiled"):
        try:
            res = run_closed_loop(scenario, config, loop=loop)
        except IncompleteRun as exc:
            res = exc.results
        out.append(res)
    assert [r.meta["loop"] for r in out] == ["python", "compiled"]
    return out


def _assert_agree(a, b):
    assert a.meta["status"] == b.meta["status"]
    for name in a.arrays:
        if name.startswith("t_") and name != "t_outer_log":
            continue  # wall-clock timings
        x, y = a[name], b[name]
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            finite = np.isfinite(x)
            np.testing.assert_array_equal(finite, np.isfinite(y), err_msg=name)
            scale = max(1.0, float(np.abs(x[finite]).max(initial=0.0)))
            assert np.abs(x[finite] - y[finite]).max(initial=0.0) <= TOL * scale, name
    assert a.meta["counters"] == b.meta["counters"]


def test_loops_agree_in_the_stochastic_mode():
    """The paper's square and a recovery with a gust (rate rows active, yaw turning) in both
    loops, to 1e-9. The level is the module's design's (0.9, no second design): the loops read
    the level only through the design's PRS (its tightening and sigma), arrays at any level; the
    gust (6 N) is the one that at 0.9 still drops the rate rows (4 N did at 0.99)."""
    cfg = _stochastic_config(0.9)
    a, b = _both(load_scenario().shortened(8.0), cfg)
    _assert_agree(a, b)
    assert a.meta["status"] == "completed"
    gust = [{"type": "step", "channel": "x", "start": 1.0, "amplitude": 6.0}]
    a, b = _both(_hover(5.0, position=(0.5, -0.3, 0.0), load=(0.1, 0.0), disturbance=gust), cfg)
    _assert_agree(a, b)
    assert np.count_nonzero(a["outer_active"]) >= 1  # constraints acted
    assert a.meta["counters"]["outer_rate_dropped"] >= 1  # the rate rows too


def test_loops_and_the_export_agree_on_the_recovery_initialisation(tmp_path, test_cache_dir):
    """A recovery whose QP from the measured error is infeasible at some steps (a strong gust
    on a start far out): both loops take the fallback from z at the same steps, to 1e-9, and
    the log and the metrics count it. ``export-c``'s library, fed that flight's states and
    references, gives the Python controller's commands to 1e-9 (its ``make check``)."""
    from export_support import run_check_reusing

    from tiltrotor.control.design import get_design
    from tiltrotor.native.export import export_c

    cfg = _stochastic_config(0.9)
    gust = [{"type": "step", "channel": "y", "start": 0.5, "ramp": 0.2, "amplitude": 6.0}]
    sc = _hover(4.0, position=(0.9, -0.6, 0.0), load=(0.3, -0.2), disturbance=gust)
    a, b = _both(sc, cfg)
    _assert_agree(a, b)
    steps = int(a["outer_recovery"].sum())
    assert steps >= 1
    assert a.metrics["qp_recoveries"] == steps
    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("the export's check needs a C compiler (cc) and make")
    params = load_parameters()
    ref = sc.reference()
    t = a["t"][:-1]
    refs = np.array([ref(float(tk)) for tk in t])
    export_c(tmp_path, params, get_design(params, cfg)[0], cfg, a["x"][:-1], refs)
    # the library's objects of the session's other paper-vehicle exports (export_support)
    report, log = run_check_reusing(tmp_path, Path(test_cache_dir) / "export-objects")
    assert "warning:" not in log and "error:" not in log, log
    assert report["faults"] == 0 and report["steps"] == t.size and report["active_steps"] >= 1
    assert report["max_abs_difference"] <= TOL


# ---------------------------------------------------------------- metrics and tables


def test_chance_metrics_count_each_constraint_and_its_interval():
    from tiltrotor.sim.criteria import CHANCE_CONSTRAINTS, chance_metrics

    n = 200
    meas = np.zeros((n, 10))
    meas[:7, 1] = 0.25  # 7 steps outside E_y = 0.2
    meas[:3, 2] = -0.6  # 3 outside E_gamma_1
    demand = np.zeros((n, 2))
    demand[10:12, 0] = 7.5
    tE = np.tile(np.array([1.0, 0.2, 0.5, 0.5]), (n, 6, 1))
    tE[:, 1] *= 0.8
    tV = np.tile(np.array([7.0, 7.0]), (n, 5, 1))
    dups = np.zeros((n, 2))
    dups[::2] = (3.0, 4.0)  # |Delta Upsilon| = 5 N on half the steps
    arrays = {
        "outer_error_measured": meas,
        "outer_demand": demand,
        "outer_tight_E": tE,
        "outer_tight_V": tV,
        "outer_delta_upsilon": dups,
    }
    meta = {"E": [1.0, 0.2, 0.5, 0.5], "V": [7.0, 7.0], "controller_config": {"outer": {}}}
    m = chance_metrics(arrays, meta)
    counts = [m[f"step_violations_{c}"] for c in CHANCE_CONSTRAINTS]
    assert counts == [0, 7, 3, 0, 2, 0] and m["chance_steps"] == n
    assert m["step_violation_frequency_max"] == 7 / n
    ref = stats.binomtest(7, n).proportion_ci(0.95, method="exact")
    assert m["step_violation_ci_low"] == pytest.approx(ref.low, rel=1e-9)
    assert m["step_violation_ci_high"] == pytest.approx(ref.high, rel=1e-9)
    assert m["tightened_E_fraction"] == pytest.approx(0.8) and m["tightened_V_fraction"] == 1.0
    assert m["rms_delta_upsilon"] == pytest.approx(math.sqrt(25.0 / 2))  # the input effort
    del arrays["outer_demand"], arrays["outer_delta_upsilon"]  # a plug-in: V not judged
    m = chance_metrics(arrays, meta)
    assert np.isnan(m["step_violations_V_1"]) and m["step_violation_frequency_max"] == 7 / n
    assert np.isnan(m["rms_delta_upsilon"])


def test_the_campaign_tables_pool_the_steps_of_every_flight():
    import pandas as pd

    from tiltrotor.campaign import chance_table, compare_table
    from tiltrotor.sim.criteria import CHANCE_CONSTRAINTS

    rows = []
    for name, k in (("stochastic90", (3, 5, 0)), ("lqr", (40, 0, 2))):
        for run, kk in enumerate(k):
            row = {c: float(run == 0) for c in ("E_violations", "V_violations")}
            row |= {f"step_violations_{c}": 0.0 for c in CHANCE_CONSTRAINTS}
            row["step_violations_E_y"] = float(kk)
            row |= {"controller": name, "chance_steps": 100.0, "status": "completed"}
            row |= {"success": True, "qp_fallbacks": 0.0, "qp_soft_steps": float(run)}
            row |= dict.fromkeys(
                ("rms_xy", "max_load_swing", "saturation_seconds", "outer_step_us_median"), 1.0
            )
            row |= {"tightened_E_fraction": 0.9, "tightened_V_fraction": 0.8}
            row["rms_delta_upsilon"] = 1.0 + run  # 1, 2, 3 N: the median flight's is 2
            rows.append(row)
    df = pd.DataFrame(rows)
    ch = chance_table(df)
    y = ch[(ch.controller == "stochastic90") & (ch.constraint == "E_y")].iloc[0]
    assert (y.steps, y.violations, y.frequency) == (300, 8, 8 / 300)
    assert (y.ci_low, y.ci_high) == pytest.approx(clopper_pearson(8, 300))
    assert y.run_fraction == pytest.approx(2 / 3)
    t = compare_table(df).set_index("controller")
    assert t.loc["lqr", "step_violation_frequency_max"] == pytest.approx(42 / 300)
    assert t.loc["stochastic90", "infeasible_qps_per_run"] == pytest.approx(1.0)
    assert t.loc["stochastic90", "tightened_V_fraction"] == pytest.approx(0.8)
    assert t.loc["lqr", "rms_delta_upsilon_median"] == pytest.approx(2.0)


def test_identify_w_fits_the_second_moment_and_writes_it(tmp_path):
    from tiltrotor.analysis.identify import identify_w, write_controller
    from tiltrotor.control.config import default_controller_path

    rng = np.random.default_rng(2)
    w = rng.standard_t(5, size=(4000, 10)) * 0.01 + 0.002
    ident = identify_w([("a", w[:1500]), ("b", w[1500:])], 0.99)
    np.testing.assert_allclose(ident.second_moment, w.T @ w / len(w), rtol=1e-12)
    assert np.all(ident.excess_kurtosis > 1.0)  # t(5): 6
    path = write_controller(default_controller_path(), ident, tmp_path / "c.toml")
    cfg = load_controller_config(path)
    np.testing.assert_allclose(cfg.outer.w_second_moment, ident.second_moment, rtol=1e-5)
