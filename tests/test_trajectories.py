"""Trajectories a user can trust (issue 22): waypoints that stay near their polyline, a yaw that
is defined everywhere, every built-in reference checked when its scenario loads, a vectorised
``sample`` equal to the per-time calls, and the authoring helpers (defaults, CSV paths,
``describe``)."""

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltrotor._config import ConfigError, from_table
from tiltrotor.interfaces import check_reference
from tiltrotor.scenario.reference_checks import reference_peaks
from tiltrotor.scenario.scenario import Scenario, load_scenario, shipped_scenarios
from tiltrotor.scenario.waypoints import _segment_distance
from tiltrotor.sim import run_closed_loop


def _scenario(trajectory: dict, duration: float = 60.0, **extra) -> Scenario:
    """A scenario as a new user writes one: no [initial], no seed."""
    data = {"trajectory": trajectory, "simulation": {"duration": duration, "plant_dt": 0.003}}
    return from_table(Scenario, {**data, **extra})


def _dense(ref, dt=0.01):
    ts = np.arange(0.0, ref.duration + dt / 2, dt)
    return ts, ref.sample(ts)


def _box_overshoot(R, points):
    lo, hi = points.min(axis=0), points.max(axis=0)
    return float(np.maximum(R[:, 0:3, 0] - hi, lo - R[:, 0:3, 0]).max())


def _polyline_distance(R, points):
    x = R[:, 0:3, 0]
    return np.min(
        [_segment_distance(x, points[k], points[k + 1]) for k in range(len(points) - 1)], axis=0
    )


# --- the cases of the issue --------------------------------------------------------------------


@pytest.mark.parametrize(
    "points",
    [[[0, 0, 1], [10, 0, 1], [0, 0, 1]], [[0, 0, 0], [5, 0, 0], [5, 0, 2]]],
    ids=["out-and-back", "climb-at-the-end"],
)
def test_zero_axis_waypoints_load_and_have_a_continuous_yaw(points):
    """Was: exit 2 'setting an array element with a sequence' (np.polydiv on a zero row)."""
    sc = _scenario({"type": "waypoints", "points": points})
    ref = sc.reference()
    ts, R = _dense(ref)
    assert np.isfinite(R).all()
    assert np.abs(np.diff(R[:, 3, 0])).max() < 0.02  # no step (was 0.785 -> -2.356 rad)
    assert np.abs(R[:, 3, 1]).max() <= 1.5 + 1e-9  # the default yaw_rate_max
    check_reference(ref, times=np.linspace(0, ref.duration, 97))


def test_out_and_back_turns_round_slowly_at_the_far_end():
    ref = _scenario({"type": "waypoints", "points": [[0, 0, 1], [10, 0, 1], [0, 0, 1]]}).reference()
    ts, R = _dense(ref)
    psi = R[:, 3, 0]
    assert math.cos(psi[ts < 3.0][-1]) == pytest.approx(1.0)  # faces +x going out
    assert math.cos(psi[-1]) == pytest.approx(-1.0)  # and -x coming back
    turning = ts[np.abs(R[:, 3, 1]) > 1e-3]
    assert turning.max() - turning.min() > 2.0  # a turn of seconds, not a step


def test_vertical_climb_is_finite_and_flies():
    """Was: a NaN reference reported as 'lost control at t = 1.008 s' (exit 3)."""
    sc = _scenario({"type": "waypoints", "points": [[0, 0, 0], [0, 0, 2]], "yaw_value": 0.4}, 8.0)
    ref = sc.reference()
    ts, R = _dense(ref)
    assert np.isfinite(R).all()
    np.testing.assert_array_equal(R[:, 3], np.tile([0.4, 0, 0, 0, 0], (ts.size, 1)))
    res = run_closed_loop(sc)
    assert res.metrics["status"] == "completed" and res.metrics["no_nan"]


