"""The state estimator's model, one CasADi source: an extended Kalman filter on the plant's own
Euler-Lagrange model (:mod:`tiltrotor.model.dynamics`), augmented with the IMU biases and an
external force on the vehicle, and the sensors' measurement functions.

Augmented state (:func:`augmented_size`)
----------------------------------------
xe = [x (20): the plant state [q, dq];
      b_g (3): gyro bias [rad/s]; b_a (3): accelerometer bias [m/s^2];
      f (3): external force on the vehicle, inertial frame [N]]     (:data:`NE` = 29)

The biases and the force are random walks; the plant state follows the model with the applied
input held over the step and the force f on the vehicle (none on the load).

**A vehicle with actuator dynamics** (``actuated``: rotor lag, position servos;
:mod:`tiltrotor.model.actuators`) is predicted with its actuated plant model
(:func:`~tiltrotor.model.actuators.actuated_xdot_function`), and the augmented state gains its
rotor thrusts and an offset of each tilt input, xe = [..., f_R, f_L (2) [N], b_R, b_L (2)]
(:data:`ROTOR`, :data:`TILT_OFFSET`, :data:`NE_ACTUATED` = 33); the model's parameters are
then [p (NP), a (NA)] (the packed actuators after the plant's). Its model leaves out the
servo's dead band and encoder step (as :func:`tiltrotor.analysis.steady_state.smooth_vehicle`
does for the settle flights: the filter's Jacobian sees no staircase and no flat band); what
they do is the offset's: the servo stops anywhere within its dead band of the command (and
reads its angle to its encoder's step), so the model's servo tracks the command plus the
offset b, a random walk (the tilt inputs u[2:4] + b; with torque-driven tilts the filter keeps
b at 0). Without it the filter trusted its servo model over the tilt encoders and rejected 78 %
of their readings (the paper square on ``mocap-lab``). The other limits are kept as the plant
has them (the commanded angle clamped to the mount's stops, the demanded rate to the slew, the
torque to the servo's): each is a clip, whose Jacobian beyond the limit is zero in the
saturated direction, as the saturated servo itself. The tilt encoders measure the servo's
output angle, q's alpha.

Measurements (:data:`MEASUREMENTS`)
-----------------------------------
- ``imu``: [gyro (3), accelerometer (3)], the body rate and the specific force at the body
  origin in the body frame plus the biases: omega_B = W(phi, theta) d(phi, theta, psi)/dt,
  f_B = R^T (d2xi/dt2 + [0, 0, g_z]) with d2xi/dt2 from the model (the input of the period
  before, the force estimate). The simulated IMU evaluates the same function on the true state
  with the true forces (:func:`imu_function`; on a vehicle with actuator dynamics its actuated
  model with the true actuators, dead band and encoder included, :func:`imu_actuated_function`).
- ``position``, ``attitude``, ``heading``, ``tilt``, ``load``: coordinates of q, each sampled
  ``tau`` seconds after the state it is fused against (tau in (-Ts, 0]: the step at or after
  its sample, a buffered one for a delayed sample): h = q_I + tau dq_I (exact to O(tau^2));
  angles' innovations are wrapped to (-pi, pi].
- ``velocity``: rates of the position, h = dq_I + tau ddq_I.

The IMU's and the velocity's Jacobian H needs the acceleration's, d(d2xi/dt2)/dxe (3, NE): the
filter keeps it with each step's state, the rows of the model Jacobian its last full prediction
formed (:data:`NJ`; at that step's start, with the input the updates hold too), rather than
differentiating the model again in every update (:data:`_SHARED_J`); h itself is the model's
at the state it updates. The start's J is the prediction's over no time (h = T = 0: the state
and covariance as they are).

Every function is a CasADi Function of numbers only (no Python callbacks), so that the C
generation of the compiled loop can take them as they are: ``tr_ekf_predict``,
``tr_ekf_predict_mean`` and one ``tr_ekf_update_<kind>`` per measurement kind
(:func:`predict_function`, :func:`mean_function`, :func:`update_function`), the actuated
filter's under the same names and signatures. The covariance products are symmetric by construction: each is
computed once per pair (i, j <= i) and mirrored (:func:`_symmetric`), half the code of the full
product and its symmetrisation.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from .actuators import ACTUATOR_LAYOUT, N_ROTOR, NA, NXA, actuated_xdot_function
from .dynamics import ND, NP, NQ, NU, NX, cholesky_solve_columns, symbolic_model
from .kinematics import body_to_inertial, euler_rate_matrix
from .layout import ATTITUDE, GAMMA_1, GAMMA_2, PHI, POSITION, PSI, Q_NAMES, Q_UNITS, THETA, TILT

__all__ = [
    "NE",
    "NE_ACTUATED",
    "ROTOR",
    "TILT_OFFSET",
    "GYRO_BIAS",
    "ACCEL_BIAS",
    "FORCE",
    "AUGMENTED_NAMES",
    "AUGMENTED_UNITS",
    "MEASUREMENTS",
    "Measured",
    "NJ",
    "augmented_size",
    "model_parameter_size",
    "imu_function",
    "imu_actuated_function",
    "predict_function",
    "mean_function",
    "update_function",
    "nees_function",
]

GYRO_BIAS = slice(NX, NX + 3)
ACCEL_BIAS = slice(NX + 3, NX + 6)
FORCE = slice(NX + 6, NX + 9)
NE = FORCE.stop
#: The actuated filter's rotor thrusts [N] (module docstring), after the paper filter's entries.
ROTOR = slice(NE, NE + N_ROTOR)
#: Its offsets of the tilt inputs [rad with position servos] (module docstring).
TILT_OFFSET = slice(ROTOR.stop, ROTOR.stop + 2)
NE_ACTUATED = TILT_OFFSET.stop
#: The acceleration's Jacobian d(d2xi/dt2)/dxe kept with each state: (3, NE), column-major.
NJ = 3 * NE
#: The actuator entries the filter's model leaves out (module docstring): set to 0.
_NOT_SMOOTH = ("resolution", "deadband")
_ACCELERATION = slice(NQ + POSITION.start, NQ + POSITION.stop)  # d2xi/dt2 in the rate
#: The kinds linearised with the kept J: each reading is fused against the step at or after its
#: sample, with that step's input, J's (tiltrotor.sim.estimator). (When the velocity was fused
#: against the step before its sample, with the input after that step, the kept J's was the
#: wrong input: the paper square on mocap-lab with a 20 % heavier body (seed 0) tracked to
#: rms_xy 0.18 m instead of 0.09 m; it differentiated the model itself, a third of the
#: filter's time.)
_SHARED_J = ("imu", "velocity")
_STATE_NAMES = (*Q_NAMES, *(f"d{q}" for q in Q_NAMES))
_STATE_UNITS = (*Q_UNITS, *(f"{u}/s" for u in Q_UNITS))
#: Names and units of the augmented state's entries.
AUGMENTED_NAMES = (
    *_STATE_NAMES,
    "b_gyro_x",
    "b_gyro_y",
    "b_gyro_z",
    "b_accel_x",
    "b_accel_y",
    "b_accel_z",
    "f_x",
    "f_y",
    "f_z",
)
AUGMENTED_UNITS = (*_STATE_UNITS, *("rad/s",) * 3, *("m/s^2",) * 3, *("N",) * 3)


def augmented_size(actuated: bool = False) -> int:
    """The augmented state's size: :data:`NE` (29), or :data:`NE_ACTUATED` (33) with the rotor
    thrusts and tilt input offsets of a vehicle with actuator dynamics."""
    return NE_ACTUATED if actuated else NE


def model_parameter_size(actuated: bool = False) -> int:
    """The size of the model's parameter vector: NP, or NP + NA (the actuators packed after)."""
    return NP + NA if actuated else NP


