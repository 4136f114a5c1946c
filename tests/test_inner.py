"""Inner loop: relative degree, exact linearization, certified gain, hover acceptance on the full plant."""

import numpy as np
import pytest

from tiltrotor.analysis.hover import hover_run
from tiltrotor.control.inner import InnerController
from tiltrotor.control.inner_model import DECOUPLINGS, compiled_inner, extended_state

T = 0.012


def _random_xbar(rng, trim, decoupling="coupled"):
    x = trim.x.copy()
    x[:10] += rng.uniform(-0.3, 0.3, 10)
    x[10:] += rng.uniform(-1.0, 1.0, 10)
    f = rng.uniform(6, 14, 2)
    df = rng.uniform(-5, 5, 2)
    return x, extended_state(x, f, df, decoupling)


@pytest.mark.parametrize("decoupling", DECOUPLINGS)
def test_relative_degree_four(plant, trim, rng, decoupling):
    lie = compiled_inner(plant.params, decoupling, "lie")
    for _ in range(20):
        x, xb = _random_xbar(rng, trim, decoupling)
        LgLf, delta, _, _ = lie(xb, x[8:10])
        nz = xb.size - 4  # L_g L_f^k h for k = 0, 1, 2 occupy the first 3 blocks of 4 columns
        assert nz in (12, 20)
        assert np.linalg.matrix_rank(delta) == 4
        if decoupling != "reaction":
            assert np.abs(LgLf[:, :12]).max() == 0.0  # L_g L_f^k h = 0 for k = 0, 1, 2
            continue
        # the locked outputs: tau does not reach h nor dh (to round-off); it reaches d2h only
        # through the velocity products of the rates (neglected: about 1e-3 of Delta at 1 rad/s)
        big = np.abs(delta).max()
        assert np.abs(LgLf[:, :8]).max() <= 1e-12 * big
        assert np.abs(LgLf[:, 8:12]).max() <= 3e-3 * big
        x0 = x.copy()
        x0[10:] = 0.0  # at rest the torque's path to d2h vanishes exactly
        xb0 = extended_state(x0, xb[[-4, -2]], xb[[-3, -1]], decoupling)  # same thrust states
        LgLf0, delta0, _, _ = lie(xb0, x0[8:10])
        assert np.abs(LgLf0[:, :12]).max() <= 1e-12 * np.abs(delta0).max()


@pytest.mark.parametrize("decoupling", DECOUPLINGS)
def test_delta_well_conditioned_at_trim(plant, trim, decoupling):
    lie = compiled_inner(plant.params, decoupling, "lie")
    xb = extended_state(trim.x, trim.u[:2], np.zeros(2), decoupling)
    _, delta, _, _ = lie(xb, trim.q[8:10])
    # Equilibrated condition number (the raw one mixes N and N m units).
    d = delta / np.linalg.norm(delta, axis=0)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    assert np.linalg.cond(d) < 100


def test_linearization_gives_fourth_derivative_v(plant, trim, rng):
    """Closing u_bar = Delta^-1 (v - b) on the decoupled model gives d4h/dt4 = v."""
    lie = compiled_inner(plant.params, "coupled", "lie")
    xdot = compiled_inner(plant.params, "coupled", "xdot")
    for _ in range(10):
        x, xb = _random_xbar(rng, trim)
        g = x[8:10]
        _, delta, b, y = lie(xb, g)
        v = rng.uniform(-5, 5, 4)
        ub = np.linalg.solve(delta, v - b)

        # d/dt of L_f^3 h along the closed-loop vector field (u_bar held), by Richardson-
        # extrapolated central differences of the flow x(t) (integrated with RK4 substeps).
        def y3(tau, xb=xb, g=g, ub=ub):
            x_, n = xb.copy(), 4
            dt = tau / n
            for _ in range(n):
                k1 = xdot(x_, g, ub)
                k2 = xdot(x_ + dt / 2 * k1, g, ub)
                k3 = xdot(x_ + dt / 2 * k2, g, ub)
                k4 = xdot(x_ + dt * k3, g, ub)
                x_ = x_ + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return lie(x_, g)[3][12:16]

        def central(h):
            return (y3(h) - y3(-h)) / (2 * h)

        h = 1e-4
        d4 = (4 * central(h / 2) - central(h)) / 3
        np.testing.assert_allclose(d4, v, atol=1e-7 * max(1.0, np.abs(v).max()), rtol=0)


def test_inner_design_certificate(inner_design):
    s = inner_design.summary()
    assert s["certificate_ok"]
    assert s["pole_radius"] < inner_design.lmi.varpi
    assert s["min_pole_real"] > inner_design.lmi.epsilon
    assert s["hinf"] <= s["hinf_bound"] * (1 + 1e-9)
    assert s["h2"] <= s["h2_bound"] * (1 + 1e-9)


STEPS = {
    "z": [(0, 0.5, 1.5, 0.5)],
    "psi": [(3, 0.5, 1.5, np.deg2rad(30))],
    "phi": [(1, 0.5, 1.0, 0.05)],
    "theta": [(2, 0.5, 1.0, 0.05)],
}
STEPS["all"] = [s for v in STEPS.values() for s in v]
BOUNDS = np.array([0.01, 0.005, 0.005, 0.01])