def test_turn_around_yaw_within_its_limits_and_flies():
    """Was: a yaw rate of -1182 rad/s and 'lost control at t = 61.164 s: tilt > 1 rad'."""
    traj = {"type": "waypoints", "points": [[0, 0, 0], [6, 0, 0], [6, 0.3, 0], [0, 0.3, 0]]}
    sc = _scenario(traj, 40.0)
    peaks = reference_peaks(sc.reference())
    assert peaks["yaw_rate"][0] <= 1.5 + 1e-9 and peaks["yaw_accel"][0] <= 3.0 + 1e-9
    res = run_closed_loop(sc)
    assert res.metrics["status"] == "completed"
    assert res.metrics["max_tilt"] < 0.3 and res.metrics["rms_psi"] < 0.1


def test_look_at_a_point_on_the_path_is_refused():
    circle = {"type": "circle", "radius": 2.0, "speed": 0.5, "yaw": "look-at"}
    with pytest.raises(ConfigError, match=r"^trajectory\.look_at: .* on the path"):
        _scenario({**circle, "look_at": [0.0, -2.0]})  # the circle starts there
    _scenario({**circle, "look_at": [0.0, 0.0]})  # its centre is fine
    wp = {"type": "waypoints", "points": [[0, 0, 0], [4, 0, 0]], "yaw": "look-at"}
    with pytest.raises(ConfigError, match="look_at"):
        _scenario({**wp, "look_at": [2.0, 0.0]})


def test_delivery_stays_under_2_3_m():
    """Was: waypoints at most 2 m high, a reference climbing to 31.5 m."""
    points = [[0, 0, 0], [0, 0, 2], [30, 5, 2], [30, 5, 0]]
    ref = _scenario({"type": "waypoints", "points": points}, 120.0).reference()
    _, R = _dense(ref)
    assert R[:, 2, 0].max() < 2.3
    assert R[:, 2, 0].min() > -0.3


def test_survey_lines_stay_near_their_lines():
    """Was: lines at y = 0, 3 and 6 m spanning y from -1.00 to 7.11 m."""
    pts = [[0, 0, 1], [10, 0, 1], [10, 3, 1], [0, 3, 1], [0, 6, 1], [10, 6, 1]]
    ref = _scenario({"type": "waypoints", "points": pts}, 120.0).reference()
    ts, R = _dense(ref)
    y = R[:, 1, 0]
    assert y.min() > -0.3 and y.max() < 6.3
    middle = (ts > ref.waypoint_times[2] + 2) & (ts < ref.waypoint_times[3] - 2)
    assert np.abs(y[middle] - 3.0).max() <= 0.5 + 1e-6  # 5 % of the 10 m pass (was 0.76-1.05)


# --- stop, straight, corridor ------------------------------------------------------------------


def test_stop_and_straight_waypoints():
    wps = [
        {"position": [0, 0, 0]},
        {"position": [3, 0, 1]},
        {"position": [3, 3, 1], "stop": True},
        {"position": [0, 3, 1]},
        {"position": [0, 6, 1], "straight": True},
        {"position": [2, 8, 1]},
    ]
    sc = _scenario({"type": "waypoints", "waypoint": wps}, 120.0)
    ref = sc.reference()
    t_stop = ref.waypoint_times[2]
    np.testing.assert_allclose(ref(t_stop)[0:3, 0], [3, 3, 1], atol=1e-9)
    np.testing.assert_allclose(ref(t_stop)[0:3, 1:], 0.0, atol=1e-9)  # at rest, C4
    assert np.linalg.norm(ref(ref.waypoint_times[1])[0:3, 1]) > 0.1  # flown through
    ts, R = _dense(ref)
    leg = (ts >= ref.waypoint_times[3]) & (ts <= ref.waypoint_times[4])
    d = _segment_distance(R[leg, 0:3, 0], np.array([0, 3, 1.0]), np.array([0, 6, 1.0]))
    assert d.max() < 1e-9  # exactly on the straight leg
    check_reference(ref, times=np.linspace(0, ref.duration, 131))
    with pytest.raises(ConfigError, match="waypoint"):
        _scenario({"type": "waypoints", "waypoint": wps, "points": [[0, 0, 0], [1, 0, 0]]})


