"""Margins of the linearised cascade (issue 20): the lifted disk margin and the delay sweep
against python-control on a loop that is time invariant; the held nose-axis push the yaw
bandwidth fixed; measurement delays of several steps in both loops."""

import copy
import dataclasses
import math

import control
import numpy as np
import pytest

from tiltrotor._config import from_table
from tiltrotor.analysis.margins import LinearCascade, OperatingPoint, linearize, margins_at
from tiltrotor.control.design import get_design
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.sim import load_scenario, run_closed_loop
from tiltrotor.sim.closed_loop import IncompleteRun


@pytest.fixture(scope="module")
def hover_lin(design):
    lin, facts = linearize(
        OperatingPoint("hover"), load_scenario(), design.config, design.params, design
    )
    assert not facts["lost"] and not facts["constraints_active"]
    return lin


def _inner_only(lin: LinearCascade) -> LinearCascade:
    """The inner loop alone: the outer loop frozen (no feedback), every step alike (LTI). The
    horizontal position is then free (a double integrator at z = 1); a little damping on it
    makes the closed loop asymptotically stable, as a margin needs."""
    z = np.zeros_like
    Ac = lin.Ac.copy()
    for i in (0, 1):
        Ac[i, i] -= 0.5
        Ac[10 + i, 10 + i] -= 1.0
    return dataclasses.replace(lin, Ac=Ac, Ox=z(lin.Ox), Ou=z(lin.Ou), Oo=z(lin.Oo), ratio=1)


def _siso_loop(lin: LinearCascade, channel: int) -> control.StateSpace:
    """L = -G of the loop broken at one plant input (negative-feedback convention)."""
    Phi, Gam, Psi, D = lin.lifted_loop((channel,))
    return control.ss(Phi, Gam, -Psi, -D, dt=lin.Ts)


@pytest.mark.parametrize("channel", [0, 2])
def test_disk_margin_equals_python_control_on_a_time_invariant_loop(hover_lin, channel):
    lin = _inner_only(hover_lin)
    assert lin.spectral_radius() < 1
    ours = lin.disk_margin((channel,), n_freq=2000)
    omega = np.linspace(1e-3, math.pi / lin.Ts, 4000)
    dm, dgm, dpm = control.disk_margins(_siso_loop(lin, channel), omega, skew=0.0)
    assert ours["alpha"] == pytest.approx(float(dm), rel=2e-3)
    assert ours["phase_deg"] == pytest.approx(float(dpm), rel=2e-3)


@pytest.mark.parametrize("channel", [2, 3])
def test_delay_sweep_agrees_with_the_phase_margin(hover_lin, channel):
    """The first integer delay that destabilises the closed loop (eigenvalue sweep) is the one
    the frequency response predicts: ceil(PM / (w_c T)) over every gain crossover."""
    lin = _inner_only(hover_lin)
    L = _siso_loop(lin, channel)
    _, pm, _, _, wc, _ = control.stability_margins(L, returnall=True, method="frd")
    pm, wc = np.atleast_1d(pm), np.atleast_1d(wc)
    keep = np.isfinite(pm) & (wc > 0)
    # delay margin [s] from the Bode plot: the phase lag that brings a crossover onto -180 deg
    tau = np.min(np.radians(np.mod(pm[keep], 360.0)) / wc[keep])
    m_pred = math.floor(tau / lin.Ts) + 1  # the first whole number of steps beyond it
    for m in range(1, m_pred):
        assert lin.spectral_radius(input_delay=(channel, m * lin.Ts)) < 1
    assert lin.spectral_radius(input_delay=(channel, m_pred * lin.Ts)) >= 1
    # the continuous sweep brackets it too
    dm = lin.delay_margin(channel, step=0.001)
    assert (m_pred - 1) * lin.Ts <= dm <= m_pred * lin.Ts + 1e-3


def test_the_disk_curve_is_the_margin_at_every_frequency(hover_lin):
    """The curve the margins figure draws: the disk size at each frequency of the grid, whose
    minimum is the loop's margin, at the frequency reported, and whose gain conversion is the
    margins' own."""
    from tiltrotor.analysis.lifted import DISK_FREQUENCIES, disk_frequencies
    from tiltrotor.plots.margin_figures import disk_gain_db

    m = hover_lin.disk_margin((2,))
    curve = np.array(m["curve"])
    w = disk_frequencies(hover_lin.ratio * hover_lin.Ts)
    assert curve.shape == w.shape == (DISK_FREQUENCIES,) and np.all(np.diff(w) >= 0)
    assert curve.min() == m["alpha"] and w[int(np.argmin(curve))] == pytest.approx(m["frequency"])
    assert disk_gain_db(m["alpha"]) == pytest.approx(m["gain_db"], rel=1e-12)
    assert disk_gain_db([0.0, 2.0]).tolist() == [0.0, math.inf]


