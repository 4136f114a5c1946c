"""The named layouts of the package's vectors: one source of every index and slice.

Plant signals (one signature throughout the package, :mod:`tiltrotor.model.dynamics`)
----------------------------------------------------------------------------------
q  = [x, y, z, phi, theta, psi, alpha_R, alpha_L, gamma_1, gamma_2]  (NQ,) [m, rad]
x  = [q, dq]                                                          (NX,) [m, rad, m/s, rad/s]
u  = [f_R, f_L, tau_alpha_R, tau_alpha_L]                             (NU,) [N, N, N m, N m]
d  = [d_x, d_y, d_z, dl_x, dl_y, dl_z]  forces on the vehicle, on the load, in I  (ND,) [N]

A coordinate's index is the same in q and in x (``x[PSI]`` is the yaw); its rate sits NQ
further on in x (:func:`rate`: ``x[rate(PSI)]`` is the yaw rate, ``x[LOAD_RATE]`` the load
angles' rates).

Controller signals
------------------
- the reference (4, 5) of :class:`tiltrotor.interfaces.Reference`: rows x, y, z [m] and psi
  [rad] (``REF_*``), columns the value and its first four time derivatives; the planar
  reference of the outer loop is its rows x, y and columns 0..2, flattened row-major (6,);
- the inner loop's reference (4, 5) (rows the outputs z, phi, theta, psi: ``OUT_*``), flattened
  row-major (20,), its extended state x_bar = [q1, dq1, f_R, df_R, f_L, df_L] and the state it
  keeps between steps, s = [f_R, f_L, df_R, df_L, integrals (4), the input held (4)] (``S_*``);
- the outer loop's error state (10) = [e_x, e_y, gamma_1, gamma_2, their rates, the integrals
  of e_x, e_y] (``E_*``; the first 8 are the outer model's x2 = [q2, dq2]) and its memory
  (``MEM_*``).
"""

from __future__ import annotations

__all__ = [
    "NQ",
    "NX",
    "NU",
    "ND",
    "Q_NAMES",
    "Q_UNITS",
    "U_NAMES",
    "U_UNITS",
    "D_NAMES",
    "X",
    "Y",
    "Z",
    "PHI",
    "THETA",
    "PSI",
    "ALPHA_R",
    "ALPHA_L",
    "GAMMA_1",
    "GAMMA_2",
    "Q_SLICE",
    "DQ_SLICE",
    "POSITION",
    "PLANAR",
    "ATTITUDE",
    "ROLL_PITCH",
    "POSE",
    "TILT",
    "LOAD",
    "INNER_OUTPUTS",
    "INNER_Q",
    "Q1",
    "Q2",
    "rate",
    "VELOCITY",
    "PLANAR_VELOCITY",
    "ATTITUDE_RATE",
    "TILT_RATE",
    "LOAD_RATE",
    "THRUST",
    "TILT_TORQUE",
    "D_VEHICLE",
    "D_LOAD",
    "REF_ROWS",
    "REF_ORDERS",
    "REF_SHAPE",
    "REF_SIZE",
    "REF_ROW_NAMES",
    "REF_X",
    "REF_Y",
    "REF_Z",
    "REF_PSI",
    "REF_PLANAR",
    "REF_POSITION",
    "REF_INNER",
    "REF_IN_Q",
    "PLANAR_ORDERS",
    "PLANAR_SIZE",
    "planar_entries",
    "OUT_Z",
    "OUT_PHI",
    "OUT_THETA",
    "OUT_PSI",
    "OUT_ATTITUDE",
    "OUT_ROLL_PITCH",
    "N_Q1",
    "N_XBAR",
    "NS",
    "S_THRUST",
    "S_THRUST_RATE",
    "S_INTEGRAL",
    "S_INPUT",
    "N_ERROR",
    "E_POSITION",
    "E_LOAD",
    "E_VELOCITY",
    "E_LOAD_RATE",
    "E_INTEGRAL",
    "E_Q2",
    "E_DQ2",
    "MEM_INTEGRAL",
    "MEM_UPSILON",
    "MEM_HAS_UPSILON",
    "MEM_DELTA_UPSILON",
    "MEM_PREDICTION",
    "MEM_DHAT",
    "MEM_NOMINAL",
    "RESPONSE_TAPS_MAX",
    "MEM_HISTORY",
    "MEMORY_SIZE",
]