def test_corridor_is_enforced_and_leg_times_follow_the_limits():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 20, 0], [2, 20, 0.5]], float)
    free = _scenario({"type": "waypoints", "points": pts.tolist()}, 200.0).reference()
    tight = _scenario(
        {"type": "waypoints", "points": pts.tolist(), "corridor": 0.1}, 200.0
    ).reference()
    _, R = _dense(tight)
    assert _polyline_distance(R, pts).max() <= 0.1 + 1e-6
    _, Rf = _dense(free)
    assert _polyline_distance(Rf, pts).max() > 0.1  # the corridor changed something
    # the long leg gets most of the time; a faster limit makes a faster flight
    legs = [np.sum(free.durations[free.leg_of == k]) for k in range(3)]
    assert legs[1] > 2 * max(legs[0], legs[2])
    fast = _scenario({"type": "waypoints", "points": pts.tolist(), "speed": 2.0}, 200.0)
    assert fast.reference().duration < free.duration


def test_richter_bry_roy_refinement_lowers_the_snap():
    from tiltrotor.scenario.waypoints import _minsnap, _refine_times

    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 8, 0], [3, 8, 1], [3, 9, 1]], float)
    T0 = np.array([2.0, 6.0, 3.0, 2.0])
    T = _refine_times(pts, T0)
    assert T.sum() == pytest.approx(T0.sum())
    assert _minsnap(pts, T)[1] < 0.9 * _minsnap(pts, T0)[1]
    # the analytic gradient is the finite-difference one
    _, J, g = _minsnap(pts, T0, gradient=True)
    h = 1e-6
    fd = [(_minsnap(pts, T0 + h * np.eye(4)[i])[1] - J) / h for i in range(4)]
    np.testing.assert_allclose(g, fd, rtol=1e-4)


# --- property tests ----------------------------------------------------------------------------


@st.composite
def waypoint_sets(draw):
    n = draw(st.integers(2, 12))
    zero_axes = draw(st.sets(st.sampled_from([0, 1, 2]), max_size=2))
    pts = [np.array(draw(st.lists(st.floats(-5, 5), min_size=3, max_size=3)))]
    for ax in zero_axes:
        pts[0][ax] = 0.0
    for _ in range(n - 1):
        if draw(st.integers(0, 9)) == 0:  # a repeated point
            pts.append(pts[-1].copy())
            continue
        direction = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))
        direction[list(zero_axes)] = 0.0
        if np.linalg.norm(direction) < 0.1:
            direction = np.zeros(3)
            direction[[a for a in range(3) if a not in zero_axes][0]] = 1.0
        length = draw(st.floats(0.3, 30.0))
        pts.append(pts[-1] + length * direction / np.linalg.norm(direction))
    return np.round(np.array(pts), 6)


def _fit_or_one_line_error(points, **settings_):
    try:
        sc = _scenario({"type": "waypoints", "points": points.tolist(), **settings_}, 30.0)
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("trajectory.")
        return None
    return sc


def _assert_trustworthy(sc, points):
    ref = sc.reference()
    _, R = _dense(ref)
    assert np.isfinite(R).all()
    peaks = reference_peaks(ref)
    assert peaks["speed"][0] <= 1.0 * (1 + 1e-6)
    assert peaks["accel"][0] <= 0.6 * (1 + 1e-6)
    assert peaks["jerk"][0] <= 1.0 * (1 + 1e-6)
    assert peaks["yaw_rate"][0] <= 1.5 * (1 + 1e-6)
    assert peaks["yaw_accel"][0] <= 3.0 * (1 + 1e-6)
    check_reference(ref, times=np.linspace(0, ref.duration, 61))
    np.testing.assert_allclose(R[-1, 0:3, 0], points[-1], atol=1e-6)
    return R


_PROPERTY = settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@_PROPERTY
@given(waypoint_sets())
def test_random_waypoints_stay_near_their_box(points):
    sc = _fit_or_one_line_error(points)
    if sc is None:
        return
    R = _assert_trustworthy(sc, points)
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert _box_overshoot(R, points) <= 0.1 * legs.max() + 1e-6


