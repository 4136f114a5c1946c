"""The plant seam: ``run_closed_loop(plant=...)``, ``check_plant``, the public harness
(:mod:`tiltrotor.sim.harness`) and ``NativeCascade.reset`` at a given trim.

A user's plant that is a wrapped copy of ours must give the same Results, metrics and figures
as ours; a user's own loop built from the harness must give the same metrics as
``run_closed_loop``.
"""

import numpy as np
import pytest
from forces_support import physical_params

from tiltrotor._config import ConfigError
from tiltrotor.control.cascade import CascadeController
from tiltrotor.control.config import load_controller_config
from tiltrotor.interfaces import ConformanceError, Plant, check_plant
from tiltrotor.model import load_parameters
from tiltrotor.model.plant import ModelPlant
from tiltrotor.model.plant import Plant as Model
from tiltrotor.native.library import NativeCascade
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.harness import OuterLog, Results, SafetyMonitor, Sensor, initial_state

DT = 0.003


class Wrapped:
    """A user's plant: our model behind the protocol, written as a user would (no ModelPlant)."""

    def __init__(self, params):
        self.params = params
        self._model = Model(params)
        self._sim = self._model.simulator(dt=DT)

    def trim(self):
        return self._model.trim()

    def step(self, x, u, d, d_load, T):
        return self._sim.step(x, u, np.concatenate([d, d_load]), T)

    def saturate(self, u):
        return self._model.saturate(u)


def _timing_free(metrics):
    return {k: v for k, v in metrics.items() if "_us_" not in k and k != "real_time_factor"}


def _same(a, b):
    for name in a.arrays:
        if name.startswith("t_") and name != "t_outer_log":
            continue  # wall-clock timings
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert set(a.arrays) == set(b.arrays)
    assert _timing_free(a.metrics) == _timing_free(b.metrics)


@pytest.fixture(scope="module")
def short():
    return load_scenario().shortened(3.0)


@pytest.fixture(scope="module")
def ours_python(short, design):
    return run_closed_loop(short, design=design, loop="python")


def test_a_wrapped_copy_of_our_plant_gives_the_same_results_and_figures(
    short, design, ours_python, tmp_path
):
    user = Wrapped(load_parameters())
    assert isinstance(user, Plant)
    theirs = run_closed_loop(short, design=design, loop="python", plant=user)
    _same(ours_python, theirs)
    assert theirs.meta["loop"] == "python"
    assert "plant=Wrapped" in theirs.meta["loop_reason"]
    assert "python" in ours_python.meta["loop_reason"]
    from tiltrotor.plots.figures import plot_all

    a = plot_all(ours_python, tmp_path / "ours")
    b = plot_all(theirs, tmp_path / "theirs")
    assert [p.name for p in a] == [p.name for p in b] and a
    for pa, pb in zip(a, b, strict=True):
        if pa.suffix == ".png":
            assert pa.read_bytes() == pb.read_bytes(), pa.name


def test_a_user_plant_flies_with_the_compiled_controller(short, design):
    ours = run_closed_loop(short, design=design)  # the compiled loop
    theirs = run_closed_loop(short, design=design, plant=Wrapped(load_parameters()))
    assert ours.meta["loop"] == "compiled" and theirs.meta["loop"] == "python"
    assert "controller compiled" in theirs.meta["loop_reason"]
    assert np.abs(ours["x"] - theirs["x"]).max() <= 1e-9
    assert ours.meta["counters"] == theirs.meta["counters"]
    with pytest.raises(ConfigError, match="compiled"):
        run_closed_loop(short, design=design, plant=Wrapped(load_parameters()), loop="compiled")


def test_a_user_loop_from_the_harness_reproduces_run_closed_loop(short, design, ours_python):
    """The example of tiltrotor.sim.harness, as a user writes it."""
    scenario, config, params = short, load_controller_config(), load_parameters()
    plant = ModelPlant(params, dt=scenario.simulation.plant_dt)
    controller = CascadeController(params, design, config)
    controller.reset(design.trim)
    reference, sensor = scenario.reference(), Sensor.for_scenario(scenario)
    monitor = SafetyMonitor(scenario.safety, config.outer.E)
    Ts, n = config.inner.Ts, int(round(scenario.simulation.duration / config.inner.Ts))
    x = initial_state(plant.trim(), reference, scenario)
    X, U, REF, D = [x], [], [], []
    outer = OuterLog()
    for k in range(n):
        r = reference(k * Ts)
        u_cmd, info = controller.step(k * Ts, sensor(x), r)
        u, _ = plant.saturate(u_cmd)
        d = sum((f.force(k * Ts, x) for f in scenario.disturbance), np.zeros(3))
        x = plant.step(x, u, d, np.zeros(3), Ts)
        outer.record(info)
        X.append(x)
        U.append(u)
        D.append(d)
        REF.append([*r[0:3, 0], *info["attitude_reference"], r[3, 0]])
        assert not monitor(x, r[2:4], r[0:2])
    res = Results.from_arrays(
        np.arange(n + 1) * Ts,
        np.array(X),
        np.array([*U, U[-1]]),
        np.array([*REF, REF[-1]]),
        d=np.array([*D, D[-1]]),
        outer=outer.arrays(),
        scenario=scenario,
        config=config,
        params=params,
        design=design,
    )
    np.testing.assert_array_equal(res["x"], ours_python["x"])
    ours = _timing_free(ours_python.metrics)
    theirs = _timing_free(res.metrics)
    assert theirs == ours
    assert res.meta["loop"] == "user"


