"""Margins of the hardware vehicle (issue 31): the actuated plant's linearisation against the
plant's own step, and the linear figures against flights of the compiled loop (an offset's decay
rate, the sensor delay margin flown just below and just above)."""

import math

import numpy as np
import pytest

from tiltrotor._config import from_table
from tiltrotor.analysis import margins
from tiltrotor.analysis.actuated_plant import (
    LINEARIZATION_NOTE,
    POSITION_INPUT_NAMES,
    plant_linearizations,
    rotor_lag_cases,
)
from tiltrotor.analysis.lifted import zoh
from tiltrotor.cli_output import margins_text
from tiltrotor.control.config import load_controller_config
from tiltrotor.model.params import load_parameters
from tiltrotor.model.plant import ModelPlant
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim import run_closed_loop
from tiltrotor.sim.closed_loop import IncompleteRun

HW = load_parameters("hardware")
CONFIG = load_controller_config("hardware")
TS = CONFIG.inner.Ts
#: The servo without the dead band and the encoder steps: what the linearisation keeps.
LINEAR_SERVO = {"actuators.tilt.deadband_deg": 0.0, "actuators.tilt.encoder_resolution_deg": 0.0}


def _with_lag(tau: float) -> dict:
    return {"actuators.rotor.tau_up": tau, "actuators.rotor.tau_down": tau}


def _step_jacobian(params, xa, u, d, dt: float, h: float = 1e-6, sided: int = 0):
    """[dx+/dxa, dx+/du] (22, 26) of the plant's own step over T_si (RK4 of ``dt`` [s]) by
    central differences (``sided`` = +1 / -1: forward / backward)."""
    plant = ModelPlant(params, dt=dt)
    z0 = np.concatenate([xa, u])

    def step(z):
        return plant.step(z[:22], z[22:], d[:3], d[3:], TS)

    J = np.empty((22, 26))
    for i in range(26):
        e = np.zeros(26)
        e[i] = h * max(1.0, abs(z0[i]))
        hi = z0 + e if sided >= 0 else z0
        lo = z0 - e if sided <= 0 else z0
        J[:, i] = (step(hi) - step(lo)) / (hi[i] - lo[i])
    return J


@pytest.fixture(scope="module")
def trim_point():
    plant = ModelPlant(HW)
    tr = plant.trim()
    return np.concatenate([tr.x, plant.actuator_trim(tr)]), tr.u.copy(), np.zeros(6)


def test_the_linearisation_is_the_plant_step_s_derivative(trim_point):
    """exp of the actuated Jacobians over T_si equals the finite difference of the plant's own
    step (RK4), rotor lag by rotor lag, with the dead band and the encoder off. What remains is
    the integrator's error: it falls as dt^4 (a 16th per halving), so the Jacobians are exact."""
    xa, u, d = trim_point
    assert rotor_lag_cases(HW) == (HW.rotor.tau_up, HW.rotor.tau_down)
    cases = plant_linearizations(HW, xa, u, d)
    assert [c[0] for c in cases] == list(rotor_lag_cases(HW))
    for tau, Ac, Bc in cases:
        assert Ac.shape == (22, 22) and Bc.shape == (22, 4)
        ref = np.hstack(zoh(Ac, Bc, TS))
        params = HW.replace(**LINEAR_SERVO, **_with_lag(tau))
        err = [np.abs(_step_jacobian(params, xa, u, d, dt) - ref).max() for dt in (1e-3, 5e-4)]
        scale = np.abs(ref).max()
        assert err[1] < 1e-6 * scale
        assert 8.0 < err[0] / err[1] < 32.0  # RK4's dt^4