# found by the property test above: a head-on yaw hold that starts shortly before a knot (a short
# last leg after repeated points, or repeated points at the end). Its blend weight was tested by
# its value alone, which rounds to 0 just before the blend ends while its derivatives do not, so
# the yaw's derivatives 2-4 dropped to 0 at scattered times there: "not C4 at t = 107.227 s (row
# psi, derivative 2 jumps by 1.79e-07)" at the knot, and "row psi: the derivatives are not
# consistent (0.0909)" 7 ms before the blend's end
_BLEND_CASES = {
    "not-C4-at-a-knot": [
        [0, 0, -1.052968],
        [0, 0, -1.052968],
        [21.632697, 0, -1.052968],
        [-5.171452, 9.835904, -1.052968],
        [1.251296, 9.835904, 1.730612],
        [-6.660515, 17.071683, -1.714082],
        [-6.660515, 19.531683, -1.714082],
        [-6.920095, 19.641281, -1.817068],
    ],
    "inconsistent-derivatives": [
        [-1.052968, 0, 0],
        [-1.052968, 0, 0],
        [20.579729, 0, 0],
        [-6.224419, 9.835904, 0],
        [-5.949159, 9.955201, 0],
        [-5.949159, 9.955201, 0],
        [-5.949159, 9.955201, 0],
        [-5.949159, 9.955201, 0],
    ],
}


@pytest.mark.parametrize("points", _BLEND_CASES.values(), ids=_BLEND_CASES.keys())
def test_head_on_hold_blends_are_c6_to_their_ends(points):
    points = np.array(points, dtype=float)
    sc = _scenario({"type": "waypoints", "points": points.tolist()}, 30.0)  # raised ConfigError
    R = _assert_trustworthy(sc, points)
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert _box_overshoot(R, points) <= 0.1 * legs.max() + 1e-6
    # every blend of a hold into the heading it starts or ends with: its derivatives 1-4 are
    # continuous all the way to where it ends (no time whose derivatives are dropped to 0)
    ref = sc.reference()
    for a, b, *_ in ref._yaw.pieces:
        for edge, inward in ((a, 1.0), (b, -1.0)):
            if not math.isfinite(edge):
                continue
            blend = min(1.0, (b - a) / 3) if math.isfinite(b - a) else 1.0
            ts = edge + inward * np.linspace(0.0, blend, 20001)  # every 50 us
            psi = ref.sample(ts)[:, 3]
            steps = np.abs(np.diff(psi[:, 1:], axis=0)).max(axis=0)
            bound = 1e-3 * (np.abs(psi[:, 1:]).max(axis=0) + 1e-3)
            assert np.all(steps <= bound), (edge, steps)


@_PROPERTY
@given(waypoint_sets())
def test_random_waypoints_stay_in_their_corridor(points):
    sc = _fit_or_one_line_error(points, corridor=0.3)
    if sc is None:
        return
    R = _assert_trustworthy(sc, points)
    assert _polyline_distance(R, points).max() <= 0.3 + 1e-6


# --- every reference checked, sampled fast -----------------------------------------------------

ALL_TYPES = [
    {"type": "circle", "radius": 1.5, "speed": 0.6},
    {"type": "circle", "radius": 2.0, "speed": 0.5, "yaw": "look-at", "look_at": [0.5, 0.0]},
    {"type": "helix", "radius": 2.0, "speed": 0.7, "climb": 1.5, "laps": 1.5},
    {"type": "lemniscate", "width": 6.0, "height": 3.0, "period": 30.0},
    {"type": "lemniscate", "width": 6.0, "height": 3.0, "speed": 0.6, "yaw": "fixed"},
    {"type": "waypoints", "points": [[0, 0, 0], [4, 0, 0], [4, 4, 1], [0, 4, 1]]},
    {
        "type": "waypoints",
        "points": [[0, 0, 0], [4, 0, 0], [4, 4, 1]],
        "yaw": "look-at",
        "look_at": [2, 2],
    },
]