def test_gain_margin_of_the_disk_is_respected_by_a_real_gain(hover_lin):
    """The disk margin guarantees stability for every gain inside it (a property of any disk
    margin): checked on the lifted periodic loop with a real gain on one channel."""
    m = hover_lin.disk_margin((2,))
    a = m["alpha"] / 2
    for k in ((1 - a) / (1 + a) * 1.01, (1 + a) / (1 - a) * 0.99):
        assert hover_lin.spectral_radius(input_gain=(2, k)) < 1


def test_held_nose_axis_push_is_stable_and_flies(design):
    """Issue 20: with the yaw at 4 rad/s a held 4 N push along the nose was lost (a 1.15 Hz
    mode of yaw, roll and lateral load swing); the shipped design is stable there and flies a
    minute."""
    lin, facts = linearize(
        OperatingPoint("held +x", force=(4.0, 0.0, 0.0)),
        load_scenario(),
        design.config,
        design.params,
        design,
    )
    assert not facts["lost"]
    assert facts["theta"] < -0.1  # the body leans into the push
    # 1.13 with the 4 rad/s yaw; the slowest mode now is the disturbance estimate's own pole
    # 1 - disturbance_gain (0.97), the loop's without it 0.939
    assert lin.spectral_radius() < 1 - design.config.outer.disturbance_gain + 1e-4
    from tiltrotor.analysis.envelope import margin_cases, run_case

    for case in margin_cases(load_scenario(), quick=True):
        if case.kind == "held":
            row = run_case(case, design.config, design.params, design)
            assert row["recovered"], row


def test_margins_report_the_unstable_loop_as_zero(hover_lin):
    unstable = dataclasses.replace(hover_lin, Jx=hover_lin.Jx * 3.0)
    m = margins_at(unstable)
    assert not m["stable"] and m["sensor_delay_margin"] == 0.0


@pytest.mark.parametrize("steps", [2, 3])
def test_loops_agree_with_a_multi_step_delay(steps):
    sc = load_scenario("paper").shortened(2.0)
    noise = {"type": "noise", "position": 0.002, "rate": 0.01, "delay_steps": steps}
    data = sc.to_dict()
    data["disturbance"] = list(data["disturbance"]) + [noise]
    from tiltrotor._config import from_table
    from tiltrotor.scenario.scenario import Scenario
    from tiltrotor.sim.closed_loop import IncompleteRun

    sc = from_table(Scenario, data)
    out = []
    for loop in ("compiled", "python"):
        try:
            r = run_closed_loop(sc, loop=loop)
        except IncompleteRun as exc:  # a delay the cascade cannot take: the same loss
            r = exc.results
        out.append(r)
    a, b = (r.dataset.x.values for r in out)
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert out[0].meta["loop"] == "compiled"


def test_sensor_delays_by_whole_steps():
    from tiltrotor.scenario.scenario import Noise
    from tiltrotor.sim.closed_loop import Sensor as _Sensor

    s = _Sensor([Noise(delay_steps=3)], np.random.SeedSequence(0).spawn(1))
    xs = [np.full(20, float(k)) for k in range(6)]
    seen = [s(x)[0] for x in xs]
    assert seen == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0]  # the first one until three are older