class Measured:
    """What one measurement kind measures: ``indices`` of q (or of dq for ``order`` 1), the
    ``labels`` and ``units`` of its components, and which of them are angles (wrapped)."""

    def __init__(self, indices, order, labels, units, angles):
        self.indices, self.order = tuple(indices), order
        self.labels, self.units, self.angles = tuple(labels), tuple(units), tuple(angles)

    @property
    def size(self) -> int:
        return len(self.labels)


def _coordinates(part, labels, units, order=0, angle=False) -> Measured:
    indices = tuple(range(NQ))[part] if isinstance(part, slice) else tuple(part)
    return Measured(indices, order, labels, units, [angle] * len(indices))


#: The measurement kinds: name -> what it measures.
MEASUREMENTS = {
    "imu": Measured(
        (),
        None,
        ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"),
        ("rad/s",) * 3 + ("m/s^2",) * 3,
        (False,) * 6,
    ),
    "position": _coordinates(POSITION, ("x", "y", "z"), ("m",) * 3),
    "velocity": _coordinates(POSITION, ("dx", "dy", "dz"), ("m/s",) * 3, order=1),
    "attitude": _coordinates(ATTITUDE, ("phi", "theta", "psi"), ("rad",) * 3, angle=True),
    "heading": _coordinates((PSI,), ("psi",), ("rad",), angle=True),
    "tilt": _coordinates(TILT, ("alpha_R", "alpha_L"), ("rad",) * 2, angle=True),
    "load": _coordinates((GAMMA_1, GAMMA_2), ("gamma_1", "gamma_2"), ("rad",) * 2, angle=True),
}