@pytest.mark.parametrize("trajectory", ALL_TYPES, ids=lambda t: f"{t['type']}-{t.get('yaw', '')}")
def test_vectorised_sample_is_the_per_time_call(trajectory):
    ref = _scenario(trajectory, 120.0).reference()
    ts = np.concatenate([np.linspace(-1.0, ref.duration + 1.0, 1501), [0.0, ref.duration]])
    if hasattr(ref, "t_knots"):
        ts = np.concatenate([ts, ref.t_knots, np.nextafter(ref.t_knots, np.inf)])
    got = ref.sample(ts)
    want = np.array([ref(float(t)) for t in ts])
    scale = np.abs(want).max(axis=0) + 1.0
    assert np.all(np.abs(got - want) <= 1e-12 * scale)
    check_reference(ref, times=np.linspace(0, ref.duration, 81))


def test_sampling_a_first_flight_is_fast():
    """The survey's reference at every inner step of its flight: was 10 s in Python."""
    ref = load_scenario("survey").reference()
    ts = np.arange(0.0, 60.0, 0.012)
    t0 = time.perf_counter()
    ref.sample(ts)
    assert time.perf_counter() - t0 < 1.0  # about 0.03 s on an idle machine


def test_a_bad_built_in_limit_names_its_setting():
    with pytest.raises(ConfigError, match=r"^trajectory\.period: .*polytope.*trajectory\.period"):
        _scenario({"type": "lemniscate", "width": 6.0, "height": 3.0, "period": 12.0})
    with pytest.raises(ConfigError, match=r"^trajectory\.speed: .*polytope"):
        _scenario({"type": "circle", "radius": 0.5, "speed": 1.0})
    _scenario({"type": "circle", "radius": 0.6, "speed": 0.7})  # head-on: 1.17 rad/s
    with pytest.raises(ConfigError, match=r"^trajectory\.yaw_rate_max: .*1\.17 rad/s"):
        _scenario({"type": "circle", "radius": 0.6, "speed": 0.7, "yaw_rate_max": 1.0})
    _scenario({"type": "circle", "radius": 0.6, "speed": 0.7, "yaw": "fixed", "yaw_rate_max": 1.0})


def test_figure8_speed_setting():
    sc = _scenario({"type": "lemniscate", "width": 6.0, "height": 3.0, "speed": 0.7}, 80.0)
    peaks = reference_peaks(sc.reference())
    assert peaks["speed"][0] == pytest.approx(0.7, rel=1e-3)
    for bad in ({"speed": 0.7, "period": 30.0}, {}):
        with pytest.raises(ConfigError, match="trajectory.period"):
            _scenario({"type": "lemniscate", "width": 6.0, "height": 3.0, **bad})


@pytest.mark.parametrize(
    "trajectory, field",
    [
        ({"type": "circle", "radius": 2.0, "speed": 0.5, "laps": 1e5}, "trajectory.laps"),
        ({"type": "lemniscate", "width": 6, "height": 3, "period": 30, "laps": 1e4}, "laps"),
        ({"type": "waypoints", "points": [[0, 0, 0], [1e5, 0, 0]]}, "trajectory.points"),
    ],
)
def test_too_long_a_trajectory_is_refused_before_it_is_built(trajectory, field):
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=field):
        _scenario(trajectory)
    assert time.perf_counter() - t0 < 2.0  # was: a hang


# --- CSV ---------------------------------------------------------------------------------------


