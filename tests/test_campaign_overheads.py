"""What a campaign's flight computes outside its loop, made cheaper (issue 33) without changing
a number: each fast path against the computation it replaces, bit for bit, and each per-process
cache against a fresh computation."""

import dataclasses
import gc
import math
import subprocess
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.signal

from tiltrotor._config import ConfigError, from_table
from tiltrotor.campaign import TIMING_COLUMNS, Plan, load_campaign, runner, worker
from tiltrotor.control.config import ControllerConfig
from tiltrotor.interfaces import ConformanceError, check_controller_once
from tiltrotor.model.kinematics import equivalent_load_angle_series
from tiltrotor.scenario import wind
from tiltrotor.scenario.references import SquareReference, _square_samples
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim import criteria, results
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.criteria import SWING_ROWS, load_swing_series
from tiltrotor.sim.results import Results


@pytest.mark.parametrize("n", [0, 1, SWING_ROWS - 1, SWING_ROWS, 2 * SWING_ROWS + 3])
def test_compiled_load_angles_equal_the_virtual_machine(n):
    """The compiled map gives CasADi's VM's load angles bit for bit, the padded last call
    included, on states far from hover (large angles, every quadrant)."""
    rng = np.random.default_rng(n)
    x = rng.normal(scale=0.8, size=(n, 20))
    for att, rope in (((0.0, 0.0), 1.0), ((0.03, -0.11), 1.37)):
        fast = load_swing_series(x, att, rope)
        assert fast.shape == (n, 2)
        assert np.array_equal(fast, equivalent_load_angle_series(x, att, rope))


def _dryden_reference(n, dt, airspeed, intensity, height, rng):
    """The turbulence as it was computed before the filter cache: scipy's zero-order hold on
    the default BLAS threads, for every series."""
    sigma, L = wind.dryden_parameters(intensity, height)
    V = max(airspeed, 1.0)
    out = np.zeros((n, 3))
    for axis in range(3):
        tau = L[axis] / V
        if axis == 0:
            num, den = [sigma[0] * math.sqrt(2 * L[0] / (math.pi * V))], [tau, 1.0]
        else:
            g = sigma[axis] * math.sqrt(L[axis] / (math.pi * V))
            num, den = [g * math.sqrt(3) * tau, g], [tau * tau, 2 * tau, 1.0]
        A, B, C, D, _ = scipy.signal.cont2discrete(scipy.signal.tf2ss(num, den), dt, "zoh")
        b, a = scipy.signal.ss2tf(A, B, C, D)
        w = rng.standard_normal(n) * math.sqrt(math.pi / dt)
        out[:, axis] = scipy.signal.lfilter(b[0], a, w)
    return out


@pytest.mark.parametrize("airspeed", [0.0, 1.0, 2.37, 9.5])
def test_dryden_series_unchanged_by_the_filter_cache(airspeed):
    """The same turbulence as the uncached computation, bit for bit, on a miss and on a hit;
    the cached coefficients are read-only (a caller cannot change the next run's)."""
    args = (3000, 0.012, airspeed, "moderate", 25.0)
    expected = _dryden_reference(*args, np.random.default_rng(7))
    for _ in range(2):  # the second call hits the cache
        got = wind.dryden_series(*args, np.random.default_rng(7))
        assert np.array_equal(got, expected)
    b, a = wind._zoh_filter((0.5,), (3.0, 1.0), 0.012)
    assert not b.flags.writeable and not a.flags.writeable
    assert wind._zoh_filter((0.5,), (3.0, 1.0), 0.012)[0] is b
    with pytest.raises(ValueError):
        b[0] = 1.0


def test_square_reference_cache_returns_fresh_copies():
    """The cached square equals the computed one at any times, and every call returns a new,
    writable array: writing into one changes no later sample."""
    ref = load_scenario().reference()
    assert isinstance(ref, SquareReference)
    times = np.linspace(-1.0, ref.duration + 2.0, 777)
    first = ref.sample(times)
    assert np.array_equal(first, ref._computed(times))
    first[:] = np.nan
    again = ref.sample(times)
    assert np.isfinite(again).all() and np.array_equal(again, ref._computed(times))
    assert np.array_equal(ref.sample(times[5:9]), np.array([ref(float(t)) for t in times[5:9]]))
    assert _square_samples.cache_info().hits >= 1