@cache
def _xdot() -> ca.Function:
    m = symbolic_model()
    return ca.Function("xdot", [m.state, m.u, m.d, m.p], [m.xdot])


@cache
def imu_function() -> ca.Function:
    """``tr_imu(x (20), u (4), d (6), p) -> (gyro (3) [rad/s], specific force (3) [m/s^2])``:
    what an ideal IMU at the body origin measures, in the body frame, with the input u and the
    forces d on the vehicle and the load (inertial, [N]) acting."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    d, p = ca.SX.sym("d", 6), ca.SX.sym("p", NP)
    gyro, accel = _imu(x, u, d, p)
    return ca.Function("tr_imu", [x, u, d, p], [gyro, accel], ["x", "u", "d", "p"], ["w", "f"])


@cache
def imu_actuated_function() -> ca.Function:
    """``tr_imu_act(xa (22), u (4), d (6), p, a (NA)) -> (gyro (3), specific force (3))``: the
    IMU of :func:`imu_function` on a vehicle with actuator dynamics, its acceleration the
    actuated plant's (:func:`~tiltrotor.model.actuators.actuated_xdot_function`) at the
    actuated state xa = [x, f_R, f_L] with the actuators a as they are."""
    xa, u = ca.SX.sym("xa", NXA), ca.SX.sym("u", NU)
    d, p, a = ca.SX.sym("d", ND), ca.SX.sym("p", NP), ca.SX.sym("a", NA)
    acc = actuated_xdot_function()(xa, u, d, p, a)[0][_ACCELERATION]
    gyro, accel = _imu_at(xa[:NX], acc, p)
    return ca.Function(
        "tr_imu_act", [xa, u, d, p, a], [gyro, accel], ["xa", "u", "d", "p", "a"], ["w", "f"]
    )


def _imu(x, u, d, p):
    return _imu_at(x, _xdot()(x, u, d, p)[_ACCELERATION], p)


def _imu_at(x, a, p):
    """The IMU's (gyro, specific force) at the state x (20) with the acceleration a (3)."""
    phi, theta, psi = x[PHI], x[THETA], x[PSI]
    gyro = euler_rate_matrix(phi, theta) @ x[NQ + PHI : NQ + PSI + 1]
    g_z = p[0]  # the first entry of PARAM_LAYOUT
    accel = body_to_inertial(phi, theta, psi).T @ (a + ca.vertcat(0, 0, g_z))
    return gyro, accel


def _smooth(a):
    """The actuator vector (NA,) the filter's model uses: without the servo's dead band and
    encoder step (module docstring)."""
    return ca.vertcat(*(0.0 if k in _NOT_SMOOTH else a[i] for i, k in enumerate(ACTUATOR_LAYOUT)))


