"""Integrate the plant over one control interval with zero-order-hold inputs.

The fixed-step RK4 integrator fuses all substeps of an interval into one compiled C function (one
call from Python per interval). The adaptive option (scipy DOP853, tight tolerances) is a slower
reference for accuracy checks.
"""

from __future__ import annotations

import functools
from functools import cache

import casadi as ca
import numpy as np

from ..build.compiler import compile_native, compile_repeated
from .dynamics import ND, NP, NU, NX, symbolic_model

__all__ = ["PlantSimulator", "SimulationError", "rk4_interval_function", "MAX_SUBSTEPS"]

#: Most RK4 steps in one interval: the symbolic interval function unrolls them, so it grows with
#: the count (compiled unrolled, 120,000 steps of 0.1 us in 12 ms once made 23 MB of C and
#: minutes of gcc; the compiled one is now a loop over one step's object, build.compiler).
MAX_SUBSTEPS = 400


class SimulationError(FloatingPointError):
    """The state or an input became NaN/Inf; the simulation stops instead of running on."""


@cache
def _xdot_function() -> ca.Function:
    m = symbolic_model()
    return ca.Function(
        "plant_xdot", [m.state, m.u, m.d, m.p], [m.xdot], ["x", "u", "d", "p"], ["xdot"]
    )


@functools.cache
def plant_step_functions() -> tuple[ca.Function, ca.Function]:
    """``tr_plant_rk4(x, u, d, p, h)``, one RK4 step of h [s], and ``tr_load_velocity(q, dq,
    p)``, the load's inertial velocity, under the names every C library gives them: the
    compiled loop's plant and the controller's delay predictor compile the same file."""
    from .dynamics import load_velocity_function

    step = rk4_interval_function(1)
    ins = [ca.MX.sym(step.name_in(i), *step.size_in(i)) for i in range(step.n_in())]
    rk4 = ca.Function("tr_plant_rk4", ins, step.call(ins), step.name_in(), step.name_out())
    lv = load_velocity_function()
    ins = [ca.MX.sym(lv.name_in(i), *lv.size_in(i)) for i in range(lv.n_in())]
    vel = ca.Function("tr_load_velocity", ins, lv.call(ins))
    return rk4, vel