def test_the_two_lag_cases_are_the_flown_lag_s_one_sided_derivatives(trim_point):
    """The flown lag takes tau_up while the command is above the thrust and tau_down below: a
    thrust command raised is followed as the tau_up case says, one lowered as the tau_down case;
    and a command change inside the servo's dead band moves nothing (why the linearisation
    leaves the dead band out)."""
    xa, u, d = trim_point
    (_, A_up, B_up), (_, A_dn, B_dn) = plant_linearizations(HW, xa, u, d)
    up, down = zoh(A_up, B_up, TS)[1], zoh(A_dn, B_dn, TS)[1]
    flown = HW.replace(**LINEAR_SERVO)
    raised = _step_jacobian(flown, xa, u, d, 5e-4, sided=+1)[:, 22:]
    lowered = _step_jacobian(flown, xa, u, d, 5e-4, sided=-1)[:, 22:]
    for ch in (0, 1):
        scale = np.abs(up[:, ch]).max()
        np.testing.assert_allclose(raised[:, ch], up[:, ch], rtol=0, atol=1e-5 * scale)
        np.testing.assert_allclose(lowered[:, ch], down[:, ch], rtol=0, atol=1e-5 * scale)
        assert np.abs(up[:, ch] - down[:, ch]).max() > 1e-2 * scale  # the cases differ
    shipped = _step_jacobian(HW, xa, u, d, 5e-4)[:, 22:]
    assert np.abs(shipped[:, 2:]).max() == 0.0  # inside the dead band: the servo sits still
    assert np.abs(up[:, 2:]).max() > 0.1


@pytest.fixture(scope="module")
def hover():
    """`margins` of the hardware vehicle at hover, as the command computes it (its operating
    points cut to hover): (result, the hover row, the design, the linearisations the command
    made there: `margins.linearizations` at hover, one per rotor lag)."""
    from tiltrotor.control.design import get_design

    design = get_design(HW, CONFIG)[0]
    made = []
    linearize = margins.linearizations

    def recorded(*args, **kwargs):
        out = linearize(*args, **kwargs)
        made.append(out[0])
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(margins, "operating_points", lambda quick: [margins.OperatingPoint("hover")])
        mp.setattr(margins, "linearizations", recorded)
        res = margins.run_margins(load_scenario(), CONFIG, HW, design)
    (lins,) = made  # the one operating point's
    return res, res["points"][0], design, lins


def test_hover_is_linearised_with_the_actuator_states_and_the_worse_lag(hover):
    res, row, _, _ = hover
    assert not row["lost"] and not row["constraints_active"] and row["stable"]
    assert row["plant_states"] == 22
    assert row["linearization"] == LINEARIZATION_NOTE
    assert tuple(row["loops"]) == POSITION_INPUT_NAMES
    cases = row["plant_cases"]
    assert list(cases) == ["rotor lag 30 ms", "rotor lag 50 ms"]
    # every figure is the worse of the two lags
    assert row["sensor_delay_margin"] == min(c["sensor_delay_margin"] for c in cases.values())
    assert row["spectral_radius"] == max(c["spectral_radius"] for c in cases.values())
    for name, loop in row["loops"].items():
        assert loop["gain_db"] == min(c["loops"][name]["gain_db"] for c in cases.values())
        assert loop["delay_margin"] == min(c["loops"][name]["delay_margin"] for c in cases.values())
    # issue 31's sensor target at hover (>= 20 ms) and the thrust loops' disks are met
    assert row["sensor_delay_margin"] > 0.020
    for name in POSITION_INPUT_NAMES[:2]:
        assert row["loops"][name]["gain_db"] > 6.0 and row["loops"][name]["phase_deg"] > 35.0
    text = margins_text(res)
    assert "a_c_R dB/deg/ms" in text and f"plant: {LINEARIZATION_NOTE}" in text