def test_git_revision_asked_once_per_process(monkeypatch):
    calls = []
    real = subprocess.run

    def counting(*args, **kwargs):
        calls.append(args[0])
        return real(*args, **kwargs)

    results.git_revision.cache_clear()
    monkeypatch.setattr(results.subprocess, "run", counting)
    try:
        first = results.git_revision()
        assert results.git_revision() == first and len(calls) == 1
    finally:
        results.git_revision.cache_clear()


class _Counting:
    """A conforming controller that counts its resets (two per check)."""

    def __init__(self, output=0.0):
        self.resets, self.output = 0, output

    def reset(self, trim):
        self.resets += 1

    def step(self, t, x, reference):
        return np.full(4, self.output), {}


class _Unhashable(_Counting):
    __hash__ = None


_TRIM = SimpleNamespace(x=np.zeros(20), q=np.zeros(10))


def test_controller_checked_once_per_object_trim_and_period():
    ctl = _Counting()
    check_controller_once(ctl, _TRIM, 0.012)
    assert ctl.resets == 2
    check_controller_once(ctl, _TRIM, 0.012)
    assert ctl.resets == 2  # the same object at the same trim and period: not again
    check_controller_once(ctl, _TRIM, 0.006)
    assert ctl.resets == 4  # another inner period: checked
    other = SimpleNamespace(x=np.full(20, 0.1), q=np.full(10, 0.1))
    check_controller_once(ctl, other, 0.006)
    assert ctl.resets == 6  # another trim: checked
    fresh = _Counting()
    check_controller_once(fresh, _TRIM, 0.012)
    assert fresh.resets == 2  # another object: checked


def test_failing_and_unhashable_controllers_checked_every_time():
    bad = _Counting(output=math.nan)
    for _ in range(2):
        with pytest.raises(ConformanceError, match="not finite"):
            check_controller_once(bad, _TRIM, 0.012)
    loose = _Unhashable()
    for k in (1, 2):
        check_controller_once(loose, _TRIM, 0.012)
        assert loose.resets == 2 * k


@pytest.mark.parametrize("n", [4, 5, 97, 4096, 4167, 4168, 10007])
@pytest.mark.parametrize("cutoff", [0.0, criteria.HF_CUTOFF, 41.0])
def test_high_frequency_content_by_parseval_is_the_filtered_signals_rms(n, cutoff):
    """The chatter metric, taken from the spectrum's power (Parseval), is the RMS of the signal
    band-limited in the time domain (numpy's FFT, the band above ``cutoff`` transformed back),
    to rounding, on strided columns as the logs hold them, for lengths of every kind (powers
    of two, the 50 s flights' 4 167 and 4 168 samples, odd, primes) and cutoffs that keep
    everything, the shipped band and only Nyquist's neighbourhood at 12 ms (41.67 Hz)."""
    rng = np.random.default_rng(n)
    signals = rng.normal(size=(n + 1, 3))[:-1, 1:] * np.array([1.0, 1e-3])
    signals[:, 1] += np.sin(2 * np.pi * 20.0 * 0.012 * np.arange(n))  # a tone in the band
    s = signals - signals.mean(axis=0)
    spectrum = np.fft.rfft(s, axis=0)
    spectrum[np.fft.rfftfreq(n, 0.012) < cutoff] = 0.0
    hf = np.fft.irfft(spectrum, n, axis=0)
    expected = float(np.sqrt(np.mean(hf**2, axis=0)).max())
    assert expected > 0 or n == 5  # five samples have no bin above 41 Hz: both are 0
    assert criteria.high_frequency_rms(signals, 0.012, cutoff) == pytest.approx(expected, rel=1e-12)


@dataclass(frozen=True)
class _Recorded:
    """A frozen object with a table, counting how often the table is made."""

    value: float
    made: list = field(default_factory=list, compare=False)

    def table(self):
        self.made.append(1)
        return {"value": [self.value, {"scale": np.float64(1.5), "n": 3, "name": "x"}]}


