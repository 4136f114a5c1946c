"""Campaigns: the plan's seeding, path checks, the Dask engine, the store (resume after SIGKILL),
failure rows, the tables and the baselines."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from tiltrotor._config import ConfigError
from tiltrotor.campaign import (
    TIMING_COLUMNS,
    Plan,
    compare_table,
    load_campaign,
    read_store,
    run_campaign,
    summary_table,
)

SMALL = """
[campaign]
scenario = "paper"
runs = {runs}
seed = 7
duration = {duration}
controllers = {controllers}
[campaign.success]
rms_xy = 0.15
[[scenario.disturbance]]
type = "wind"
mean_speed = 2.0
intensity = "light"
[[sample]]
path = "plant.mass.load"
low = 0.5
high = 1.5
[[sample]]
path = "scenario.disturbance.0.direction"
low = 0.0
high = 360.0
[[sample]]
path = "plant.geometry.rope_length"
type = "lognormal"
median = 1.0
sigma = 0.2
"""


def _campaign(tmp_path, runs=6, duration=2.4, controllers=("tube",), extra="", name="c.toml"):
    text = SMALL.format(runs=runs, duration=duration, controllers=json.dumps(list(controllers)))
    path = tmp_path / name
    path.write_text(text + extra)
    return path


@pytest.fixture(scope="module")
def shared():
    """One running 2-worker cluster for the tests that need no cluster of their own (as a user's
    long-lived cluster: the workers keep their built controllers between campaigns)."""
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        yield {"scheduler": cluster.scheduler_address}


def _plan(path, **kw):
    campaign, base = load_campaign(path)
    return Plan(campaign, base, **kw)


def _flight_columns(df):
    """Everything but the machine's timing, sorted by run and controller."""
    out = df.drop(columns=list(TIMING_COLUMNS)).sort_values(["run", "controller"])
    return out.reset_index(drop=True)


# ---------------------------------------------------------------------------------------------
# The plan
# ---------------------------------------------------------------------------------------------


def test_run_sequence_is_the_spawned_child(tmp_path):
    plan = _plan(_campaign(tmp_path))
    children = np.random.SeedSequence(7).spawn(6)
    for i, child in enumerate(children):
        np.testing.assert_array_equal(plan.sequence(i).generate_state(4), child.generate_state(4))


def test_values_depend_on_the_index_only(tmp_path):
    few = _plan(_campaign(tmp_path), runs=3)
    many = _plan(_campaign(tmp_path), runs=50)
    for i in range(3):
        assert few.values(i) == many.values(i)
        assert few.run_seed(i) == many.run_seed(i)
    draws = np.array([list(many.values(i).values()) for i in range(50)])
    assert np.all((draws[:, 0] >= 0.5) & (draws[:, 0] <= 1.5))
    assert np.all((draws[:, 1] >= 0) & (draws[:, 1] <= 360))
    assert np.all(draws[:, 2] > 0)  # log-normal factors
    assert len({many.run_seed(i) for i in range(50)}) == 50  # each run its own turbulence
    # the scenario each run flies carries the sampled values
    table = many.scenario_table(4, many.values(4))
    assert (
        table["disturbance"][0]["direction"] == many.values(4)["scenario.disturbance.0.direction"]
    )
    assert table["plant"]["mass.load"] == many.values(4)["plant.mass.load"]
    assert table["simulation"]["seed"] == many.run_seed(4)


def test_grid_enumerates_every_point(tmp_path):
    extra = """
[[grid]]
path = "scenario.initial.position.0"
values = [-0.3, 0.0, 0.3]
[[grid]]
path = "controller.outer.rate_limit"
linspace = [2.0, 3.0, 2]
"""
    plan = _plan(_campaign(tmp_path, runs=2, extra=extra))
    assert plan.n_grid == 6 and plan.n_runs == 12
    seen = {
        (
            plan.values(i)["scenario.initial.position.0"],
            plan.values(i)["controller.outer.rate_limit"],
        )
        for i in range(plan.n_runs)
    }
    assert len(seen) == 6
    # run i flies grid point i mod 6 whatever runs is, so the index keeps its meaning on resume
    assert [plan.grid_point(i) for i in (0, 5, 6, 11)] == [0, 5, 0, 5]
    more = _plan(_campaign(tmp_path, runs=5, extra=extra))
    assert all(more.values(i) == plan.values(i) for i in range(plan.n_runs))
    cfg = plan.config_table("tube", plan.values(11))
    assert cfg.outer.rate_limit == plan.values(11)["controller.outer.rate_limit"]


