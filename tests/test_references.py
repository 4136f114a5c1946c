"""References: the conformance checker, the jets behind exact derivatives, the built-in library,
and a user's own reference flown through run_closed_loop."""

import math

import numpy as np
import pytest

from tiltrotor._config import ConfigError, from_table
from tiltrotor.interfaces import ConformanceError, Reference, check_reference
from tiltrotor.scenario import jets
from tiltrotor.scenario.references import SpeedProfile
from tiltrotor.scenario.scenario import Pulse, Scenario, peak_acceleration
from tiltrotor.sim import load_scenario, run_closed_loop


def _scenario(trajectory: dict, duration: float | None = None) -> Scenario:
    data = load_scenario().to_dict()
    data["trajectory"] = trajectory
    if duration:
        data["simulation"]["duration"] = duration
    return from_table(Scenario, data)


def test_jets_match_closed_forms():
    rng = np.random.default_rng(0)
    for _ in range(20):
        t0 = rng.uniform(-2, 2)
        # a(t) = 0.7 t^2 + 0.3 t: jet [a, a', a'', 0, 0]
        a = np.array([0.7 * t0**2 + 0.3 * t0, 1.4 * t0 + 0.3, 1.4, 0.0, 0.0])
        s = jets.sin(a)
        # d/dt sin(a) = cos(a) a'; d2 = -sin(a) a'^2 + cos(a) a''
        assert s[1] == pytest.approx(math.cos(a[0]) * a[1], rel=1e-12, abs=1e-12)
        assert s[2] == pytest.approx(-math.sin(a[0]) * a[1] ** 2 + math.cos(a[0]) * a[2], abs=1e-12)
        # atan2(sin a, cos a) = a, derivatives included
        np.testing.assert_allclose(jets.atan2(jets.sin(a), jets.cos(a))[1:], a[1:], atol=1e-10)
        # quotient times divisor is the dividend
        b = np.array([2.0 + t0**2, 2 * t0, 2.0, 0.0, 0.0])
        np.testing.assert_allclose(jets.mul(jets.div(s, b), b), s, atol=1e-12)


TRAJECTORIES = [
    {"type": "circle", "radius": 1.5, "speed": 0.6},
    {
        "type": "circle",
        "radius": 2.0,
        "speed": 0.5,
        "direction": -1,
        "yaw": "fixed",
        "yaw_value": 1.0,
    },
    {"type": "helix", "radius": 2.0, "speed": 0.7, "climb": 1.5, "laps": 1.5},
    {"type": "lemniscate", "width": 6.0, "height": 3.0, "period": 30.0},
    {
        "type": "lemniscate",
        "width": 4.0,
        "height": 4.0,
        "period": 30.0,
        "yaw": "look-at",
        "look_at": [0.0, 3.0],
    },
]


@pytest.mark.parametrize(
    "trajectory", TRAJECTORIES, ids=lambda t: f"{t['type']}-{t.get('yaw', 'head-on')}"
)
def test_library_references_conform_and_rest_at_the_ends(trajectory):
    ref = _scenario(trajectory).reference()
    assert isinstance(ref, Reference)
    check_reference(ref, times=np.linspace(0, ref.duration, 121))
    for t in (0.0, ref.duration):
        np.testing.assert_allclose(ref(t)[0:3, 1:], 0.0, atol=1e-9)  # at rest, C4
    psi = np.array([ref(t)[3, 0] for t in np.linspace(0, ref.duration, 2001)])
    assert np.abs(np.diff(psi)).max() < 0.05  # continuous yaw (unwrapped)


@pytest.mark.parametrize(
    "trajectory",
    [
        *TRAJECTORIES,
        {"type": "hover", "position": [1.0, -2.0, 0.5], "yaw": 0.7},
        load_scenario().to_dict()["trajectory"],  # the paper's square
        {**load_scenario().to_dict()["trajectory"], "hover_time": 0.0, "climb": -0.5},
    ],
    ids=lambda t: t["type"],
)
def test_sampling_many_times_equals_calling_at_each(trajectory):
    """``sample`` (vectorised for the square and hover; what the compiled loop calls) is the
    reference at each time, also at the breakpoints of the legs and turns."""
    ref = _scenario(trajectory).reference()
    end = max(ref.duration, 5.0)
    ts = np.concatenate([np.linspace(-1.0, end + 1.0, 997), np.arange(0, end, 0.5)])
    got = ref.sample(ts)
    want = np.array([ref(float(t)) for t in ts])
    assert got.shape == (ts.size, 4, 5)
    scale = np.abs(want).max(axis=0) + 1.0  # per entry: the 4th derivatives are large
    assert np.all(np.abs(got - want) <= 1e-12 * scale)


