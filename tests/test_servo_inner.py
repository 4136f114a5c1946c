"""Inner loop for position servos (issue 31, item 2, prototype): the actuated error model, the
certified gain, the locked outputs against an independent servo plant, and the sampled loop's
stability under a sensor delay on that plant."""

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.signal import cont2discrete

from tiltrotor.control.lmi import pid_chain_error_model
from tiltrotor.control.lmi.actuated import actuated_chain_error_model, design_actuated_inner
from tiltrotor.control.servo_inner_model import ServoActuatorModel, ServoInnerModel
from tiltrotor.model.dynamics import pack_parameters, symbolic_model

T = 0.012  # inner period [s] (params/controller.toml)
# The hardware vehicle of issue 31: a Dynamixel-class first-order servo of 50 ms with a 5 ms
# velocity loop (kp = 1/0.05, kv = 1/0.005 [1/s]); rotors 30 ms up, 50 ms down.
SERVO_KP, SERVO_KV = 20.0, 200.0
ROTOR_UP, ROTOR_DOWN = 0.03, 0.05
ROTOR_MODEL = 0.04  # [s] the controller's one time constant between the two
# The shipped inner tuning (params/controller.toml) with the pole region (41) opened below the
# servo's own fast pole (s^2 + kv s + kv kp: -177.5 rad/s, z = exp(-177.5 T) = 0.12)
BANDWIDTHS, WEIGHTS, RHO, EPSILON = (4.0, 20.0, 20.0, 8.0), (1.0, 4.0, 8.0, 8.0, 4.0), 9.0, 0.05
VARPI = float(np.exp(-T * 1.0))
KEEP = [i for i in range(22) if i not in (0, 1, 10, 11)]  # x, y, dx, dy: not fed back


@pytest.fixture(scope="module")
def model(plant):
    return ServoInnerModel(plant.params, ServoActuatorModel(SERVO_KP, SERVO_KV, ROTOR_MODEL))


@pytest.fixture(scope="module")
def gain(model):
    return design_actuated_inner(
        model.natural_dynamics(), T, BANDWIDTHS, WEIGHTS, RHO, EPSILON, VARPI
    )


def test_actuated_model_without_actuators_is_the_chain():
    A, Bu, Bpi = actuated_chain_error_model(np.zeros((4, 5)), T)
    A0, Bu0, Bpi0 = pid_chain_error_model(4, 4, T)
    for a, b in ((A, A0), (Bu, Bu0), (Bpi, Bpi0)):
        assert np.allclose(a, b, rtol=0, atol=1e-15)


def test_actuated_model_is_the_exact_zero_order_hold(rng):
    lam = rng.uniform(-50, 0, (2, 4))
    A, Bu, Bpi = actuated_chain_error_model(lam, T)
    for j in range(2):  # one chain at a time against scipy's ZOH
        a = np.diag(np.ones(3), 1)
        a[3] = lam[j]
        b = np.array([[0.0], [0.0], [0.0], [1.0]])
        Ad, Bd, *_ = cont2discrete((a, b, np.eye(4), np.zeros((4, 1))), T, method="zoh")
        s = slice(4 * j, 4 * j + 4)
        assert np.allclose(A[s, s], Ad, atol=1e-12)
        assert np.allclose(Bu[s, j], Bd.ravel(), atol=1e-12)
    assert np.array_equal(Bu, Bpi)
    assert np.abs(A[0:4, 4:8]).max() == 0.0  # chains stay decoupled


def test_gain_certified_and_keeps_the_actuators(gain, model):
    d = gain.lmi
    assert d.certificate_ok
    lam = model.natural_dynamics()
    for j in range(4):
        s = slice(5 * j, 5 * j + 5)
        assert np.allclose(gain.K[j, s] - gain.K_c[j, s], lam[j], rtol=0, atol=1e-12)
    A, Bu, _ = actuated_chain_error_model(lam, T)
    z = np.linalg.eigvals(A + Bu @ gain.K_c)
    assert np.abs(z).max() < VARPI and z.real.min() > EPSILON
    # the servo's own fast mode is kept, not moved against the actuator
    assert z.real.min() < 0.5