def test_recorded_tables_are_made_once_per_object_and_copied():
    """A run's design summary and configuration table are made once per object (a campaign's
    worker records the same ones for each flight) and each run gets its own copy, equal in
    value and type to a fresh one; a new object gets its own table."""
    obj = _Recorded(0.25)
    first = results._table_of(obj, "table", obj.table)
    second = results._table_of(obj, "table", obj.table)
    assert len(obj.made) == 1
    fresh = obj.table()
    assert first == second == fresh and first is not second
    assert type(second["value"][1]["scale"]) is np.float64
    first["value"][1]["scale"] = 9.0  # one run's metadata changed: not the next run's
    assert results._table_of(obj, "table", obj.table) == fresh
    other = _Recorded(0.5)
    assert results._table_of(other, "table", other.table)["value"][0] == 0.5
    key = (id(other), "table")
    del other
    gc.collect()
    assert key not in results._TABLES  # dropped with its object


def _row_values(row):
    """A row without the machine's timing columns."""
    return {k: v for k, v in row.items() if k not in TIMING_COLUMNS}


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN, and of the same type."""
    both_nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    return type(a) is type(b) and (a == b or both_nan)


def test_a_campaign_flight_is_the_same_flight_as_run_closed_loop(tmp_path, design):
    """Two consecutive flights of the shipped Monte Carlo campaign through the worker's own
    function (the second on the controller the first built) give the flights that
    run_closed_loop flies from the tasks' scenarios on a new controller: their stored
    trajectories bit for bit (every array but the wall times) and every metric of the row."""
    campaign, base = load_campaign("montecarlo")
    plan = Plan(campaign, base, runs=2)
    names = None
    for i in range(2):
        task = plan.task(i, "tube", design.key, None)
        task = dataclasses.replace(task, trajectory=str(tmp_path / f"run-{i}.nc"))
        scenario = from_table(Scenario, task.scenario)
        config = from_table(ControllerConfig, task.config)
        reference = run_closed_loop(scenario, config, plan.params, design=design)
        names = names or list(worker.row_metrics(reference))
        row = worker.execute(task, design, plan.params.to_dict(), names)
        assert row["status"] == "completed" and row["loop"] == "compiled"
        expected = worker.row_metrics(reference)
        assert all(_same(row[k], expected[k]) for k in names if k not in TIMING_COLUMNS)
        stored = Results.load(task.trajectory).arrays
        assert stored.keys() == reference.arrays.keys()
        for key, arr in reference.arrays.items():
            if key not in ("t_inner", "t_plant", "t_outer"):  # wall times
                assert np.array_equal(stored[key], arr, equal_nan=arr.dtype.kind == "f"), key


def test_a_warmed_up_worker_flies_its_first_flight_on_the_warm_up_controller(design):
    """The warm-up flies one short flight per configuration (no trajectory) and builds the
    controller the flights then reuse; the flight after it is the flight of a new controller."""
    plan = Plan(*load_campaign("montecarlo"), runs=1)
    prepared = runner.prepare(plan, log=lambda m: None)
    tasks = prepared.warm_tasks(plan)
    assert [(t.run, t.controller, t.trajectory) for t in tasks] == [(0, "tube", "")]
    Ts = plan.config_table("tube", plan.values(0)).outer.Ts
    assert tasks[0].scenario["simulation"]["duration"] == 2 * Ts
    params = plan.params.to_dict()
    task = plan.task(0, "tube", tasks[0].design_key, None)
    worker._WORKER_CONTROLLERS.clear()
    fresh = worker.execute(task, design, params, prepared.metric_names)
    worker._WORKER_CONTROLLERS.clear()
    assert worker.warm_up(tasks, prepared.designs, params, prepared.metric_names) > 0
    (built,) = worker._WORKER_CONTROLLERS.values()
    warmed = worker.execute(task, design, params, prepared.metric_names)
    assert list(worker._WORKER_CONTROLLERS.values()) == [built]  # not built again
    assert warmed["status"] == "completed"
    assert _row_values(warmed).keys() == _row_values(fresh).keys()
    assert all(_same(warmed[k], fresh[k]) for k in _row_values(fresh))


def test_compiled_trim_residual_is_the_virtual_machines():
    """The compiled trim residual gives CasADi's VM's residual, Jacobian and term sizes bit for
    bit (on vehicles a campaign draws and far from the trim), and so the same trim."""
    from tiltrotor.build.compiler import VMFunction
    from tiltrotor.model import load_parameters, plant

    rng = np.random.default_rng(33)
    vm = VMFunction(plant._functions()["trim_res"])
    nominal = load_parameters()
    for _ in range(5):
        params = nominal.scaled(
            {"mass.load": rng.uniform(0.5, 1.5), "geometry.rope_length": rng.uniform(0.6, 1.6)}
        )
        p = plant.pack_parameters(params)
        for z, psi in ((rng.normal(size=10), rng.uniform(-3, 3)), (np.zeros(10), 0.0)):
            fast = plant._native_trim_residual()(z, psi, p)
            for a, b in zip(fast, vm(z, psi, p), strict=True):  # residual, Jacobian, sizes
                assert np.array_equal(a, b)
        tr = plant.Plant(params).trim(psi=0.4)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(plant, "_native_trim_residual", lambda: vm)
            ref = plant.Plant(params).trim(psi=0.4)
        assert np.array_equal(tr.q, ref.q) and np.array_equal(tr.u, ref.u)
        assert tr.residual == ref.residual


@pytest.mark.parametrize("intensity", ["light", "severe"])
@pytest.mark.parametrize("height", [1.0, 40.0, 500.0])
def test_zero_order_hold_is_scipys(intensity, height):
    """The Dryden filters' zero-order hold gives SciPy's cont2discrete and ss2tf coefficients
    bit for bit, over airspeeds (the clamp at 1 m/s included), steps and both filter orders."""
    sigma, L = wind.dryden_parameters(intensity, height)
    for V in (1.0, 2.37, 7.0, 31.0):
        for axis in range(3):
            tau = L[axis] / V
            if axis == 0:
                num, den = (sigma[0] * math.sqrt(2 * L[0] / (math.pi * V)),), (tau, 1.0)
            else:
                g = sigma[axis] * math.sqrt(L[axis] / (math.pi * V))
                num, den = (g * math.sqrt(3) * tau, g), (tau * tau, 2 * tau, 1.0)
            for dt in (0.012, 0.004):
                wind._zoh_filter.cache_clear()
                b, a = wind._zoh_filter(num, den, dt)
                sys_d = scipy.signal.cont2discrete(scipy.signal.tf2ss(num, den), dt, "zoh")
                rb, ra = scipy.signal.ss2tf(*sys_d[:4])
                assert np.array_equal(b, rb[0]) and np.array_equal(a, ra)


def test_steps_at_a_limit_column_by_column():
    """The saturation steps counted column by column are numpy's ``any(axis=1)`` of the same
    comparisons, on inputs exactly at, just inside and beyond every limit, and NaN."""
    rng = np.random.default_rng(5)
    lo, hi, tau = 0.5, 9.0, 0.25
    u = np.column_stack([rng.uniform(0, 10, (400, 2)), rng.uniform(-0.3, 0.3, (400, 2))])
    u[::13, 0], u[::17, 1], u[::7, 2], u[::11, 3] = lo, hi, -tau, tau
    u[::19, 0], u[::23, 3] = lo + 2e-9, np.nan
    saturated = rng.uniform(size=400) < 0.05
    expected = (
        (u[:, 0:2] <= lo + 1e-9).any(axis=1)
        | (u[:, 0:2] >= hi - 1e-9).any(axis=1)
        | (np.abs(u[:, 2:4]) >= tau - 1e-12).any(axis=1)
        | saturated
    )
    flags = saturated.copy()
    got = criteria._at_limit(u[:, 0:2], u[:, 2:4], saturated, lo, hi, tau)
    assert got.dtype == bool and np.array_equal(got, expected)
    assert np.array_equal(saturated, flags)  # the logged flags untouched


def _fresh_worker() -> None:
    """A worker process's state as it starts: no controllers, tables or filters kept."""
    worker._WORKER_CONTROLLERS.clear()
    worker._WORKER_TABLES.clear()
    wind._zoh_filter.cache_clear()