def _rate(z, u, p, actuated: bool):
    """dxe/dt at the augmented state z with the input u held: the model's rates of the plant
    state (and, actuated, of the rotor thrusts), none of the biases' and the force's."""
    if not actuated:
        return ca.vertcat(_xdot()(z[:NX], u, _forces(z), p), ca.SX.zeros(NE - NX))
    xa = ca.vertcat(z[:NX], z[ROTOR])
    held = ca.vertcat(u[0:2], u[2:4] + z[TILT_OFFSET])
    xadot = actuated_xdot_function()(xa, held, _forces(z), p[:NP], _smooth(p[NP:]))[0]
    return ca.vertcat(xadot[:NX], ca.SX.zeros(NE - NX), xadot[NX:], ca.SX.zeros(2))


def _acceleration(xe, u, p, actuated: bool = False):
    """d2xi/dt2 (3,) of the model at the augmented state xe with the input u."""
    if not actuated:
        return _xdot()(xe[:NX], u, _forces(xe), p)[_ACCELERATION]
    return _rate(xe, u, p, True)[_ACCELERATION]


def _forces(xe):
    """d (6) of the model from the augmented state: the force estimate on the vehicle."""
    return ca.vertcat(xe[FORCE], ca.SX.zeros(3))


def _rk4(xe, u, p, h, substeps: int, actuated: bool):
    """xe carried over ``substeps`` RK4 steps of h [s] with u held."""
    z = xe
    for _ in range(substeps):
        k1 = _rate(z, u, p, actuated)
        k2 = _rate(z + h / 2 * k1, u, p, actuated)
        k3 = _rate(z + h / 2 * k2, u, p, actuated)
        k4 = _rate(z + h * k3, u, p, actuated)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


@cache
def predict_function(substeps: int, actuated: bool = False) -> ca.Function:
    """``tr_ekf_predict(xe (NE), P (NE, NE), u (4), p, h, q (NE), T) -> (xe', P', J')``: the
    state carried over ``substeps`` RK4 steps of h [s] with u held (this step, t = substeps
    h); its covariance carried over T >= t [s], the steps since it was last predicted so (the
    steps before carried it by their kinematics alone, :func:`mean_function`), through
    G = exp(A T) K(t - T) (the Taylor series of the exponential to the third order, A the
    model's Jacobian at xe; K of :func:`_kinematic`, which undoes the steps before's),
    P' = G P G^T + diag(q) t (q: the white-noise intensities driving each entry,
    [unit^2/s]; the steps before added theirs), on the lower triangle (G P once, then its
    rows against G's); T = t: F P F^T, G = F exactly. The Jacobian
    of the RK4 map itself would be exact but is six times the code (about 700k instructions,
    minutes of C compilation). J' (3, NE) are A's rows of the acceleration, d(d2xi/dt2)/dxe,
    which the updates after it linearise with (module docstring). ``actuated``: the
    actuated filter (NE = :func:`augmented_size`, p of :func:`model_parameter_size`)."""
    ne = augmented_size(actuated)
    xe, P = ca.SX.sym("xe", ne), ca.SX.sym("P", ne, ne)
    u, p = ca.SX.sym("u", NU), ca.SX.sym("p", model_parameter_size(actuated))
    h, q, T = ca.SX.sym("h"), ca.SX.sym("q", ne), ca.SX.sym("T")
    z = _rk4(xe, u, p, h, substeps, actuated)
    A = ca.jacobian(_rate(xe, u, p, actuated), xe)
    AT = A * T
    AT2 = AT @ AT
    F = ca.SX.eye(ne) + AT + AT2 / 2 + AT2 @ AT / 6
    step = substeps * h
    G = F @ _kinematic(ne, step - T)
    GP = G @ P
    Pn = _symmetric(lambda i, j: GP[i, :] @ G[j, :].T + (q[i] * step if i == j else 0), ne)
    return ca.Function(
        "tr_ekf_predict",
        [xe, P, u, p, h, q, T],
        [z, Pn, A[_ACCELERATION, :]],
        ["xe", "P", "u", "p", "h", "q", "T"],
        ["xe_next", "P_next", "J_next"],
    )