def _servo_plant(params, rotor_tau):
    """An independent servo plant: the servo torque realising a_d = kv (kp (alpha_c - alpha) -
    alpha') through M^-1 (the spec's route), rotor lag; state [q, dq, f] (22), input [f_c,
    alpha_c]."""
    m = symbolic_model()
    X = ca.SX.sym("X", 22)
    uc = ca.SX.sym("uc", 4)
    q, dq, f = X[0:10], X[10:20], X[20:22]
    sub = ca.vertcat(m.q, m.dq, m.u, m.d, m.p)
    val = ca.vertcat(q, dq, f, 0, 0, ca.SX.zeros(6), ca.DM(pack_parameters(params)))
    M = ca.substitute(m.M, sub, val)
    rhs0 = ca.substitute(m.rhs, sub, val)
    E = ca.DM.zeros(10, 2)
    E[6, 0] = E[7, 1] = 1
    MinvE = ca.solve(M, E)
    acc0 = ca.solve(M, rhs0)
    a_d = SERVO_KV * (SERVO_KP * (uc[2:4] - q[6:8]) - dq[6:8])
    tau = ca.solve(MinvE[6:8, :], a_d - acc0[6:8])
    Xdot = ca.vertcat(dq, acc0 + MinvE @ tau, (uc[0:2] - f) / rotor_tau)
    # the locked outputs' C from the inverse inertia (the "reaction" reading's formula)
    C = -MinvE[2:6, :] @ ca.inv(MinvE[6:8, :])
    outs = [Xdot, ca.jacobian(Xdot, X), ca.jacobian(Xdot, uc), C]
    return ca.Function("servo_plant", [X, uc], outs)


def _xbar(x, f):
    q1 = [2, 3, 4, 5, 6, 7]
    return np.concatenate([x[q1], x[[10 + i for i in q1]], f, f])


def test_locked_outputs_do_not_feel_the_servo(plant, trim, model, rng):
    """h'' from the plant's full dynamics (any servo command) equals L_f^2 h of the model: the
    reaction of the servo torque on the body cancels from the locked outputs."""
    fx = _servo_plant(plant.params, ROTOR_MODEL)
    lie = model.lie_function()
    for _ in range(5):
        x = trim.x.copy()
        x[2:8] += rng.uniform(-0.2, 0.2, 6)
        x[8:10] += rng.uniform(-0.3, 0.3, 2)
        x[12:16] = rng.uniform(-1, 1, 4)  # z and attitude rates (the model's A3: d alpha = 0)
        f = rng.uniform(8, 12, 2)
        xb = _xbar(x, f)
        _, _, _, y = lie(xb, x[8:10])
        d2h = []
        for _ in range(2):
            alpha_c = trim.q[6:8] + rng.uniform(-0.3, 0.3, 2)
            out = fx(np.concatenate([x, f]), np.concatenate([f, alpha_c]))
            xd, C = np.array(out[0]).ravel(), np.array(out[3])
            d2h.append(xd[12:16] + C @ xd[16:18])
        assert np.allclose(d2h[0], d2h[1], atol=1e-9)  # no servo command in h''
        assert np.allclose(np.array(y).ravel()[8:12], d2h[0], atol=1e-9)


def test_relative_degree_four_at_rest(plant, trim, model):
    xb = _xbar(trim.x, trim.u[0:2])
    LgLf, delta, _, _ = model.lie_function()(xb, trim.q[8:10])
    delta = np.array(delta)
    assert np.abs(np.array(LgLf)[:, :12]).max() <= 1e-12 * np.abs(delta).max()
    # inputs of different units (N/s and rad): equilibrate the columns before the condition
    delta_n = delta / np.linalg.norm(delta, axis=0)
    assert np.linalg.cond(delta_n) < 1e2