def test_fresh_and_reused_workers_give_run_closed_loops_rows(design):
    """Two tasks of the shipped Monte Carlo campaign and one whose vehicle cannot hover give
    the same rows (status, message and every metric) flown each by a fresh worker and one
    after another by one worker reusing what it keeps (the first task again last); and
    run_closed_loop's metrics, flown directly from the tasks' scenarios on a new controller."""
    plan = Plan(*load_campaign("montecarlo"), runs=2)
    params = plan.params.to_dict()
    tasks = []
    for i in range(2):  # their first 12 s (a gust, the wind): the suite flies 50 s in 0.5 s
        task = plan.task(i, "tube", design.key, None)
        simulation = {**task.scenario["simulation"], "duration": 12.0}
        tasks.append(
            dataclasses.replace(task, scenario={**task.scenario, "simulation": simulation})
        )
    heavy = {**tasks[0].scenario, "plant": {"mass.load": 40.0}}  # beyond the thrust limits
    tasks.append(dataclasses.replace(tasks[0], run=2, scenario=heavy))
    expected = []
    for task in tasks:
        scenario = from_table(Scenario, task.scenario)
        config = from_table(ControllerConfig, task.config)
        try:
            expected.append(worker.row_metrics(run_closed_loop(scenario, config, plan.params)))
        except ConfigError:
            expected.append(None)
    names = list(expected[0])
    fresh = []
    for task in tasks:
        _fresh_worker()
        fresh.append(worker.execute(task, design, params, names))
    _fresh_worker()
    reused = [worker.execute(t, design, params, names) for t in [*tasks, tasks[0]]]
    assert [r["status"] for r in fresh] == ["completed", "completed", "invalid"]
    for i, row in enumerate(fresh):
        for again in (reused[i], reused[-1]) if i == 0 else (reused[i],):
            assert _row_values(again).keys() == _row_values(row).keys()
            assert all(_same(again[k], row[k]) for k in _row_values(row))
        if expected[i] is None:
            assert all(math.isnan(row[k]) for k in names)
        else:
            assert all(_same(row[k], expected[i][k]) for k in names if k not in TIMING_COLUMNS)