def _write_csv(path, t, bom=False, header="t,x,y,z"):
    s = np.clip((t - 1.0) / 8.0, 0, 1)
    shape = s**3 * (10 - 15 * s + 6 * s**2)
    rows = [header] + [
        f"{a:.6f},{2 * b:.6f},{b:.6f},{0.5 * b:.6f}" for a, b in zip(t, shape, strict=True)
    ]
    path.write_text(("\ufeff" if bom else "") + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def test_csv_bom_empty_long_and_relative_paths(tmp_path):
    from tiltrotor.cli import main

    t = np.linspace(0.0, 10.0, 41)
    _write_csv(tmp_path / "bom.csv", t, bom=True)
    ref = _scenario({"type": "csv", "file": str(tmp_path / "bom.csv")}, 12.0).reference()
    sc_tol = _scenario({"type": "csv", "file": str(tmp_path / "bom.csv")}, 12.0)
    assert ref(10.0)[0, 0] == pytest.approx(2.0, abs=sc_tol.trajectory.tolerance)
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ConfigError, match=r"^trajectory\.file: .*no data rows"):
        _scenario({"type": "csv", "file": str(tmp_path / "empty.csv")}).reference()
    (tmp_path / "header.csv").write_text("t,x,y,z\n")
    with pytest.raises(ConfigError, match="trajectory.file"):
        _scenario({"type": "csv", "file": str(tmp_path / "header.csv")}).reference()
    _write_csv(tmp_path / "long.csv", np.linspace(0.0, 1e6, 41))
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"^trajectory\.file: .*longest run"):
        _scenario({"type": "csv", "file": str(tmp_path / "long.csv")}).reference()
    assert time.perf_counter() - t0 < 2.0
    # relative to the scenario file, wherever the working directory is
    sub = tmp_path / "missions"
    sub.mkdir()
    _write_csv(sub / "log.csv", t)
    (sub / "m.toml").write_text(
        '[trajectory]\ntype = "csv"\nfile = "log.csv"\n\n'
        "[simulation]\nduration = 12.0\nplant_dt = 0.003\n"
    )
    sc = load_scenario(sub / "m.toml")
    assert sc.trajectory.file == str((sub / "log.csv").resolve())
    assert main(["describe", str(sub / "m.toml")]) == 0
    assert main(["describe", str(tmp_path / "nope.toml")]) == 2


# --- authoring ---------------------------------------------------------------------------------


def test_initial_and_seed_default_to_rest_and_zero():
    sc = _scenario({"type": "hover", "position": [1.0, 2.0, 0.5]}, 2.0)
    assert sc.simulation.seed == 0
    assert sc.initial.position == (0.0, 0.0, 0.0) and sc.initial.load_angles == (0.0, 0.0)
    res = run_closed_loop(sc)
    np.testing.assert_allclose(res["x"][0, 0:3], [1.0, 2.0, 0.5])  # at the first reference point


@pytest.mark.parametrize("name", shipped_scenarios())
def test_describe_every_shipped_scenario(name, tmp_path, capsys):
    from tiltrotor.cli import main
    from tiltrotor.scenario.describe import describe_scenario

    sc = load_scenario(name)
    desc = describe_scenario(sc)
    ref = sc.reference()
    assert desc["duration"] == pytest.approx(ref.duration)
    _, R = _dense(ref)
    assert desc["peaks"]["speed"]["value"] == pytest.approx(
        np.linalg.norm(R[:, 0:3, 1], axis=1).max(), rel=1e-6
    )
    assert desc["pendulum"]["period_held"] == pytest.approx(2 * math.pi / math.sqrt(9.81), rel=0.01)
    if sc.trajectory.type in ("waypoints", "square"):
        assert len(desc["waypoints"]) >= 2
    assert len(desc["disturbances"]) == len(sc.disturbance)
    plot = tmp_path / "path.png" if name in ("survey", "delivery") else None
    argv = ["describe", name] + (["--plot", str(plot)] if plot else [])
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "peaks" in out and "rope pendulum" in out
    if plot:
        assert plot.stat().st_size > 10_000


def test_docs_list_every_key_of_every_type():
    import dataclasses
    from pathlib import Path

    from tiltrotor.scenario import scenario as sc_mod

    text = (Path(__file__).parent.parent / "docs" / "scenarios.md").read_text()
    tables = [
        *sc_mod.TRAJECTORY_TYPES.values(),
        sc_mod.Waypoint,
        *sc_mod.DISTURBANCE_TYPES.values(),
    ]
    tables += [sc_mod.SimulationConfig, sc_mod.InitialConfig, sc_mod.SafetyConfig]
    for cls in tables:
        for f in dataclasses.fields(cls):
            if f.init and f.name != "type":
                assert f"`{f.name}`" in text, f"docs/scenarios.md: {cls.__name__}.{f.name}"
    for name in shipped_scenarios():
        assert f"`{name}`" in text, f"docs/scenarios.md: the shipped scenario {name}"
    kinds = {load_scenario(n).trajectory.type for n in shipped_scenarios()}
    assert kinds >= set(sc_mod.TRAJECTORY_TYPES)  # a shipped example of every type
    yaws = {getattr(load_scenario(n).trajectory, "yaw", None) for n in shipped_scenarios()}
    assert {"head-on", "fixed", "look-at"} <= yaws