def test_results_from_arrays_defaults(ours_python):
    a = ours_python.arrays
    res = Results.from_arrays(a["t"], a["x"], a["u"], a["ref"])
    m, ref = res.metrics, ours_python.metrics
    for key in ("rms_xy", "rms_z", "rms_psi", "max_tilt", "max_load_swing"):
        assert m[key] == ref[key], key
    assert m["qp_steps"] == 0  # no outer-loop data were given
    with pytest.raises(ValueError, match="x: expected shape"):
        Results.from_arrays(a["t"], a["x"][:-1], a["u"], a["ref"])


class _Broken(Wrapped):
    def __init__(self, params, fault):
        super().__init__(params)
        self.fault = fault

    def trim(self):
        tr = super().trim()
        if self.fault == "trim":
            from tiltrotor.model.plant import Trim

            q = tr.q.copy()
            q[4] += 0.05  # not an equilibrium
            return Trim(q=q, u=tr.u, residual=0.0)
        return tr

    def step(self, x, u, d, d_load, T):
        if self.fault == "permuted":  # Euler angles in MuJoCo's order, not ours
            perm = np.array([0, 1, 2, 5, 4, 3, 6, 7, 9, 8])
            idx = np.concatenate([perm, 10 + perm])
            return super().step(x[idx], u, d, d_load, T)[idx]
        if self.fault == "inplace":
            x[0] += 0.0
            x[:] = super().step(x, u, d, d_load, T)
            return x.copy()
        if self.fault == "load":  # the load force ignored
            return super().step(x, u, d, np.zeros(3), T)
        return super().step(x, u, d, d_load, T)


@pytest.mark.parametrize(
    "fault, words",
    [
        ("trim", "not an equilibrium"),
        ("permuted", "not an equilibrium"),
        ("inplace", "changes the state"),
        ("load", "load force"),
    ],
)
def test_check_plant_finds_broken_plants(fault, words):
    with pytest.raises(ConformanceError, match=words):
        check_plant(_Broken(load_parameters(), fault))


def test_check_plant_accepts_ours_and_names_missing_methods():
    check_plant(ModelPlant(load_parameters(), dt=DT))
    check_plant(ModelPlant(physical_params(), dt=DT))
    with pytest.raises(ConformanceError, match="saturate"):

        class NoSaturate:
            def trim(self): ...

            def step(self, *a): ...

        check_plant(NoSaturate())


def test_native_cascade_reset_honours_the_trim(design):
    params, config = load_parameters(), load_controller_config()
    other = Model(physical_params()).trim()  # not the design's trim
    py, nat = CascadeController(params, design, config), NativeCascade(params, design, config)
    ref = np.zeros((4, 5))
    for ctl in (py, nat):
        ctl.reset(other)
    for k in range(30):
        a, _ = py.step(k * 0.012, other.x, ref)
        b, _ = nat.step(k * 0.012, other.x, ref)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    nat.reset()  # without a trim: the design's, compiled in
    py.reset(design.trim)
    np.testing.assert_allclose(
        nat.step(0.0, other.x, ref)[0], py.step(0.0, other.x, ref)[0], rtol=0, atol=1e-12
    )


def test_one_initial_state_serves_the_loop_and_the_harness(design):
    from tiltrotor._config import from_table
    from tiltrotor.model.layout import LOAD, POSITION, PSI, REF_POSITION, REF_PSI
    from tiltrotor.scenario.scenario import Scenario
    from tiltrotor.sim import closed_loop, harness

    assert harness.initial_state is closed_loop.initial_state
    data = load_scenario().shortened(2 * load_controller_config().inner.Ts).to_dict()
    offsets = {"position": [0.1, -0.2, 0.05], "load_angles": [0.03, -0.02]}
    sc = from_table(Scenario, data | {"initial": offsets})
    r0 = sc.reference()(0.0)
    user = Wrapped(load_parameters())
    for plant, trim in ((None, design.trim), (user, user.trim())):  # ours, a user's
        x0 = initial_state(trim, sc.reference(), sc)
        res = run_closed_loop(sc, design=design, loop="python", plant=plant)
        np.testing.assert_array_equal(res["x"][0], x0)  # where the loop started
        np.testing.assert_allclose(x0[POSITION], r0[REF_POSITION, 0] + offsets["position"])
        assert x0[PSI] == r0[REF_PSI, 0]
        np.testing.assert_allclose(x0[LOAD], trim.q[LOAD] + offsets["load_angles"])
        rest = np.ones(x0.size, dtype=bool)
        rest[[*range(x0.size)[POSITION], PSI, *range(x0.size)[LOAD]]] = False
        np.testing.assert_array_equal(x0[rest], trim.x[rest])  # at rest at the trim attitude