# ----------------------------------------------------------------------------- plant signals

Q_NAMES = ("x", "y", "z", "phi", "theta", "psi", "alpha_R", "alpha_L", "gamma_1", "gamma_2")
Q_UNITS = ("m", "m", "m", "rad", "rad", "rad", "rad", "rad", "rad", "rad")
U_NAMES = ("f_R", "f_L", "tau_alpha_R", "tau_alpha_L")
U_UNITS = ("N", "N", "N m", "N m")
D_NAMES = ("d_x", "d_y", "d_z", "dl_x", "dl_y", "dl_z")
NQ, NU, ND = len(Q_NAMES), len(U_NAMES), len(D_NAMES)
NX = 2 * NQ

#: Each coordinate's index in q (and in x).
X, Y, Z, PHI, THETA, PSI, ALPHA_R, ALPHA_L, GAMMA_1, GAMMA_2 = range(NQ)
Q_SLICE = slice(0, NQ)  # q in x
DQ_SLICE = slice(NQ, NX)  # dq in x
POSITION = slice(X, Z + 1)  # [x, y, z] of the body [m]
PLANAR = slice(X, Y + 1)  # [x, y]
ATTITUDE = slice(PHI, PSI + 1)  # ZYX Euler angles [phi, theta, psi]
ROLL_PITCH = slice(PHI, THETA + 1)  # [phi, theta]
POSE = slice(X, PSI + 1)  # position and attitude (the columns of a run's reference log)
TILT = slice(ALPHA_R, ALPHA_L + 1)  # rotor tilts [alpha_R, alpha_L]
LOAD = slice(GAMMA_1, GAMMA_2 + 1)  # load angles [gamma_1, gamma_2]
INNER_OUTPUTS = slice(Z, PSI + 1)  # the inner loop's outputs h = [z, phi, theta, psi]
INNER_Q = slice(Z, ALPHA_L + 1)  # q1, the inner model's coordinates
#: q1 = [z, phi, theta, psi, alpha_R, alpha_L] (inner model) and q2 = [x, y, gamma_1,
#: gamma_2] (outer model): the selections I_q1, I_q2 of Sec. 3.
Q1 = tuple(range(NQ))[INNER_Q]
Q2 = (X, Y, GAMMA_1, GAMMA_2)


def rate(part):
    """The rate of a coordinate index or slice of q in x: ``x[rate(PSI)]`` is d psi/dt."""
    if isinstance(part, slice):
        return slice(part.start + NQ, part.stop + NQ)
    if isinstance(part, tuple):
        return tuple(i + NQ for i in part)
    return part + NQ


VELOCITY = rate(POSITION)  # [dx, dy, dz] [m/s]
PLANAR_VELOCITY = rate(PLANAR)
ATTITUDE_RATE = rate(ATTITUDE)
TILT_RATE = rate(TILT)
LOAD_RATE = rate(LOAD)

THRUST = slice(0, 2)  # [f_R, f_L] in u [N]
TILT_TORQUE = slice(2, NU)  # [tau_alpha_R, tau_alpha_L] in u [N m]
D_VEHICLE = slice(0, 3)  # the force on the vehicle in d [N]
D_LOAD = slice(3, ND)  # the force on the load in d [N]

# ------------------------------------------------------------------------------ references