@pytest.mark.parametrize("case", list(STEPS))
def test_hover_steps_on_full_plant(plant, trim, inner_design, case):
    res = hover_run(plant, trim, inner_design, STEPS[case], duration=3.5)
    after = res.t >= 3.0
    err = np.abs(res.y[after] - res.r[after]).max(axis=0)
    assert np.all(err < BOUNDS), (case, err)
    assert res.u[:, :2].min() >= plant.params.thrust_min
    assert res.u[:, :2].max() <= plant.params.thrust_max
    assert np.abs(res.x[:, 6:8] - trim.q[6:8]).max() < 0.3
    assert np.isfinite(res.x).all() and np.isfinite(res.u).all()
    assert res.stats.nonfinite == 0


def test_constant_disturbance_rejected(plant, trim, inner_design):
    res = hover_run(plant, trim, inner_design, [], duration=5.0, d=np.array([0.0, 0.0, -2.0]))
    assert abs(res.y[-1, 0] - res.r[-1, 0]) < 0.01


def test_controller_never_outputs_nonfinite(plant, trim, inner_design):
    ctl = InnerController(plant.params, inner_design)
    ctl.reset(trim.u)
    ref = np.zeros((4, 5))
    ref[:, 0] = trim.q[2:6]
    # A state where the linearization is singular (cos(theta) = 0) still yields finite inputs.
    x = trim.x.copy()
    x[4] = np.pi / 2
    u = ctl.step(x, ref)
    assert np.isfinite(u).all()
    with pytest.raises(ValueError):
        ctl.step(np.full(20, np.nan), ref)


# ("reaction" shares this step's code: its model is tested by the relative degree and against the
# plant's accelerations, and compiling its optimised step would add a minute to the suite)
@pytest.mark.parametrize("decoupling", ["coupled", "literal"])
def test_compiled_step_equals_the_python_oracle(decoupling, plant, trim, inner_design):
    """The one-call inner step against the step written out in Python, over random states and
    references large enough to saturate thrust and torque (and to trip the singular fallback
    near gimbal lock), step after step so that the internal states are compared too."""
    import dataclasses

    from inner_oracle import PythonInnerStep

    from tiltrotor.control.inner import InnerController

    # the session's design read with this decoupling: both steps take the same gain K, and
    # the LMIs (39)-(42) do not read the decoupling (a second solve would give the same K)
    cfg = dataclasses.replace(inner_design.config, decoupling=decoupling)
    design = dataclasses.replace(inner_design, config=cfg)
    ctl, oracle = InnerController(plant.params, design), PythonInnerStep(plant.params, design)
    rng = np.random.default_rng(7)
    ctl.reset(trim.u)
    oracle.reset(trim.u)
    for k in range(400):
        x = trim.x.copy()
        scale = 0.02 if k % 50 < 40 else 0.6  # mostly small errors, bursts of large ones
        x[0:10] += rng.normal(scale=scale, size=10)
        x[10:] += rng.normal(scale=3 * scale, size=10)
        if k == 333:
            x[4] = np.pi / 2 - 1e-9  # gimbal lock: Delta loses rank
        ref = np.zeros((4, 5))
        ref[:, 0] = [0.0, trim.q[3], trim.q[4], 0.0]
        ref += rng.normal(scale=scale, size=(4, 5))
        u, u_ref = ctl.step(x, ref), oracle.step(x, ref)
        scale_u = max(1.0, np.abs(u_ref).max())
        np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-9 * scale_u, err_msg=f"step {k}")
        np.testing.assert_allclose(ctl.ie, oracle.ie, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ctl.f, oracle.f, rtol=0, atol=1e-9)
    st = ctl.stats
    counts = [st.singular_delta, st.nonfinite, st.thrust_saturated, st.torque_saturated]
    assert counts == oracle.counts.tolist()
    assert st.thrust_saturated > 0 and st.torque_saturated > 0  # the limits were exercised


def test_reaction_model_is_the_full_dynamics_with_the_outer_coordinates_frozen(plant, trim, rng):
    """The "reaction" reading keeps the servo torque's reaction on the body that A3 drops:
    with the outer coordinates and tilts at rest (d q2 = 0, d alpha = 0, where its velocity
    products are exact) its accelerations of [z, phi, theta, psi, alpha] are the plant's."""
    xdot = compiled_inner(plant.params, "reaction", "xdot")
    coupled = compiled_inner(plant.params, "coupled", "xdot")
    worst_a3 = 0.0
    for _ in range(10):
        x = trim.x.copy()
        x[:10] += rng.uniform(-0.3, 0.3, 10)
        x[10:] += rng.uniform(-1.0, 1.0, 10)
        x[[10, 11, 16, 17, 18, 19]] = 0.0
        u = np.concatenate([rng.uniform(6, 14, 2), rng.uniform(-0.05, 0.05, 2)])
        ddq = plant.accelerations(x[:10], x[10:], u)
        xb = extended_state(x, u[:2], np.zeros(2), "reaction")
        ub = np.array([0.0, 0.0, u[2], u[3]])
        got = np.asarray(xdot(xb, x[8:10], ub)).ravel()[6:12]
        scale = np.abs(ddq[2:8]).max()
        np.testing.assert_allclose(got, ddq[2:8], rtol=0, atol=1e-10 * scale)
        a3 = np.asarray(coupled(xb, x[8:10], ub)).ravel()[6:12]
        worst_a3 = max(worst_a3, np.abs(a3[2] - ddq[4]) / np.abs(u[2:]).max())
    assert worst_a3 > 100  # what A3 drops: hundreds of rad/s^2 of pitch per N m of servo torque