def test_the_disturbance_estimate_is_loop_state_and_its_fast_gain_is_unstable(design):
    """The offset-free estimate's memory (the last prediction and d_hat) enters the linearised
    loop when it acts (18 outer states, 6 without it), and the linear analysis and the flight
    agree on where it stops working: the shipped gain is stable at hover and holds a 3 N push,
    0.3 is unstable (rho > 1) and the same push is lost."""
    cfg0 = design.config

    def with_gain(g):
        return dataclasses.replace(cfg0, outer=dataclasses.replace(cfg0.outer, disturbance_gain=g))

    rho, status = {}, {}
    data = copy.deepcopy(load_scenario().to_dict())
    data.update(
        trajectory={"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.3},
        disturbance=[{"type": "step", "channel": "y", "start": 2.0, "amplitude": 3.0}],
        initial={"position": [0.0, 0.0, 0.0], "load_angles": [0.0, 0.0]},
        simulation={"duration": 12.0, "plant_dt": 0.003, "seed": 7},
    )
    push = from_table(Scenario, data)
    for g in (0.0, cfg0.outer.disturbance_gain, 0.3):
        cfg = with_gain(g)
        d = get_design(design.params, cfg)[0]
        lin, _ = linearize(OperatingPoint("hover"), load_scenario(), cfg, design.params, d)
        assert lin.n_o == (18 if g > 0 else 6)
        rho[g] = lin.spectral_radius()
        try:
            status[g] = run_closed_loop(push, cfg).meta["status"]
        except IncompleteRun as exc:
            status[g] = exc.results.meta["status"]
    assert cfg0.outer.disturbance_gain > 0
    g = cfg0.outer.disturbance_gain
    assert rho[0.0] < 0.97 and rho[g] < 0.99
    assert rho[g] >= 1 - g - 1e-3  # the estimate's own pole 1 - L is a mode of the loop
    assert rho[0.3] > 1.0
    assert status[0.0] == status[cfg0.outer.disturbance_gain] == "completed"
    assert status[0.3] == "diverged"


def test_margins_and_the_envelope_hold_one_force_case():
    """The held 4 N case is one definition: every held point of the margins is an envelope
    case of the same name, with the same steps (start, ramp, amplitude per axis)."""
    from tiltrotor.analysis.envelope import HELD, margin_cases
    from tiltrotor.analysis.margins import operating_points

    envelope = {c.name: c.scenario for c in margin_cases(load_scenario()) if c.kind == "held"}
    held = [p for p in operating_points() if any(p.force) and p.yaw == 0.0]
    assert len(held) == 6
    for p in held:
        steps = envelope[p.name].disturbance
        assert {(s.start, s.ramp) for s in steps} == {(HELD.start, HELD.ramp)}
        force = np.zeros(3)
        for s in steps:
            force["xyz".index(s.channel)] += s.amplitude
        np.testing.assert_array_equal(force, p.force)
        assert math.isclose(np.linalg.norm(force), HELD.magnitude)
        assert envelope[p.name].simulation.duration == HELD.duration


def test_the_frequency_response_at_once_equals_one_solve_per_frequency():
    """The Schur back substitution over all frequencies (analysis/lifted.py) against a dense
    solve at each, on a random system with an eigenvalue near the circle."""
    from tiltrotor.analysis.lifted import frequency_response

    rng = np.random.default_rng(3)
    N, m, p = 30, 3, 2
    Phi = rng.normal(size=(N, N)) / np.sqrt(N)
    Phi[0, 0] = 0.999 * np.abs(np.linalg.eigvals(Phi)).max() + 1.0  # a pole outside too
    Gam, Psi, D = rng.normal(size=(N, m)), rng.normal(size=(p, N)), rng.normal(size=(p, m))
    z = np.exp(1j * np.linspace(1e-3, math.pi, 37))
    G = frequency_response(Phi, Gam, Psi, D, z)
    assert G.shape == (37, p, m)
    for f, zf in enumerate(z):
        dense = Psi @ np.linalg.solve(zf * np.eye(N) - Phi, Gam) + D
        np.testing.assert_allclose(G[f], dense, rtol=1e-10, atol=1e-12)


def test_the_sensitivity_peak_is_that_of_dense_inverses_where_those_are_well_posed(hover_lin):
    """S from the closed loop's realization equals inv(I - G) frequency by frequency; with all
    four inputs opened, above 0.05 rad (where I - G is well conditioned; below, the open loop's
    integrators make it singular to working precision, issue 33)."""
    from tiltrotor.analysis.lifted import sensitivity_peak

    for breaks, low in (((2,), 0.0), ((0, 1, 2, 3), 0.05)):
        Phi, Gam, Psi, D = hover_lin.lifted_loop(breaks)
        thetas = np.linspace(max(low, 1e-3), math.pi, 21)
        ours, at = sensitivity_peak(Phi, Gam, Psi, D, thetas)
        eye = np.eye(D.shape[0])
        dense = []
        for th in thetas:
            G = Psi @ np.linalg.solve(np.exp(1j * th) * np.eye(Phi.shape[0]) - Phi, Gam) + D
            M = np.linalg.inv(eye - G) - 0.5 * eye
            dense.append(np.abs(np.linalg.eigvals(M)).max())
        assert ours == pytest.approx(max(dense), rel=1e-9)
        assert at == int(np.argmax(dense))


def test_the_cruise_reference_looks_up_its_steps_bit_for_bit():
    """The operating points' cruise reference: its precomputed steps are what it computes at
    those times, and any other time is computed."""
    from tiltrotor.analysis.steady_state import Cruise

    ref = Cruise((0.6, -0.8), 0.3, 24.0, 0.012)
    times = [k * 0.012 for k in (0, 1, 250, 2000)] + [0.0071, 5.5, 30.0]
    for t in times:
        np.testing.assert_array_equal(ref(t), ref.sample([t])[0])
    assert ref(5.5)[0, 1] > 0 and ref(5.5)[1, 1] < 0  # moving along +x, -y
    np.testing.assert_array_equal(ref(0.0)[2:, 0], [1.0, 0.3])


def test_every_point_is_computed_once_in_order(monkeypatch):
    """run_margins: every point once, in the order of operating_points (the point's own
    computation stubbed)."""
    from tiltrotor.analysis import margins

    def point(p, *job):
        return {"point": {"name": p.name}, "meets_targets": True}

    monkeypatch.setattr(margins, "_point_margins", point)
    names = [p.name for p in margins.operating_points()]
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.model.params import load_parameters

    res = margins.run_margins(None, load_controller_config(), load_parameters(), None)
    assert [r["point"]["name"] for r in res["points"]] == names
    assert res["all_meet_targets"]