def test_the_margins_figure_is_drawn_from_the_results_file_alone(
    hover, tmp_path, capsys, monkeypatch
):
    """`tiltrotor margins --out F` writes F and its figure; `tiltrotor plot F` redraws the
    figure from F alone (the no-simulation guard of the plots); anything else is refused in
    one line (exit 2)."""
    from tiltrotor.cli import main
    from tiltrotor.cli_output import dumps as _dumps
    from tiltrotor.plots.margin_figures import margin_figure_paths

    def forbidden(*a, **k):
        raise AssertionError("plotting must not linearise")

    monkeypatch.setattr(margins, "run_margins", forbidden)
    monkeypatch.setattr(margins, "linearizations", forbidden)

    res, row, _, _ = hover
    w = np.array(res["disk_frequencies"])
    for loop in row["loops"].values():  # the curve the figure draws has the loop's margin
        assert len(loop["curve"]) == w.size and min(loop["curve"]) == loop["alpha"]
    f = tmp_path / "hw.json"
    f.write_text(_dumps(res, indent=2))
    assert main(["plot", str(f), "--out", str(tmp_path / "figs")]) == 0
    for p in margin_figure_paths(tmp_path / "figs", "hw"):
        assert p.stat().st_size > 10_000, p
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    bad.write_text('{"points": []}')
    assert main(["plot", str(bad), "--out", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "RESULTS" in err[0] and "margins" in err[0]


def _hover_flight(design, duration, offset, delay_ms=0.0, plant=None, vehicle=None, config=None):
    """The compiled loop at the margins' hover point (1 m, yaw 0, no disturbance) from an
    ``offset`` [m] along x, the servo without dead band and encoder steps (as linearised; or
    the ``vehicle`` given), scaled by ``plant`` (the scenario's overrides), every measurement
    ``delay_ms`` late (unknown to the controller), flown by ``config`` (the shipped hardware
    controller by default) with ``design``: (t, position error norm, whether the flight
    completed)."""
    data = load_scenario("hover").to_dict()
    data["trajectory"] = {"type": "hover", "position": [0.0, 0.0, 1.0], "yaw": 0.0}
    data["disturbance"] = []
    data["initial"] = {"position": [offset, 0.0, 0.0], "load_angles": [0.0, 0.0]}
    data["simulation"]["duration"] = duration
    if delay_ms:
        data["measurement"] = [{"group": "all", "delay_ms": delay_ms}]
    if plant:
        data["plant"] = plant
    vehicle = vehicle or HW.replace(**LINEAR_SERVO)
    try:
        r = run_closed_loop(
            from_table(Scenario, data),
            config or CONFIG,
            HW,
            vehicle=vehicle,
            design=design,
            loop="compiled",
        )
    except IncompleteRun as exc:  # lost: what was flown until then
        r = exc.results
    assert r.meta["loop"] == "compiled"
    x = r.arrays["x"]
    error = np.linalg.norm(x[:, :3] - np.array([0.0, 0.0, 1.0]), axis=1)
    return r.arrays["t"], error, r.meta["status"] == "completed"


def _peak(t, e, start: float, width: float = 4.0) -> float:
    """The largest error in [start, start + width) [s]: the envelope of an oscillating decay."""
    return float(e[(t >= start) & (t < start + width)].max())


def _crest_rate(t, e, start: float, stop: float) -> float:
    """The decay rate [1/s] of an oscillating decay over [start, stop] [s]: the slope of the log
    of its crests (the local maxima of e) against their times, least squares. Unlike the
    ratio of two windows' maxima it does not depend on where the crests fall in the windows (a
    window that opens just after a crest takes its falling flank)."""
    i = np.flatnonzero((e[1:-1] > e[:-2]) & (e[1:-1] >= e[2:])) + 1
    i = i[(t[i] >= start) & (t[i] <= stop)]
    assert i.size >= 3, "fewer than three crests to fit"
    return float(np.polyfit(t[i], np.log(e[i]), 1)[0])


def test_an_offset_decays_at_the_rate_of_the_dominant_eigenvalue(hover):
    """A 5 cm offset along x flown by the compiled loop decays, once the fast modes are gone
    (after 10 s), at ln|lambda| / T_so of the slowest mode the offset excites: its modal
    expansion in the monodromy's eigenvectors, the modes whose share of x is at least 1 % of
    the largest. With the response model (issue 31) at the 6 ms inner period that is a 0.23 Hz
    swing at 0.935 per outer period (-0.56 /s), the slowest mode of the loop (the next the
    offset has 1e-7 of, 0.916; the next with a share, 0.864, decays at -1.22 /s); the rate is
    the crests' over 10-20 s (the 12 ms controller: a 0.30 Hz swing at 0.941, -0.51 /s, with two
    slower modes of share 1e-9 and 3e-4). 10 % tells the mode from the next ones, and the
    flight's nonlinearity at amplitudes of 1e-3 m and below moves the rate by far less. The
    linearisations are the ones `margins` made at hover (the fixture's)."""
    _, _, design, lins = hover
    predicted = []
    for lin in lins:  # both rotor lags: the flown vehicle takes each in turn
        w, V = np.linalg.eig(lin.monodromy())
        x0 = np.zeros(w.size)
        x0[0] = 0.05  # the plant's x, the first state of the linearised loop
        share = np.abs(np.linalg.solve(V, x0)) * np.abs(V[0])
        lam = np.abs(w[share >= 1e-2 * share.max()]).max()
        predicted.append(math.log(lam) / CONFIG.outer.Ts)
    t, e, completed = _hover_flight(design, 34.0, 0.05)
    assert completed
    measured = _crest_rate(t, e, 10.0, 20.0)
    for p in predicted:
        assert measured == pytest.approx(p, rel=0.10)
    assert _peak(t, e, 30.0) < 1e-3 * 0.05  # decayed three orders of magnitude: the linear regime


def test_the_sensor_delay_margin_is_where_hover_stops_flying(hover):
    """Every measurement delayed, unknown to the controller: 5 % below the computed sensor
    delay margin the offset still decays, 5 % above it grows (the closed loop's eigenvalue has
    crossed the circle). The margin is the worse rotor lag's (50 ms: 23.2 ms; 30 ms: 26.6 ms),
    so the vehicle flown has that lag both ways (the shipped one, 30 ms up and 50 ms down, still
    decays at 1.1 x the margin and grows at 1.15 x, past the 30 ms lag's)."""
    _, row, design, _ = hover
    case = f"rotor lag {HW.rotor.tau_down * 1e3:g} ms"
    assert row["plant_cases"][case]["sensor_delay_margin"] == row["sensor_delay_margin"]
    margin_ms = row["sensor_delay_margin"] * 1e3
    slow = HW.replace(**LINEAR_SERVO, **_with_lag(HW.rotor.tau_down))
    ratios = {}
    for f in (0.95, 1.05):
        t, e, completed = _hover_flight(design, 40.0, 0.05, delay_ms=f * margin_ms, vehicle=slow)
        ratios[f] = _peak(t, e, 36.0) / _peak(t, e, 8.0) if completed else math.inf
    assert ratios[0.95] < 0.9 and ratios[1.05] > 1.2


def test_a_point_the_analysis_finds_unstable_is_unstable_in_flight():
    """Half the rope length with the paper's outer model (``outer.prediction = "delay"``, the
    paper's R, inner bandwidths and inner period, the shaper's box of the same duration; the
    shipped hardware controller before issue 31's response model): the linearised loop is unstable (rho > 1 with either lag), and the compiled loop
    flown there without the servo's dead band grows from a 2 cm offset until it is lost; with
    the shipped dead band the same growth stops in a limit cycle of millimetres (the servo sits
    still inside it), which a linear margin does not describe. The shipped controller is stable
    there (and flies it)."""
    import dataclasses

    from tiltrotor.control.design import get_design

    paper = load_controller_config()
    box = round(CONFIG.inner.shaper_box * CONFIG.inner.Ts / paper.inner.Ts)  # the same seconds
    inner = dataclasses.replace(
        CONFIG.inner, bandwidths=paper.inner.bandwidths, Ts=paper.inner.Ts, shaper_box=box
    )
    config = dataclasses.replace(
        CONFIG,
        inner=inner,
        outer=dataclasses.replace(CONFIG.outer, prediction="delay", R=paper.outer.R),
    )
    design = get_design(HW, config)[0]
    point = margins.OperatingPoint("rope x0.5", plant=(("geometry.rope_length", 0.5),))
    lins, _ = margins.linearizations(point, load_scenario(), config, HW, design)
    assert all(lin.spectral_radius() > 1.01 for lin in lins)
    plant = dict(point.plant)
    _, _, completed = _hover_flight(design, 30.0, 0.02, plant=plant, config=config)
    assert not completed
    t, e, completed = _hover_flight(design, 30.0, 0.02, plant=plant, vehicle=HW, config=config)
    assert completed and _peak(t, e, 26.0) < 0.01
    shipped = get_design(HW, CONFIG)[0]
    lins, _ = margins.linearizations(point, load_scenario(), CONFIG, HW, shipped)
    assert all(lin.spectral_radius() < 1 for lin in lins)
    _, _, completed = _hover_flight(shipped, 30.0, 0.02, plant=plant)
    assert completed