def test_square_sampling_at_its_breakpoints():
    ref = load_scenario().reference()
    breaks = np.array(ref.t_legs + [t + ref.cfg.leg_time for t in ref.t_legs])
    ts = np.concatenate([breaks, np.nextafter(breaks, -np.inf), np.nextafter(breaks, np.inf)])
    want = np.array([ref(float(t)) for t in ts])
    np.testing.assert_allclose(ref.sample(ts), want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_head_on_yaw_is_the_path_tangent():
    ref = _scenario(TRAJECTORIES[3]).reference()
    for t in np.linspace(2.0, ref.duration - 4.0, 13):
        r = ref(t)
        v = r[0:2, 1]
        if np.hypot(*v) > 0.05:
            assert math.cos(r[3, 0] - math.atan2(v[1], v[0])) == pytest.approx(1.0, abs=1e-9)


def test_checker_catches_bad_references():
    class Inconsistent:
        duration = 5.0

        def __call__(self, t):
            out = np.zeros((4, 5))
            out[0, 0] = math.sin(t)
            out[0, 1] = 2 * math.cos(t)  # wrong derivative
            return out

    class WrongShape:
        duration = 1.0

        def __call__(self, t):
            return np.zeros((3, 5))

    class Random:
        duration = 1.0

        def __call__(self, t):
            return np.random.default_rng().normal(size=(4, 5))

    with pytest.raises(ConformanceError, match="row x"):
        check_reference(Inconsistent())
    with pytest.raises(ConformanceError, match="shape"):
        check_reference(WrongShape())
    with pytest.raises(ConformanceError, match="repeat"):
        check_reference(Random())
    with pytest.raises(ConformanceError):
        run_closed_loop(load_scenario().shortened(1.0), reference=Inconsistent())


def test_too_fast_a_reference_is_refused():
    with pytest.raises(ConfigError, match="polytope"):
        _scenario({"type": "lemniscate", "width": 6.0, "height": 3.0, "period": 12.0})


def test_a_scenario_builds_its_reference_once_from_its_configuration(monkeypatch):
    import tiltrotor.scenario.scenario as module

    built = []
    make = module.make_reference
    monkeypatch.setattr(module, "make_reference", lambda cfg: built.append(cfg) or make(cfg))
    # a trajectory no other test builds: validated (polytope and limits) when it loads
    sc = _scenario({"type": "hover", "position": [0.0123, -0.0456, 1.0], "yaw": 0.25})
    assert built == [sc.trajectory]  # from the frozen configuration itself, no text round trip
    ref = sc.reference(1.0)  # what a run asks: its limits and the polytope over the run
    assert sc.shortened(2.0).reference(0.5) is ref  # another scenario with the trajectory
    assert len(built) == 1
    # the checks still act on that one object: a tighter polytope is refused, naming it
    slow = _scenario({"type": "lemniscate", "width": 6.0, "height": 3.0, "period": 40.0})
    with pytest.raises(ConfigError, match=r"polytope \|d2x\|, \|d2y\| <= 0.001 m/s\^2"):
        slow.reference(1e-3)
    assert len(built) == 2


class MyCircle:
    """The README's user reference: 1.5 m circle at 0.6 m/s, C4 speed ramps of 3 s."""

    profile = SpeedProfile(length=2 * np.pi * 1.5, speed=0.6, ramp=3.0)
    duration = profile.end

    def __call__(self, t):
        a = self.profile.jet(t) / 1.5  # angle on the circle and 4 derivatives
        ref = np.zeros((4, 5))  # rows x, y, z, psi; value + 4 derivatives
        ref[0], ref[1] = 1.5 * jets.sin(a), -1.5 * jets.cos(a)
        ref[1, 0] += 1.5  # start at the origin
        return ref


def test_user_reference_flies():
    check_reference(MyCircle())
    assert peak_acceleration(MyCircle(), 25.0) < 1.0
    res = run_closed_loop(load_scenario().shortened(25.0), reference=MyCircle())
    m = res.metrics
    assert m["status"] == "completed" and m["rms_xy"] <= 0.15 and m["saturation_seconds"] == 0
    assert res.dataset["x"].sel(state="x").size == res["t"].size


def test_disturbance_library_and_a_user_disturbance():
    from tiltrotor.interfaces import check_disturbance
    from tiltrotor.scenario.scenario import DISTURBANCE_TYPES

    data = load_scenario().to_dict()
    data["disturbance"] = [
        {"type": "step", "channel": "x", "start": 1.0, "amplitude": 2.0},
        {"type": "sine", "channel": "z", "amplitude": 0.5, "frequency": 0.25, "start": 1.0},
        {"channel": "y", "start": 0.0, "ramp": 1.0, "hold": 1.0, "amplitude": 1.0},  # pulse
    ]
    sc = from_table(Scenario, data)
    assert [d.type for d in sc.disturbance] == ["step", "sine", "pulse"]
    for d in sc.disturbance:
        check_disturbance(d, np.zeros(20))
    total = sum(d.force(2.0, None) for d in sc.disturbance)
    np.testing.assert_allclose(total, [2.0, 1.0, 0.5], atol=1e-12)  # step x, pulse y, sine z
    # the vectorised forms (what the compiled loop uses), at the breakpoints too
    ts = np.concatenate([np.linspace(-1.0, 6.0, 701), [0.0, 1.0, 2.0, 3.0]])
    for d in sc.disturbance:
        want = np.array([d.force(float(t), None) for t in ts])
        np.testing.assert_allclose(d.force_series(ts), want, rtol=0, atol=1e-15)
    # a pulse's series is its scalar form bit for bit (the Python and compiled loops fly the
    # same forces), for times in any order, at and beside its corners, with and without a hold
    rng = np.random.default_rng(7)
    for start, ramp, hold in ((0.0, 1.0, 1.0), (2.5, 0.3, 0.0), (1e-3, 0.012, 40.0)):
        pulse = Pulse(channel="z", start=start, ramp=ramp, hold=hold, amplitude=-1.7)
        corners = np.array([start, start + ramp, start + ramp + hold, start + 2 * ramp + hold])
        ts = np.concatenate(
            [
                rng.uniform(-1, 45, 500),
                corners,
                np.nextafter(corners, -1),
                np.nextafter(corners, 99),
            ]
        )
        want = np.array([pulse.force(float(t), None) for t in ts])
        np.testing.assert_array_equal(pulse.force_series(ts), want)
        # a NaN time gives a NaN force, as the scalar form does; a scalar time one row
        np.testing.assert_array_equal(
            pulse.force_series(np.array([np.nan]))[0], pulse.force(np.nan, None)
        )
        np.testing.assert_array_equal(pulse.force_series(start + ramp)[0], want[500 + 1])
    assert {"pulse", "step", "sine", "wind", "noise"} <= set(DISTURBANCE_TYPES)

    class Gusty:
        """A user's disturbance: 1.5 N along y from 1 s on."""

        def force(self, t, x):
            return np.array([0.0, 1.5 if t > 1.0 else 0.0, 0.0])

    res = run_closed_loop(load_scenario().shortened(4.0), disturbance=Gusty())
    np.testing.assert_array_equal(res["d"][res["t"] > 1.01, 1], 1.5)
    assert np.all(res["d"][:, 0] == 0.0)  # the scenario's own pulses were replaced


from plugin_controllers import PDOuter  # noqa: E402 - the README's user outer loop


def test_user_outer_loop_plugs_into_the_cascade(design):
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.interfaces import Controller, OuterLoop

    params = design.params
    pd = PDOuter(params)
    assert isinstance(pd, OuterLoop)
    ctl = CascadeController(params, design, outer=pd)
    assert isinstance(ctl, Controller)
    res = run_closed_loop(load_scenario().shortened(20.0), controller=ctl)
    m = res.meta["metrics"]
    assert m["status"] == "completed" and m["saturation_seconds"] == 0
    assert m["max_xy"] < 0.6 and m["qp_steps"] == 0  # no MPC ran
    assert res["outer_ups"].shape == (167, 2)  # the plug-in's info is logged per outer step


def test_shipped_scenarios_load_by_name():
    from tiltrotor.scenario.scenario import shipped_scenarios

    names = shipped_scenarios()
    assert {"paper", "figure8"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        check_reference(sc.reference())
    assert load_scenario("figure8").trajectory.type == "lemniscate"


def test_noise_is_seeded_gaussian_and_delayed():
    from tiltrotor.scenario.scenario import Noise
    from tiltrotor.sim.closed_loop import Sensor as _S  # noqa: N814

    def _Sensor(noises, seed):
        return _S(noises, np.random.SeedSequence(seed).spawn(len(noises)))

    noise = Noise(position=0.02, attitude=0.01, rate=0.05)
    a = _Sensor([noise], seed=3)
    b = _Sensor([noise], seed=3)
    x = np.zeros(20)
    samples = np.array([a(x) for _ in range(4000)])
    np.testing.assert_array_equal(samples[-1], [b(x) for _ in range(4000)][-1])  # same seed
    std = samples.std(axis=0)
    np.testing.assert_allclose(std, noise.std(), rtol=0.06, atol=1e-12)
    assert not np.array_equal(_Sensor([noise], seed=4)(x), _Sensor([noise], seed=3)(x))
    delayed = _Sensor([Noise(delay_steps=1)], seed=0)
    x1, x2 = np.ones(20), 2 * np.ones(20)
    np.testing.assert_array_equal(delayed(x1), x1)  # nothing earlier: the first measurement
    np.testing.assert_array_equal(delayed(x2), x1)  # then one step late


def test_noisy_runs_are_bit_identical_for_a_seed():
    sc = load_scenario("noisy").shortened(3.0)
    a, b = run_closed_loop(sc), run_closed_loop(sc)
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["u"], b["u"])
    import dataclasses

    other = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, seed=2))
    assert not np.array_equal(run_closed_loop(other)["u"], a["u"])