def _kinematic(ne: int, t):
    """K(t) (ne, ne): the kinematic part of the transition over t [s], q += t dq (the identity
    but for it; K(a) K(b) = K(a + b), K(-t) its inverse)."""
    K = ca.SX.eye(ne)
    for i in range(NQ):
        K[i, NQ + i] = t
    return K


@cache
def mean_function(substeps: int, actuated: bool = False) -> ca.Function:
    """``tr_ekf_predict_mean(xe (NE), P (NE, NE), u (4), p, h, q (NE)) -> (xe', P')``: the
    state of :func:`predict_function` (a fifth of its code), on the steps between its full
    covariance predictions (the covariance predicted at a lower rate than the mean, as PX4's
    EKF2 does): the covariance carried by the kinematics alone, P' = K P K^T + diag(q) t
    (K = :func:`_kinematic` (t), t = substeps h: the positions' and angles' uncertainty grows
    with their rates', which the fixes between see), the rest of the transition left to the
    next full prediction (which undoes K); J is kept."""
    ne = augmented_size(actuated)
    xe, P = ca.SX.sym("xe", ne), ca.SX.sym("P", ne, ne)
    u, p = ca.SX.sym("u", NU), ca.SX.sym("p", model_parameter_size(actuated))
    h, q = ca.SX.sym("h"), ca.SX.sym("q", ne)
    step = substeps * h
    K = _kinematic(ne, step)
    KP = K @ P
    Pn = _symmetric(lambda i, j: KP[i, :] @ K[j, :].T + (q[i] * step if i == j else 0), ne)
    return ca.Function(
        "tr_ekf_predict_mean",
        [xe, P, u, p, h, q],
        [_rk4(xe, u, p, h, substeps, actuated), Pn],
        ["xe", "P", "u", "p", "h", "q"],
        ["xe_next", "P_next"],
    )


def _symmetric(entry, n: int) -> ca.SX:
    """The symmetric (n, n) matrix with entry(i, j) at (i, j) and (j, i), j <= i: a symmetric
    product computed once per pair (half the code of the full product and its symmetrisation)."""
    lower = [[entry(i, j) for j in range(i + 1)] for i in range(n)]
    return ca.blockcat([[lower[max(i, j)][min(i, j)] for j in range(n)] for i in range(n)])


def _observation(kind: str, xe, a, p, tau):
    """h of a measurement kind (module docstring) at xe with the acceleration d2xi/dt2 = a (3,)."""
    if kind == "imu":
        gyro, accel = _imu_at(xe[:NX], a, p)
        return ca.vertcat(gyro + xe[GYRO_BIAS], accel + xe[ACCEL_BIAS])
    m = MEASUREMENTS[kind]
    idx = list(m.indices)
    if m.order == 0:
        return xe[idx] + tau * xe[[NQ + i for i in idx]]
    return xe[[NQ + i for i in idx]] + tau * a[idx]  # order 1: rates of the position


def _measurement(kind: str, xe, u, p, tau, actuated: bool = False):
    """h(xe) of a measurement kind, the model's acceleration in it."""
    return _observation(kind, xe, _acceleration(xe, u, p, actuated), p, tau)


def _linearized(kind: str, xe, u, p, tau, J, actuated: bool = False):
    """h(xe) and its Jacobian H (m, NE) with the acceleration's Jacobian J (3, NE) given:
    dh/dxe + dh/da J at a = the model's acceleration."""
    a = ca.SX.sym("a", 3)
    h = _observation(kind, xe, a, p, tau)
    H = ca.jacobian(h, xe) + ca.jacobian(h, a) @ J
    acc = _acceleration(xe, u, p, actuated)
    return ca.substitute(h, a, acc), ca.substitute(H, a, acc)