def test_a_non_finite_built_in_reference_is_refused_at_load_not_flown():
    """check_limits (run when a scenario loads) refuses a NaN anywhere on the 10 ms grid with
    one line: it never reaches the loop, where it would read as lost control."""
    from tiltrotor.scenario.reference_checks import check_limits
    from tiltrotor.scenario.references import ReferenceBase

    class Broken(ReferenceBase):
        duration = 5.0

        def sample(self, times):
            t = np.asarray(times, dtype=float).ravel()
            out = np.zeros((t.size, 4, 5))
            out[:, 0, 0] = np.where(np.abs(t - 3.21) < 0.004, np.nan, 0.0)
            return out

    cfg = _scenario({"type": "hover"}, 2.0).trajectory
    with pytest.raises(ConfigError, match=r"^trajectory: .*not finite at t = 3\.210 s"):
        check_limits(Broken(), cfg)


def test_head_on_yaw_is_c4_across_the_polynomial_knots():
    """The head-on yaw takes one more derivative of the velocity than the position: with the
    polynomials only C4 at the waypoints its 4th derivative jumped there (by up to 3 rad/s^4
    on a turn-around); they are C6 now."""
    pts = [[0, 0, 0], [6, 0, 0], [6, 0.3, 0], [0, 0.3, 0]]
    ref = _scenario({"type": "waypoints", "points": pts}, 40.0).reference()
    knots = ref.t_knots[1:-1]
    for eps in (1e-6,):
        jump = np.abs(ref.sample(knots + eps) - ref.sample(knots - eps))
        scale = np.abs(ref.sample(np.arange(0, ref.duration, 0.01))).max(axis=0)
        assert np.all(jump[:, :, 4] <= 1e-4 * (scale[:, 4] + 1.0)), jump[:, :, 4].max(axis=0)


@pytest.mark.parametrize(
    "name, text, field, words",
    [
        ("short", "t,x,y,z\n" + "".join(f"{k},{k},0,1\n" for k in range(7)) + "7,3\n",
         "trajectory.file", "comma-separated"),
        ("semi", "t;x;y;z\n" + "".join(f"{k};{k};0;1\n" for k in range(7)),
         "trajectory.file", "comma-separated"),
    ],
)  # fmt: skip
def test_malformed_csv_rows_name_the_file(tmp_path, name, text, field, words):
    (tmp_path / f"{name}.csv").write_text(text)
    path = tmp_path / "s.toml"
    path.write_text(
        f'[trajectory]\ntype = "csv"\nfile = "{name}.csv"\n'
        "[simulation]\nduration = 10.0\nplant_dt = 0.003\n"
    )
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert msg.startswith(field) and words in msg and "\n" not in msg


@pytest.mark.parametrize(
    "table, field, remedy",
    [
        ({"type": "lemniscate", "width": 8.0, "height": 4.0, "speed": 5.0},
         "trajectory.speed", "trajectory.speed"),
        ({"type": "circle", "radius": 0.05, "speed": 0.1, "laps": 3.0},
         "trajectory.yaw_rate_max", "trajectory.radius"),
    ],
)  # fmt: skip
def test_limit_messages_name_the_keys_of_that_type(tmp_path, table, field, remedy):
    path = tmp_path / "s.toml"
    lines = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in table.items())
    path.write_text(f"[trajectory]\n{lines}\n[simulation]\nduration = 60.0\nplant_dt = 0.003\n")
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert msg.startswith(field) and remedy in msg.split("(")[-1], msg
    assert "stop at that point" not in msg


def test_describe_refuses_the_plant_step_run_refuses(tmp_path, capsys):
    from tiltrotor.cli import main

    path = tmp_path / "s.toml"
    path.write_text(
        '[trajectory]\ntype = "waypoints"\npoints = [[0, 0, 1], [3, 0, 1]]\n'
        "[simulation]\nduration = 20.0\nplant_dt = 0.005\n"
    )
    assert main(["describe", str(path)]) == 2
    assert "simulation.plant_dt" in capsys.readouterr().err