def test_minimum_snap_closed_form_and_limits():
    from tiltrotor.control.shaping import smooth_step
    from tiltrotor.scenario.waypoints import WaypointsReference, _minsnap_axis

    # one segment rest to rest: the unique degree-9 polynomial is the smooth step
    c = _minsnap_axis(np.array([1.0, 3.0]), np.array([4.0]))[0]
    for tau in np.linspace(0, 1, 11):
        value = np.polynomial.polynomial.polyval(tau, c)
        assert value == pytest.approx(1.0 + 2.0 * smooth_step(4.0 * tau, 0.0, 4.0)[0], abs=1e-9)
    pts = [[0, 0, 0], [4, 0, 0], [4, 4, 1], [0, 4, 1]]
    ref = WaypointsReference(pts, speed=1.0, accel=0.6, yaw="look-at", look_at=(2.0, 2.0))
    check_reference(ref, times=np.linspace(0, ref.duration, 201))
    ts = np.linspace(0, ref.duration, 4001)
    R = np.array([ref(t) for t in ts])
    assert np.hypot(R[:, 0, 1], R[:, 1, 1]).max() <= 1.0 + 1e-6
    assert np.abs(R[:, 0:2, 2]).max() <= 0.6 + 1e-6
    for w in np.asarray(pts, float):  # passes through every waypoint
        assert np.linalg.norm(R[:, 0:3, 0] - w, axis=1).min() < 0.01
    # interior waypoints: C4, the snap is continuous across the knots
    for tk in ref.t_knots[1:-1]:
        np.testing.assert_allclose(ref(tk - 1e-7)[0:3], ref(tk + 1e-7)[0:3], atol=1e-4)