@cache
def update_function(kind: str, actuated: bool = False) -> ca.Function:
    """``tr_ekf_update_<kind>(xe, P, y, r, u, p, tau, J) -> (xe+, P+, nu, nis)``: the update
    with the measurement y of ``kind`` (its size m) and its noise variances r (m,), sampled
    tau [s] after the state xe (the input u (4) held then), linearised with the acceleration's
    Jacobian J (3, NE) (module docstring; unused by the kinds not in :data:`_SHARED_J`): the
    innovation nu = y - h(xe) (angles wrapped), its normalised square nis = nu^T S^-1 nu
    (chi-square with m degrees of freedom for a consistent filter; the caller gates on it and
    keeps xe, P for a rejected one), and the Joseph form (I - K H) P (I - K H)^T + K R K^T
    with K = (S^-1 U)^T, U = H P, expanded as P - K U - (K U)^T + K S K^T = P - K U + E K^T
    (E = K S - U^T) on the lower triangle (tests/test_estimation_algebra.py): half its code,
    exactly symmetric. (The
    shorter P - K U, the same in exact arithmetic, took mocap-lab's NEES inside its 95 %
    bounds from 0.86 to 0.83, seeds 0 and 1.) ``actuated``: the actuated filter's
    (:func:`predict_function`)."""
    m = MEASUREMENTS[kind]
    ne = augmented_size(actuated)
    xe, P = ca.SX.sym("xe", ne), ca.SX.sym("P", ne, ne)
    y, r = ca.SX.sym("y", m.size), ca.SX.sym("r", m.size)
    u, p = ca.SX.sym("u", NU), ca.SX.sym("p", model_parameter_size(actuated))
    tau = ca.SX.sym("tau")
    J = ca.SX.sym("J", 3, ne)
    if kind in _SHARED_J:
        h, H = _linearized(kind, xe, u, p, tau, J, actuated)
    else:
        h = _measurement(kind, xe, u, p, tau, actuated)
        H = ca.jacobian(h, xe)
    nu = y - h
    wrapped = [
        ca.atan2(ca.sin(nu[i]), ca.cos(nu[i])) if a else nu[i] for i, a in enumerate(m.angles)
    ]
    nu = ca.vertcat(*wrapped)
    U = H @ P
    S = U @ H.T + ca.diag(r)
    S = 0.5 * (S + S.T)
    K = cholesky_solve_columns(S, U).T  # (S^-1 H P)^T
    nis = ca.dot(nu, cholesky_solve_columns(S, nu)[:, 0])
    # -K U - (K U)^T + K S K^T = -K U + E K^T, E = K S - U^T (~0: the solve's residual), for
    # any K: Joseph's form exactly, with one product per entry fewer
    E = K @ S - U.T
    Pn = _symmetric(lambda i, j: P[i, j] - K[i, :] @ U[:, j] + E[i, :] @ K[j, :].T, ne)
    return ca.Function(
        f"tr_ekf_update_{kind}",
        [xe, P, y, r, u, p, tau, J],
        [xe + K @ nu, Pn, nu, nis],
        ["xe", "P", "y", "r", "u", "p", "tau", "J"],
        ["xe_next", "P_next", "nu", "nis"],
    )


def nees_function(actuated: bool = False) -> ca.Function:
    """``tr_ekf_nees(xe, P, x) -> nees``: the plant state's normalised estimation error squared
    e^T P_xx^-1 e, e = xe[:20] - x, of the estimate xe (NE) with covariance P (NE, NE) against
    the true state x (20): chi-square with 20 degrees of freedom for a consistent filter (Bar-
    Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001,
    Sec. 5.4.2). Evaluated in flight (the true state is the simulation's, never the filter's),
    as the squared norm of L^-1 e with P_xx = L L^T unrolled (a Cholesky factor: NaN for a
    P_xx that is not positive definite). ``actuated``: over the actuated filter's state."""
    ne = augmented_size(actuated)
    xe, P, x = ca.SX.sym("xe", ne), ca.SX.sym("P", ne, ne), ca.SX.sym("x", NX)
    e = xe[:NX] - x
    return ca.Function(
        "tr_ekf_nees", [xe, P, x], [_whitened_square(P[:NX, :NX], e)], ["xe", "P", "x"], ["nees"]
    )


def _whitened_square(A, b):
    """b^T A^-1 b = |L^-1 b|^2 for symmetric positive definite A = L L^T (n, n) and b (n,):
    the factor's lower triangle and one forward substitution, unrolled."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), ca.SX(0))
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    y = []
    for i in range(n):
        y.append((b[i] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) / L[i][i])
    return sum((v * v for v in y), ca.SX(0))