@cache
def _rk4_step() -> ca.Function:
    """``plant_rk4_step(x, u, d, p, h) -> x(t + h)``: one RK4 step with ZOH u, d (SX)."""
    f = _xdot_function()
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    d = ca.SX.sym("d", ND)
    p = ca.SX.sym("p", NP)
    h = ca.SX.sym("h")
    k1 = f(x, u, d, p)
    k2 = f(x + h / 2 * k1, u, d, p)
    k3 = f(x + h / 2 * k2, u, d, p)
    k4 = f(x + h * k3, u, d, p)
    return ca.Function("plant_rk4_step", [x, u, d, p, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


def rk4_interval_function(n_sub: int) -> ca.Function:
    """Symbolic function ``(x, u, d, p, h) -> x(t + n_sub h)``: n_sub RK4 steps with ZOH u, d."""
    step = _rk4_step()
    X = ca.MX.sym("x", NX)
    U = ca.MX.sym("u", NU)
    D = ca.MX.sym("d", ND)
    P = ca.MX.sym("p", NP)
    H = ca.MX.sym("h")
    xk = X
    for _ in range(n_sub):
        xk = step(xk, U, D, P, H)
    return ca.Function(
        f"plant_rk4_x{n_sub}", [X, U, D, P, H], [xk], ["x", "u", "d", "p", "h"], ["xf"]
    )


@cache
def _native_interval(n_sub: int):
    # a loop over the step's own object, which every substep count shares
    return compile_repeated(rk4_interval_function(n_sub), _rk4_step(), n_sub)


@cache
def _native_xdot():
    return compile_native(_xdot_function())


@cache
def _native_actuated_interval(n_sub: int):
    from .actuators import actuated_interval_function, actuated_rk4_step

    return compile_repeated(actuated_interval_function(n_sub), actuated_rk4_step(), n_sub)


@cache
def _native_actuated_xdot():
    from .actuators import actuated_xdot_function

    return compile_native(actuated_xdot_function())


def external_forces(d) -> np.ndarray:
    """External forces as the model's (6,): a (3,) force on the vehicle, or (6,) vehicle + load."""
    if d is None:
        return np.zeros(ND)
    d = np.asarray(d, dtype=float)
    if d.shape == (3,):
        return np.concatenate([d, np.zeros(3)])
    if d.shape != (ND,):
        raise ValueError(f"d: expected shape (3,) or (6,), got {d.shape}")
    return d


class PlantSimulator:
    """Zero-order-hold integration of the plant.

    Parameters
    ----------
    plant : Plant
        The plant (its numeric parameter vector is used; nothing else).
    dt : float
        RK4 step [s] (default 1 ms). An interval T is split into round(T/dt) equal steps.
    method : {"rk4", "adaptive"}
        Fixed-step compiled RK4, or scipy's DOP853 with ``rtol``/``atol`` (reference runs).
    rtol, atol : float
        Tolerances of the adaptive method.
    """

    def __init__(self, plant, dt: float = 1e-3, method: str = "rk4", rtol=1e-10, atol=1e-12):
        if method not in ("rk4", "adaptive"):
            raise ValueError(f"method: expected 'rk4' or 'adaptive', got {method!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive step in seconds, got {dt}")
        self.plant = plant
        self.p = plant.p
        self.dt = float(dt)
        self.method = method
        self.rtol, self.atol = rtol, atol
        params = getattr(plant, "params", None)
        #: Actuator dynamics between the commands and the model (:mod:`.actuators`), or None
        #: for the paper's ideal actuators (then the state is the model's (20,)).
        self.actuators = None
        if params is not None and not params.ideal_actuators:
            from .actuators import pack_actuators

            self.actuators = pack_actuators(params)
        #: Rotor-thrust states appended to the state (2 with a rotor lag, else 0).
        self.n_actuator_states = 2 if params is not None and params.rotor.lagged else 0
        self.nx = NX + self.n_actuator_states
        #: What the actuators exerted at the start of the last interval [N, N, N m, N m]
        #: (:data:`~.actuators.EFFORT_NAMES`; the input itself with ideal actuators).
        self.last_effort = np.full(NU, np.nan)

    def substeps(self, T: float) -> int:
        """Number of RK4 steps for an interval of T seconds.

        Raises
        ------
        ValueError
            If T is not positive and finite, is not a whole number of steps ``dt`` (the step
            would silently differ from ``dt``), or needs more than :data:`MAX_SUBSTEPS` steps.
        """
        if not (np.isfinite(T) and T > 0):
            raise ValueError(f"T: the interval must be positive and finite, got {T} s")
        ratio = T / self.dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
            raise ValueError(
                f"dt: the plant step {self.dt:g} s must divide the interval T = {T:g} s"
            )
        if n > MAX_SUBSTEPS:
            raise ValueError(
                f"dt: {self.dt:g} s needs {n} RK4 steps per {T:g} s interval, more than "
                f"{MAX_SUBSTEPS} (use dt >= {T / MAX_SUBSTEPS:g} s)"
            )
        return n

    def step(self, x, u, d=None, T: float | None = None) -> np.ndarray:
        """State after an interval of T seconds with u and d held constant.

        Parameters
        ----------
        x : array_like, shape (nx,)
            State [q, dq] (20,), followed by the rotor thrusts [N] with a rotor lag.
        u : array_like, shape (4,)
            Inputs [f_R, f_L, tau_alpha_R, tau_alpha_L] [N, N, N m, N m], or with position
            servos [f_R, f_L, alpha_c_R, alpha_c_L] [N, N, rad, rad] (commands).
        d : array_like, shape (3,) or (6,), optional
            Disturbance force on the vehicle in I [N], optionally followed by the force on the
            load [N].
        T : float
            Interval [s] (required: the loop's period, e.g. the controller's ``inner.Ts``).

        Raises
        ------
        SimulationError
            If an input or the resulting state is not finite.
        """
        if T is None:
            raise ValueError("T: the interval [s] is required (e.g. the controller's inner.Ts)")
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        d = external_forces(d)
        if x.shape != (self.nx,) or u.shape != (NU,):
            raise ValueError(f"shapes: x {x.shape} ({self.nx},), u {u.shape} (4,)")
        if not (np.isfinite(u).all() and np.isfinite(d).all() and np.isfinite(x).all()):
            raise SimulationError(f"non-finite input to the plant: x={x}, u={u}, d={d}")
        if self.actuators is not None:
            xf = self._actuated_step(x, u, d, T)
        elif self.method == "rk4":
            n = self.substeps(T)
            xf = _native_interval(n)(x, u, d, self.p, T / n)
            self.last_effort = u.copy()
        else:
            xf = self._adaptive(_native_xdot(), x, (u, d, self.p), T)
            self.last_effort = u.copy()
        if not np.isfinite(xf).all():
            raise SimulationError(f"state became non-finite after the interval from x={x}, u={u}")
        return xf

    def _actuated_step(self, x, u, d, T: float) -> np.ndarray:
        """The interval with the actuator dynamics: the state (nx,) after T [s]."""
        # without a rotor lag the thrust states are not states: carried, never read
        xa = x if self.n_actuator_states else np.concatenate([x, u[:2]])
        if self.method == "rk4":
            n = self.substeps(T)
            xf, effort = _native_actuated_interval(n)(xa, u, d, self.p, self.actuators, T / n)
        else:
            f = _native_actuated_xdot()
            effort = f(xa, u, d, self.p, self.actuators)[1]
            xf = self._adaptive(lambda *a: f(*a)[0], xa, (u, d, self.p, self.actuators), T)
        self.last_effort = np.asarray(effort, dtype=float).ravel()
        return np.asarray(xf, dtype=float).ravel()[: self.nx]

    def _adaptive(self, f, x, args: tuple, T: float) -> np.ndarray:
        """The state after T [s] by scipy's DOP853 on ``f(x, *args)`` (the reference method)."""
        if not (np.isfinite(T) and T > 0):
            raise ValueError(f"T: the interval must be positive and finite, got {T} s")
        import scipy.integrate  # here: only the reference method needs it

        sol = scipy.integrate.solve_ivp(
            lambda t, y: np.asarray(f(y, *args)).ravel(),
            (0.0, T),
            x,
            method="DOP853",
            rtol=self.rtol,
            atol=self.atol,
        )
        if not sol.success:
            raise SimulationError(f"adaptive integration failed: {sol.message}")
        return sol.y[:, -1]

    def xdot(self, x, u, d=None) -> np.ndarray:
        """State derivative (compiled): [dq, ddq] (20,), then the thrust rates with a rotor lag."""
        if self.actuators is None:
            return _native_xdot()(x, u, external_forces(d), self.p)
        xa = x if self.n_actuator_states else np.concatenate([x, np.asarray(u)[:2]])
        out = _native_actuated_xdot()(xa, u, external_forces(d), self.p, self.actuators)[0]
        return np.asarray(out, dtype=float).ravel()[: self.nx]

    def simulate(self, x0, u, d=None, duration: float = 1.0, T: float | None = None, stop=False):
        """Open-loop run with constant u, d. Returns (t, X) with X of shape (n+1, 20).

        With ``stop=True`` a state that becomes non-finite ends the run early instead of
        raising: (t, X) then hold the intervals computed until then. ``T`` [s] is the
        interval the input is held over (required).
        """
        if T is None:
            raise ValueError("T: the interval [s] is required (e.g. the controller's inner.Ts)")
        n = int(round(duration / T))
        X = np.empty((n + 1, self.nx))
        X[0] = x0
        for k in range(n):
            try:
                X[k + 1] = self.step(X[k], u, d, T)
            except SimulationError:
                if not stop:
                    raise
                return np.arange(k + 1) * T, X[: k + 1]
        return np.arange(n + 1) * T, X