def test_dryden_wind_statistics_and_drag():
    from tiltrotor.scenario.wind import dryden_parameters, dryden_series

    sigma, L = dryden_parameters("moderate", 10.0)
    assert sigma[2] == pytest.approx(0.1 * 30 * 0.514444) and sigma[0] > sigma[2]
    rng = np.random.default_rng(0)
    series = dryden_series(200_000, 0.012, 4.0, "moderate", 10.0, rng)
    np.testing.assert_allclose(series.std(axis=0), sigma, rtol=0.08)  # the filters' variance
    # first-order u filter: correlation exp(-V dt / L) at one step
    u = series[:, 0]
    rho = np.corrcoef(u[:-1], u[1:])[0, 1]
    assert rho == pytest.approx(np.exp(-4.0 * 0.012 / L[0]), abs=2e-3)
    assert np.array_equal(
        dryden_series(50, 0.012, 4.0, "light", 10.0, np.random.default_rng(1)),
        dryden_series(50, 0.012, 4.0, "light", 10.0, np.random.default_rng(1)),
    )


def test_wind_drag_on_vehicle_and_load(plant, trim):
    from tiltrotor.interfaces import check_disturbance
    from tiltrotor.scenario.scenario import Wind

    calm = Wind(mean_speed=5.0, direction=90.0, intensity="none")
    wd = calm.prepare(plant.params, 10.0, 0.012, np.random.default_rng(0))
    check_disturbance(wd, trim.x)
    p = plant.params
    f = wd.force(1.0, trim.x)  # at rest in a 5 m/s wind towards +y
    np.testing.assert_allclose(f, [0, 0.5 * p.air_density * p.drag_area_body * 25.0, 0], atol=1e-12)
    fl = wd.load_force(1.0, trim.x)
    np.testing.assert_allclose(fl, [0, 0.5 * p.air_density * p.drag_area_load * 25.0, 0], atol=1e-9)
    moving = trim.x.copy()
    moving[11] = 5.0  # flying with the wind: no relative air speed on the vehicle or the load
    assert np.abs(wd.force(1.0, moving)).max() < 1e-12
    assert np.abs(wd.load_force(1.0, moving)).max() < 1e-9