def _inner_loop(plant, trim, model, gain, rotor_tau):
    """The sampled inner loop linearised at the hover trim on the independent servo plant:
    (Ad, Bd) of the plant (kept states), the controller's Jacobians, the fixed point."""
    F = model.controller_function()
    x = trim.x
    s = model.steady_state(trim.u[0:2], trim.q[6:8])
    p = plant.params
    c = [T, p.thrust_min, p.thrust_max, -np.pi / 3, np.pi / 3, 1e-6, 1e-3]  # stops at +-60 deg
    ref = np.zeros(20)
    y = np.array(model.lie_function()(_xbar(x, trim.u[0:2]), trim.q[8:10])[3]).ravel()
    ref[0::5] = y[0:4]  # r = h: the fixed point with the integrals at zero
    xs, ss = ca.SX.sym("x", 20), ca.SX.sym("s", 12)
    u, sn, _ = F(xs, ref, ss, ca.DM(gain.K), c)
    out = ca.vertcat(u, sn)
    J = ca.Function("J", [xs, ss], [out, ca.jacobian(out, xs), ca.jacobian(out, ss)])
    o, Jx, Js = (np.array(v) for v in J(x, s))
    fx = _servo_plant(plant.params, rotor_tau)
    X0 = np.concatenate([x, trim.u[0:2]])
    u0 = np.concatenate([trim.u[0:2], trim.q[6:8]])
    xdot, A, B, _ = (np.array(v) for v in fx(X0, u0))
    assert np.abs(xdot).max() < 1e-8 and np.allclose(o.ravel(), np.concatenate([u0, s]))
    A, B = A[np.ix_(KEEP, KEEP)], B[KEEP]
    n = len(KEEP)
    E = sla.expm(np.block([[A, B], [np.zeros((4, n + 4))]]) * T)
    return E[:n, :n], E[:n, n:], Jx, Js


def _closed_loop_radius(Ad, Bd, Jx, Js, delay_steps):
    """Spectral radius with every measurement ``delay_steps`` inner steps old."""
    n, ns = Ad.shape[0], Js.shape[1]
    meas = np.zeros((20, n))
    for j in range(20):
        if j in KEEP:
            meas[j, KEEP.index(j)] = 1.0
    N = n + ns + n * delay_steps
    A = np.zeros((N, N))
    oy = n + ns + n * (delay_steps - 1) if delay_steps else 0
    Y = np.zeros((20, N))
    Y[:, oy : oy + n] = meas
    U = Jx[0:4] @ Y
    U[:, n : n + ns] += Js[0:4]
    A[0:n, 0:n] = Ad
    A[0:n] += Bd @ U
    A[n : n + ns] = Jx[4:] @ Y
    A[n : n + ns, n : n + ns] += Js[4:]
    for i in range(delay_steps):  # the buffer: slot 0 <- x_k, slot i <- slot i - 1
        src = slice(0, n) if i == 0 else slice(n + ns + n * (i - 1), n + ns + n * i)
        A[n + ns + n * i : n + ns + n * (i + 1), src] = np.eye(n)
    return float(np.abs(np.linalg.eigvals(A)).max())


# (rotor lag [s], delay steps that must fly, that must not): the research analysis' fractional
# margins are 32.5 ms (30 ms rotors) and 23.8 ms (50 ms rotors), 12 ms per step
@pytest.mark.parametrize("rotor_tau, stable, unstable", [(ROTOR_UP, 2, 3), (ROTOR_DOWN, 1, 3)])
def test_inner_loop_sensor_delay_margin(plant, trim, model, gain, rotor_tau, stable, unstable):
    """The inner loop alone on the independent plant, every measurement delayed by whole inner
    steps: stable up to the margin, unstable past it (the check can fail both ways)."""
    Ad, Bd, Jx, Js = _inner_loop(plant, trim, model, gain, rotor_tau)
    assert _closed_loop_radius(Ad, Bd, Jx, Js, 0) < 1.0
    assert _closed_loop_radius(Ad, Bd, Jx, Js, stable) < 1.0
    assert _closed_loop_radius(Ad, Bd, Jx, Js, unstable) > 1.0


def test_chain_design_fails_on_the_servo(plant, trim, model):
    """The paper's chain model (the servo inverted, K on e'''' = v) is the wrong sampled model:
    with the same weights its loop does not survive even one step of delay on this plant."""
    chain = design_actuated_inner(np.zeros((4, 5)), T, BANDWIDTHS, WEIGHTS, RHO, 0.5, VARPI)
    Ad, Bd, Jx, Js = _inner_loop(plant, trim, model, chain, ROTOR_DOWN)
    assert _closed_loop_radius(Ad, Bd, Jx, Js, 1) > 1.0