def test_flown_vehicles_kept_by_nominal_vehicle_and_factors():
    """The flown vehicle of a nominal vehicle and [plant] factors is computed once (in any
    order of the factors) while kept, equal to a fresh one; other factors and an equal but
    other nominal object get their own; an invalid vehicle raises every time; the oldest of
    more than FLOWN_KEPT vehicles goes first."""
    from tiltrotor.model import load_parameters
    from tiltrotor.model.params import ParameterError, PlantParameters
    from tiltrotor.sim import flown

    flown._FLOWN.clear()
    nominal = load_parameters()
    factors = {"mass.load": 1.2, "geometry.rope_length": 0.8}
    params, model = flown.flown_vehicle(nominal, factors)
    assert params == nominal.scaled(factors) and model.params is params
    again = flown.flown_vehicle(nominal, dict(reversed(factors.items())))
    assert again[0] is params and again[1] is model
    assert flown.flown_vehicle(nominal, {"mass.load": 1.3})[0] != params
    twin = PlantParameters.from_dict(nominal.to_dict())
    assert flown.flown_vehicle(twin, factors)[0] is not params
    assert flown.flown_vehicle(nominal, {})[0] is nominal
    for _ in range(2):  # not kept: raised again
        with pytest.raises(ParameterError, match="cannot hover"):
            flown.flown_vehicle(nominal, {"mass.load": 40.0})
    for k in range(flown.FLOWN_KEPT):
        flown.flown_vehicle(nominal, {"mass.load": 1.0 + 0.01 * k})
    assert len(flown._FLOWN) == flown.FLOWN_KEPT
    assert flown.flown_vehicle(nominal, factors)[0] is not params  # the oldest went first