def test_csv_reference_is_fitted_to_c4_and_flies(tmp_path):
    t = np.linspace(0.0, 16.0, 65)
    s = np.clip((t - 2.0) / 12.0, 0, 1)
    shape = s**3 * (10 - 15 * s + 6 * s**2)  # rest to rest
    f = tmp_path / "log.csv"
    np.savetxt(
        f,
        np.column_stack([t, 3 * shape, 1.5 * shape, 0.5 * shape]),
        delimiter=",",
        header="t,x,y,z",
        comments="",
    )
    sc = _scenario({"type": "csv", "file": str(f)}, duration=18.0)
    ref = sc.reference()
    check_reference(ref, times=np.linspace(0, ref.duration, 161))
    for tk, xk in zip(t, 3 * shape, strict=True):  # fitted within the tolerance of each sample
        assert ref(tk)[0, 0] == pytest.approx(xk, abs=sc.trajectory.tolerance)
    res = run_closed_loop(sc, reference=None)
    assert res.metrics["status"] == "completed" and res.metrics["rms_xy"] < 0.15
    with pytest.raises(ConfigError, match="trajectory.file"):
        _scenario({"type": "csv", "file": str(tmp_path / "missing.csv")})


def test_jet_product_is_the_truncated_cauchy_product():
    rng = np.random.default_rng(4)
    for shape in ((5,), (3, 5), (2, 4, 6)):
        a, b = rng.normal(size=shape), rng.normal(size=shape)
        n = shape[-1]
        naive = np.zeros(shape)
        for k in range(n):  # the definition, coefficient by coefficient
            naive[..., k] = sum(a[..., i] * b[..., k - i] for i in range(k + 1))
        np.testing.assert_allclose(jets._mul_c(a, b), naive, rtol=1e-13, atol=1e-13)
    # broadcasting one series against many
    a, b = rng.normal(size=5), rng.normal(size=(7, 5))
    np.testing.assert_allclose(jets._mul_c(a, b)[3], jets._mul_c(a, b[3]), rtol=1e-14)