REF_ORDERS = 5  # columns of a reference row: the value and its first four derivatives
REF_X, REF_Y, REF_Z, REF_PSI = range(4)
REF_ROWS = 4
REF_SHAPE = (REF_ROWS, REF_ORDERS)
REF_SIZE = REF_ROWS * REF_ORDERS  # a reference flattened row-major (the inner loop's too)
REF_ROW_NAMES = ("x", "y", "z", "psi")
REF_PLANAR = slice(REF_X, REF_Y + 1)  # the rows the outer loop tracks
REF_POSITION = slice(REF_X, REF_Z + 1)
REF_INNER = slice(REF_Z, REF_PSI + 1)  # the rows the inner loop tracks directly (z, psi)
REF_IN_Q = (X, Y, Z, PSI)  # the coordinate of q each reference row gives
#: The planar reference of the outer loop: rows x, y, columns value, rate, acceleration.
PLANAR_ORDERS = 3
PLANAR_SIZE = (REF_Y + 1) * PLANAR_ORDERS


def planar_entries(order: int) -> list[int]:
    """Where the ``order``-th derivative of x and of y sits in the flattened planar reference
    (:data:`PLANAR_SIZE`,): 0 the positions, 1 the velocities, 2 the accelerations."""
    return [REF_X * PLANAR_ORDERS + order, REF_Y * PLANAR_ORDERS + order]


# ------------------------------------------------------------------------------ inner loop

OUT_Z, OUT_PHI, OUT_THETA, OUT_PSI = range(4)  # the outputs h: rows of the inner reference
OUT_ATTITUDE = slice(OUT_PHI, OUT_PSI + 1)
OUT_ROLL_PITCH = slice(OUT_PHI, OUT_THETA + 1)  # the rows the attitude shaper gives
N_Q1 = len(Q1)
N_XBAR = 2 * N_Q1 + 4  # x_bar = [q1, dq1, f_R, df_R, f_L, df_L]
S_THRUST = slice(0, 2)  # the thrust states [f_R, f_L] [N]
S_THRUST_RATE = slice(2, 4)  # their rates [N/s]
S_INTEGRAL = slice(4, 8)  # the integrals of the output errors (z, phi, theta, psi)
S_INPUT = slice(8, 8 + NU)  # the input held since the last step
NS = S_INPUT.stop

# ------------------------------------------------------------------------------ outer loop

E_POSITION = slice(0, 2)  # heading-frame planar position error [m]
E_LOAD = slice(2, 4)  # load angles (at the trim attitude) minus their reference [rad]
E_VELOCITY = slice(4, 6)  # heading-frame planar velocity error [m/s]
E_LOAD_RATE = slice(6, 8)  # the load angles' rates [rad/s]
E_INTEGRAL = slice(8, 10)  # the integrals of the planar position error [m s]
E_Q2 = slice(E_POSITION.start, E_LOAD.stop)  # the outer model's q2 part
E_DQ2 = slice(E_VELOCITY.start, E_LOAD_RATE.stop)  # and its rates
N_ERROR = E_INTEGRAL.stop
#: The outer loop's memory between steps (``mem`` of ``tr_outer_pre``).
MEM_INTEGRAL = slice(0, 2)  # the inertial integral of the planar error [m s]
MEM_UPSILON = slice(2, 4)  # the inertial Upsilon in flight [N]
MEM_HAS_UPSILON = 4  # 1 once a command is in flight
MEM_DELTA_UPSILON = slice(5, 7)  # the previous Delta Upsilon, heading frame [N]
MEM_PREDICTION = slice(7, 7 + N_ERROR)  # the previous step's prediction of the error now
MEM_DHAT = slice(MEM_PREDICTION.stop, MEM_PREDICTION.stop + 2)  # disturbance estimate [N]
# the stochastic tube's nominal state for now (issue 34), its planar pairs inertial
MEM_NOMINAL = slice(MEM_DHAT.stop, MEM_DHAT.stop + N_ERROR)
#: The most outer periods of attitude response the outer model may carry (``outer.prediction =
#: "response"``, issue 31: the measured responses last 5 periods).
RESPONSE_TAPS_MAX = 8
# the inertial Upsilon of the steps before the one in flight, newest first [N] (pairs): the
# command history of the response model (n taps use the first n - 2 pairs)
MEM_HISTORY = slice(MEM_NOMINAL.stop, MEM_NOMINAL.stop + 2 * (RESPONSE_TAPS_MAX - 2))
MEMORY_SIZE = MEM_HISTORY.stop