@pytest.mark.parametrize(
    "extra, field",
    [
        ('[[sample]]\npath = "plant.mass.lod"\nlow = 1\nhigh = 2\n', "mass.lod"),
        ('[[sample]]\npath = "scenario.initial.nope"\nlow = 1\nhigh = 2\n', "initial.nope"),
        ('[[sample]]\npath = "controller.outer.R.0"\nlow = 1\nhigh = 2\n', "controller"),
        ('[[sample]]\npath = "wind.speed"\nlow = 1\nhigh = 2\n', "sample[3].path"),
        ('[[sample]]\npath = "plant.mass.main_body"\nlow = 2\nhigh = 1\n', "high"),
        ('[[grid]]\npath = "plant.mass.main_body"\n', "exactly one"),
    ],
)
def test_bad_paths_name_the_field(tmp_path, extra, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        _plan(_campaign(tmp_path, extra=extra))


def test_unknown_or_repeated_controller(tmp_path):
    with pytest.raises(ConfigError, match="unknown controller 'mpc9'"):
        _plan(_campaign(tmp_path), controllers=["mpc9"])
    with pytest.raises(ConfigError, match="campaign.controllers: tube listed twice"):
        _plan(_campaign(tmp_path), controllers=["tube", "lqr", "tube"])


# ---------------------------------------------------------------------------------------------
# The engine
# ---------------------------------------------------------------------------------------------


def test_worker_count_and_order_do_not_change_the_flights(tmp_path, design, shared):
    import shutil

    path = _campaign(tmp_path, runs=5)
    one = run_campaign(_plan(path), tmp_path / "one", workers=1, progress=False, log=lambda m: None)
    # two workers, and the runs submitted in another order: a store that already holds runs
    # 3 and 4 (from a resumed partial campaign) makes the rest run first. Its runs 3 and 4 are
    # the one-worker campaign's own: flying them again would only repeat a one-worker campaign,
    # and that a campaign flown again gives the same rows is checked by
    # test_invalid_draws_are_rows_and_resume_adds_runs and
    # test_sigkill_then_resume_gives_every_row_once
    shutil.copytree(tmp_path / "one", tmp_path / "two")
    store = read_store(tmp_path / "two")
    for part in (tmp_path / "two").glob("part-*.parquet"):
        part.unlink()
    pd.DataFrame(store[store["run"] >= 3]).to_parquet(
        tmp_path / "two" / "part-0.parquet", index=False
    )
    # two workers: the module's running 2-worker cluster (a campaign's own LocalCluster of two,
    # `--workers 2`, is test_quiet_interrupt's Ctrl-C test; one more here costs the start of
    # two worker processes, about 10 CPU-seconds)
    two = run_campaign(
        _plan(path), tmp_path / "two", **shared, resume=True, progress=False, log=lambda m: None
    )
    assert len(one) == len(two) == 5
    assert set(one["status"]) == {"completed"}
    pd.testing.assert_frame_equal(_flight_columns(one), _flight_columns(two))
    # rows of every run are different flights (the samples differ)
    assert one["rms_xy"].nunique() == 5


def test_task_sizes_cover_every_row_and_shrink_at_both_ends():
    """The first window of tasks are single flights (the first rows stored at once), each
    later window's one flight more, up to FLIGHTS_PER_TASK; a task takes at most its share of
    the rows left over the window (the workers finish together), at least one; every row in
    exactly one task, for any window."""
    from tiltrotor.campaign import FLIGHTS_PER_TASK
    from tiltrotor.campaign.runner import task_size

    for window in (1, 4, 8, 32):
        for n in (1, 7, 33, 200, 1001):
            sizes, left = [], n
            while left:
                size = task_size(left, window, len(sizes))
                assert 1 <= size <= min(FLIGHTS_PER_TASK, 1 + len(sizes) // window)
                assert size == 1 or size * window <= left
                sizes.append(size)
                left -= size
            assert sum(sizes) == n and sizes[: min(window, n)] == [1] * min(window, n)
            if n >= 4 * FLIGHTS_PER_TASK**2 * window:
                assert max(sizes) == FLIGHTS_PER_TASK
            if n >= window > 1:
                assert sizes[-1] == 1


def test_flights_batched_per_task_are_the_flights_flown_one_per_task(
    tmp_path, design, shared, monkeypatch
):
    """A campaign large enough for tasks of several flights (40 rows on the 2-worker window of
    8 tasks: tasks of 1, then 2, then down to 1) stores the rows the same campaign stores with
    one flight per task."""
    import tiltrotor.campaign.runner as runner

    path = _campaign(tmp_path, runs=40, duration=1.2)
    sizes = []
    real = runner.task_size
    # recorded for the tasks submitted (the last call finds no row left)
    monkeypatch.setattr(
        runner,
        "task_size",
        lambda n, w, k: (sizes.append(real(n, w, k)) if n else None) or real(n, w, k),
    )
    batched = run_campaign(
        _plan(path), tmp_path / "b", **shared, progress=False, log=lambda m: None
    )
    assert max(sizes) >= 2 and sum(sizes) == 40
    monkeypatch.setattr(runner, "task_size", lambda n, w, k: 1)
    single = run_campaign(_plan(path), tmp_path / "s", **shared, progress=False, log=lambda m: None)
    assert len(batched) == len(single) == 40 and set(batched["status"]) == {"completed"}
    pd.testing.assert_frame_equal(_flight_columns(batched), _flight_columns(single))


def test_sigkill_then_resume_gives_every_row_once(tmp_path, design, shared):
    # enough flights to kill it halfway: the first row is stored as soon as it is flown (the
    # next part FLUSH_SECONDS later), the other 15 take a second or more on the two workers
    # (~0.1-0.3 s of wall time per 30 s flight on a warm worker)
    runs = 16
    path = _campaign(tmp_path, runs=runs, duration=30.0)
    store = tmp_path / "killed"
    cmd = [sys.executable, "-m", "tiltrotor.cli", "campaign", str(path), "--store", str(store)]
    # both commands on the module's running cluster (`--scheduler`): the command alone writes
    # the store, the workers of its cluster (its own LocalCluster, or a running one) fly its
    # rows and never touch it; a cluster of its own would start a worker process and build
    # its controllers for a few flights
    proc = subprocess.Popen(
        [*cmd, "--scheduler", shared["scheduler"], "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 240
    while not list(store.glob("part-*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = len(read_store(store))
    assert 1 <= before < runs, before  # killed halfway
    done = subprocess.run(
        [*cmd, "--scheduler", shared["scheduler"], "--quiet", "--resume"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    resumed = pd.read_parquet(store)
    assert len(resumed) == runs and not resumed["run"].duplicated().any()
    # the reference on the module's running cluster (the worker count changes no flight:
    # test_worker_count_and_order_do_not_change_the_flights), not on a cluster of its own
    reference = run_campaign(
        _plan(path), tmp_path / "ref", **shared, progress=False, log=lambda m: None
    )
    pd.testing.assert_frame_equal(_flight_columns(resumed), _flight_columns(reference))


def test_failures_are_rows_not_crashes(tmp_path, design, shared):
    # a vehicle that cannot hover is invalid; a tiny wall-clock budget times out
    extra = """
[[grid]]
path = "plant.actuators.thrust_max"
values = [1.0, 0.2]
"""
    path = _campaign(tmp_path, runs=1, duration=1.2, extra=extra)
    df = run_campaign(_plan(path), tmp_path / "s", **shared, progress=False, log=lambda m: None)
    status = dict(zip(df["grid_point"], df["status"], strict=True))
    assert status[0] == "completed" and status[1] == "invalid"
    bad = df[df["grid_point"] == 1].iloc[0]
    assert "thrust_max" in bad["message"] and not bad["success"]
    assert math.isnan(bad["rms_xy"])
    text = (
        (tmp_path / "c.toml")
        .read_text()
        # longer than one chunk of the compiled loop, which checks the budget between chunks
        .replace("duration = 1.2", "duration = 6.0\ntimeout = 1e-4")
    )
    (tmp_path / "t.toml").write_text(text)
    df = run_campaign(
        _plan(tmp_path / "t.toml"), tmp_path / "t", **shared, progress=False, log=lambda m: None
    )
    first = df[df["grid_point"] == 0].iloc[0]
    assert first["status"] == "timeout" and "timeout" in first["message"]
    assert np.isfinite(first["rms_xy"])  # the flight until the stop is measured


def test_store_refuses_another_campaign(tmp_path, design, shared):
    path = _campaign(tmp_path, runs=1, duration=0.6)
    run_campaign(_plan(path), tmp_path / "s", **shared, progress=False, log=lambda m: None)
    with pytest.raises(ConfigError, match="already holds a campaign"):
        run_campaign(_plan(path), tmp_path / "s", workers=1, progress=False, log=lambda m: None)
    other = _campaign(tmp_path, runs=1, duration=1.2, name="d.toml")
    with pytest.raises(ConfigError, match="holds another campaign"):
        run_campaign(
            _plan(other), tmp_path / "s", workers=1, resume=True, progress=False, log=lambda m: None
        )
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("x")
    with pytest.raises(ConfigError, match="not a campaign store"):
        run_campaign(_plan(path), tmp_path / "junk", workers=1, progress=False, log=lambda m: None)


def test_cli_compare_and_report(tmp_path, design, shared):
    path = _campaign(
        tmp_path,
        runs=2,
        duration=1.2,
        extra="""
[[grid]]
path = "scenario.initial.position.0"
values = [0.0, 0.2]
[[grid]]
path = "scenario.initial.load_angles.1"
values = [0.0, 0.1]
""",
    )
    store = tmp_path / "cmp"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tiltrotor.cli",
            "compare",
            str(path),
            "--controllers",
            "tube,lqr,nominal",
            "--store",
            str(store),
            # the module's running cluster: the command's own would start two more worker
            # processes (about 10 CPU-seconds) for what a worker count does not change
            "--scheduler",
            shared["scheduler"],
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    assert "| lqr |" in run.stdout and "| nominal |" in run.stdout
    df = pd.read_parquet(store)
    assert len(df) == 8 * 3
    table = pd.read_csv(store / "_report" / "compare.csv")
    assert list(table["controller"]) == ["tube", "lqr", "nominal"]
    chance = pd.read_csv(store / "_report" / "chance.csv")  # every chance constraint pooled
    assert len(chance) == 3 * 6 and (chance["steps"] > 0).all()
    rep = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "campaign-report", str(store), "--html"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stderr
    html = (store / "_report" / "report.html").read_text()
    assert 'id="grid"' in html and 'id="scatter"' in html and "Plotly.newPlot" in html
    for f in ("summary.csv", "summary.md", "histograms.png", "scatter.png", "grid.png"):
        assert (store / "_report" / f).stat().st_size > 0
    assert len(pd.read_parquet(store)) == 24  # the report leaves the store readable


def test_cli_bad_campaign_exits_2(tmp_path):
    path = _campaign(tmp_path, extra='[[sample]]\npath = "plant.mass.lod"\nlow = 1\nhigh = 2\n')
    run = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "campaign", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "mass.lod" in run.stderr


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------


def _synthetic():
    rng = np.random.default_rng(3)
    rows = [  # an invalid sample per controller: not flown, NaN metrics
        {"run": 99, "controller": c, "status": "invalid", "success": False}
        | dict.fromkeys(
            (
                "rms_xy",
                "max_gamma_dev",
                "max_tilt",
                "saturation_seconds",
                "E_violations",
                "V_violations",
                "max_load_swing",
                "outer_step_us_median",
            ),
            math.nan,
        )
        for c in ("tube", "lqr")
    ]
    for c in ("tube", "lqr"):
        for i in range(40):
            ok = i % 10 != 0
            rows.append(
                {
                    "run": i,
                    "controller": c,
                    "status": "completed" if ok else "diverged",
                    "success": ok and i % 5 != 1,
                    "rms_xy": rng.uniform(0, 0.1),
                    "max_gamma_dev": rng.uniform(0, 0.3),
                    "max_tilt": rng.uniform(0, 0.4),
                    "saturation_seconds": rng.uniform(0, 1),
                    "E_violations": float(i % 4 == 0),
                    "V_violations": 0.0,
                    "max_load_swing": rng.uniform(0, 0.3),
                    "outer_step_us_median": rng.uniform(50, 100),
                    "qp_fallbacks": float(c == "tube" and i % 8 == 3),
                    "qp_soft_steps": float(c == "tube" and i % 8 == 5) * 3.0,
                }
            )
    return pd.DataFrame(rows)


def test_tables_against_direct_computation():
    df = _synthetic()
    s = summary_table(df).set_index("controller")
    c = compare_table(df).set_index("controller")
    for name, g in df.groupby("controller"):
        done = g[g["status"] == "completed"]
        assert s.loc[name, "success_fraction"] == pytest.approx(g["success"].mean())
        assert s.loc[name, "completed_fraction"] == pytest.approx(36 / 41)
        assert s.loc[name, "rms_xy_p50"] == pytest.approx(np.median(done["rms_xy"]))
        assert s.loc[name, "max_tilt_p95"] == pytest.approx(np.percentile(done["max_tilt"], 95))
        assert c.loc[name, "diverged_runs"] == 4
        assert c.loc[name, "runs"] == 41 and c.loc[name, "flown_runs"] == 40
        # both violation figures are over the 40 flown runs, not the invalid one
        assert c.loc[name, "E_violation_run_fraction"] == pytest.approx(0.25)
        assert c.loc[name, "E_violations_per_run"] == pytest.approx(0.25)
        # a fallback (i = 3, 11, ...) or soft steps (i = 5, 13, ...): 10 of the 40 tube runs
        assert c.loc[name, "infeasible_qp_run_fraction"] == pytest.approx(
            0.25 if name == "tube" else 0
        )
        assert c.loc[name, "max_load_swing_p95"] == pytest.approx(
            np.percentile(done["max_load_swing"], 95)
        )


# ---------------------------------------------------------------------------------------------
# Baselines and artifacts
# ---------------------------------------------------------------------------------------------


def test_gain_only_uses_the_mpc_gain(design):
    from tiltrotor.control.baselines import GainOnlyOuterController, NominalOuterController
    from tiltrotor.control.outer import OuterController
    from tiltrotor.model.params import load_parameters

    params = load_parameters()
    tube = OuterController(params, design.outer)
    gain = GainOnlyOuterController(params, design.outer)
    nominal = NominalOuterController(params, design.outer)
    rng = np.random.default_rng(0)
    for _ in range(5):
        # one outer step of each at the same measured state and reference acceleration
        x = design.trim.x.copy()
        x[0:2] += rng.normal(scale=0.1, size=2)
        x[10:12] += rng.normal(scale=0.1, size=2)
        ref = np.zeros((2, 3))
        ref[:, 2] = rng.uniform(-1, 1, 2) * design.config.outer.accel_max
        out_ref = tube.step(x, ref, design.trim.u)
        out = gain.step(x, ref, design.trim.u)
        K_ref, K = out_ref.K, out.K
        np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-9 * np.abs(K_ref).max())
        assert not out.solution.g.any()
        iota, _ = design.outer.lpv.weights(ref[:, 2])  # yaw 0: heading = inertial
        nsol, _, _, _ = nominal.mpc.solve_at(iota, np.zeros(10))
        # no tightening: the nominal MPC's bounds are E and V themselves
        np.testing.assert_array_equal(nsol.problem.tightened_E[1], design.config.outer.E)
        assert nominal.mpc.F.shape[0] == 0


def test_artifacts_reach_a_fresh_cache(tmp_path, monkeypatch, design):
    import casadi as ca

    from tiltrotor.build import compiler as compiled

    # a library of this test's own: alone in its process (an xdist worker's first test, the
    # design fixture from a warm cache) it would otherwise find nothing loaded
    x = ca.SX.sym("x")
    probe = compiled.compile_native(ca.Function("artifact_probe", [x], [2 * x]))
    assert np.asarray(probe(3.0)).ravel().tolist() == [6.0]
    bundle = compiled.loaded_artifacts()
    assert bundle["files"], "this process compiled nothing"
    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path / "worker-cache"))
    assert compiled.install_artifacts(bundle) == len(bundle["files"])
    assert compiled.install_artifacts(bundle) == 0  # already there, verified
    for name, data in bundle["files"].items():
        assert (tmp_path / "worker-cache" / name).read_bytes() == data
    assert compiled.install_artifacts({**bundle, "platform": "other"}) == 0
    with pytest.raises(ValueError, match="not a library"):
        compiled.install_artifacts({**bundle, "files": {"../evil.so": b""}})


def test_compaction_survives_a_kill_halfway(tmp_path, design, shared):
    import pyarrow.parquet as pq

    from tiltrotor.campaign import Store

    path = _campaign(tmp_path, runs=3, duration=0.6)
    store = tmp_path / "s"
    df = run_campaign(_plan(path), store, **shared, progress=False, log=lambda m: None)
    assert len(list(store.glob("part-*.parquet"))) == 1  # compacted at the end
    # a kill between writing a compacted file and deleting its sources: both are on disk
    (part,) = store.glob("part-*.parquet")
    st = Store(store, df.attrs["campaign"]["columns"])
    st._write(pq.read_table(part), [part.name])
    assert len(pd.read_parquet(store)) == 2 * 3  # duplicated on disk until repaired
    assert len(read_store(store)) == 3  # but never in what the tools read
    st.repair()
    again = pd.read_parquet(store)
    assert len(again) == 3 and not again.duplicated(["run", "controller"]).any()
    assert not part.exists()


def test_user_controllers_on_an_existing_scheduler(tmp_path, design, shared):
    extra = """
[controllers.pd]
factory = "plugin_controllers:make_pd"
doc = "a user's PD outer loop"
[controllers.broken]
factory = "plugin_controllers:make_broken"
"""
    path = _campaign(tmp_path, runs=2, duration=1.2, controllers=("tube", "pd"), extra=extra)
    # the module's running cluster: a scheduler the campaign did not start
    df = run_campaign(_plan(path), tmp_path / "s", **shared, progress=False, log=lambda m: None)
    assert list(df["controller"]) == ["tube", "pd", "tube", "pd"]
    assert set(df["status"]) == {"completed"}
    pd_rows = df[df["controller"] == "pd"]
    assert pd_rows["qp_steps"].eq(0).all()  # the PD logs no QP
    # the built-in cascade flies the compiled loop, the user's plug-in the Python one
    assert set(df[df["controller"] == "tube"]["loop"]) == {"compiled"}
    assert set(pd_rows["loop"]) == {"python"}
    assert not np.allclose(pd_rows["rms_xy"].to_numpy(), df[df["controller"] == "tube"]["rms_xy"])
    with pytest.raises(ConfigError, match="factory 'nowhere:x'"):
        bad = _campaign(
            tmp_path,
            runs=1,
            controllers=("x",),
            name="b.toml",
            extra='[controllers.x]\nfactory = "nowhere:x"\n',
        )
        run_campaign(_plan(bad), tmp_path / "b", workers=1, progress=False, log=lambda m: None)


def test_a_broken_plugin_fails_before_any_flight(tmp_path, design):
    from tiltrotor.interfaces import ConformanceError

    extra = '[controllers.broken]\nfactory = "plugin_controllers:make_broken"\n'
    path = _campaign(tmp_path, runs=2, duration=1.2, controllers=("broken",), extra=extra)
    with pytest.raises(ConformanceError):
        run_campaign(_plan(path), tmp_path / "s", workers=1, progress=False, log=lambda m: None)
    assert not (tmp_path / "s").exists()


def test_trajectories_are_kept_per_run(tmp_path, design, shared):
    from tiltrotor.sim.results import Results

    text = _campaign(tmp_path, runs=2, duration=0.6).read_text()
    path = tmp_path / "traj.toml"
    path.write_text(text.replace("[campaign]\n", "[campaign]\ntrajectories = true\n", 1))
    df = run_campaign(_plan(path), tmp_path / "s", **shared, progress=False, log=lambda m: None)
    for _, row in df.iterrows():
        f = tmp_path / "s" / "_trajectories" / f"run-{row['run']:06d}-{row['controller']}.nc"
        res = Results.load(f)
        assert res.metrics["rms_xy"] == pytest.approx(row["rms_xy"], rel=1e-12)
        assert res.meta["seed"] == row["seed"]
    assert len(pd.read_parquet(tmp_path / "s")) == 2  # the NetCDF files stay out of the table


def test_invalid_draws_are_rows_and_resume_adds_runs(tmp_path, design, shared):
    # a normal draw of the load factor goes negative for some runs: those are "invalid" rows
    extra = """
[[grid]]
path = "scenario.initial.position.0"
values = [0.0, 0.2]
[[sample]]
path = "plant.mass.main_body"
type = "normal"
mean = 0.0
std = 1.0
"""
    path = _campaign(tmp_path, runs=2, duration=0.6, extra=extra)
    plan = _plan(path)
    negative = [i for i in range(plan.n_runs) if plan.values(i)["plant.mass.main_body"] <= 0]
    assert negative and len(negative) < plan.n_runs  # the seed gives both kinds
    store = tmp_path / "s"
    df = run_campaign(plan, store, **shared, progress=False, log=lambda m: None)
    assert len(df) == 4
    bad = df[df["run"].isin(negative)]
    assert set(bad["status"]) == {"invalid"} and not bad["success"].any()
    assert bad["message"].str.contains("main_body").all()
    # more draws on resume: the stored runs keep their meaning, the new ones are added
    more = run_campaign(
        _plan(path, runs=3), store, **shared, resume=True, progress=False, log=lambda m: None
    )
    fresh = run_campaign(
        _plan(path, runs=3), tmp_path / "fresh", **shared, progress=False, log=lambda m: None
    )
    assert len(more) == 6 and not more["run"].duplicated().any()
    pd.testing.assert_frame_equal(_flight_columns(more), _flight_columns(fresh))


def test_a_killed_worker_loses_only_its_flight(tmp_path, design, shared):
    import threading

    from dask.distributed import Client, LocalCluster

    path = _campaign(tmp_path, runs=8, duration=6.0)
    store = tmp_path / "s"
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
        ) as cluster,
        Client(cluster) as client,
    ):
        pids = list(client.run(os.getpid).values())
        out = {}

        def campaign():
            out["df"] = run_campaign(
                _plan(path),
                store,
                scheduler=cluster.scheduler_address,
                progress=False,
                log=lambda m: None,
            )

        thread = threading.Thread(target=campaign)
        thread.start()
        deadline = time.monotonic() + 240
        while not list(store.glob("part-*.parquet")) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(pids[0], signal.SIGKILL)  # the nanny starts a new worker; Dask retries its task
        thread.join(timeout=600)
        assert pids[0] not in client.run(os.getpid).values()  # it was killed and replaced
    df = out["df"]
    assert len(df) == 8 and not df["run"].duplicated().any()
    assert set(df["status"]) == {"completed"}
    reference = run_campaign(
        _plan(path), tmp_path / "ref", **shared, progress=False, log=lambda m: None
    )
    pd.testing.assert_frame_equal(_flight_columns(df), _flight_columns(reference))


def test_a_ctrl_c_while_rows_are_stored_counts_what_was_stored(tmp_path):
    """Ctrl-C right after a part of the store is written (the signal lands between the write
    and the count): the rows written are counted, and the interruption still stops the run.
    Before, the command reported "0 of 1000000 rows stored" beside a stored row."""
    from tiltrotor.campaign.runner import _Flights

    class Target:
        written: list = []

        def append(self, rows):
            self.written.extend(rows)
            os.kill(os.getpid(), signal.SIGINT)  # delivered at the next bytecode of the main thread

    flights = object.__new__(_Flights)
    flights.buffer, flights.stored, flights.target = [{"run": 0}, {"run": 1}], 3, Target()
    # Python's own Ctrl-C handler, as in a terminal (a suite started in the background by a
    # shell without job control inherits an ignored SIGINT)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            flights.flush()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert Target.written == [{"run": 0}, {"run": 1}]
    assert flights.stored == 5 and flights.buffer == []


def test_the_local_cluster_keeps_the_allocator_and_drops_the_profiler(monkeypatch):
    """The campaign's own LocalCluster: its workers run without Dask's statistical profiler
    and without the nanny's MALLOC_TRIM_THRESHOLD_ (which fixes glibc's mmap threshold: each
    flight's logs were fresh pages, ~1,600 page faults a 50 s flight). The nanny's other
    variables (one BLAS thread) stay."""
    import dask

    from tiltrotor.campaign.runner import _cluster, _shut_down

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    assert "MALLOC_TRIM_THRESHOLD_" in dask.config.get("distributed.nanny.pre-spawn-environ")
    client, cluster = _cluster(1, None)
    try:
        seen = client.run(
            lambda: (
                os.environ.get("MALLOC_TRIM_THRESHOLD_"),
                os.environ.get("OMP_NUM_THREADS"),
                __import__("dask").config.get("distributed.worker.profile.enabled"),
            )
        )
    finally:
        _shut_down(client, cluster, [], quiet=True)
    assert list(seen.values()) == [(None, "1", False)]
