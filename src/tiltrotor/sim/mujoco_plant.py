"""MuJoCo as a second plant engine, behind the plant seam (:class:`tiltrotor.interfaces.Plant`).

:class:`MujocoPlant` loads the MJCF of :mod:`tiltrotor.model.mjcf` (the physical force model)
and integrates it with MuJoCo's RK4 at the plant step, inputs and disturbances held over each
interval as our simulator holds them. ``[simulation] engine = "mujoco"`` flies a scenario on it;
``pip install tiltrotor[mujoco]`` installs MuJoCo.

Actuator dynamics (:mod:`tiltrotor.model.actuators`) live in MuJoCo's own evaluation, so that
its RK4 integrates the coupled system at every stage as ours does:

- a rotor lag makes each thrust an activation (``act``, ``dyntype="user"``) whose rate
  ``mjcb_act_dyn`` gives: MuJoCo integrates the thrust with the rigid body;
- a position servo's torque is set by ``mjcb_control`` at every evaluation: MuJoCo's
  accelerations without it (``mj_fwdActuation``, ``mj_fwdAcceleration``) and its mass matrix
  (``mj_solveM``) give the torque that realises the servo's demanded tilt acceleration.

MuJoCo's callbacks are global to the process: a plant installs its own only while it steps,
under a lock, and each acts on its own ``MjData`` alone. The paper's ideal actuators use none.
"""

from __future__ import annotations

import contextlib
import math
import threading

import numpy as np

from ..model.actuators import ACTUATOR_LAYOUT, ROTOR_STATE_NAMES, pack_actuators
from ..model.layout import (
    ALPHA_L,
    ALPHA_R,
    DQ_SLICE,
    GAMMA_1,
    GAMMA_2,
    NQ,
    NU,
    NX,
    PHI,
    Q_SLICE,
    THETA,
    THRUST,
    TILT,
    TILT_TORQUE,
)
from ..model.mjcf import QPOS_FROM_Q, mjcf_string
from ..model.params import PlantParameters, PositionServo
from ..model.plant import Plant, Trim, TrimError
from ..model.simulate import SimulationError

__all__ = ["MujocoPlant", "mujoco_available"]

_PERM = QPOS_FROM_Q  # an involution: q -> qpos and qpos -> q alike
_TRIM_Q = (PHI, THETA, ALPHA_R, ALPHA_L, GAMMA_1, GAMMA_2)  # the coordinates a trim solves for
_N_TRIM = len(_TRIM_Q) + NU  # its unknowns: those and the input
_TILT = TILT  # alpha_R, alpha_L: the same indices in q and in qpos
_ROTORS = slice(0, 2)  # the thrust actuators (and their activations), then the servos
_SERVOS = slice(2, 4)
#: Held while a plant's callbacks are installed: MuJoCo's callbacks are global.
_CALLBACK_LOCK = threading.Lock()


def mujoco_available() -> bool:
    """Whether the ``mujoco`` package imports."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def _import_mujoco():
    try:
        import mujoco
    except ImportError:
        raise ImportError(
            "the mujoco package is not installed (pip install 'tiltrotor[mujoco]')"
        ) from None
    return mujoco


def _rotor_rate(a: dict, f: float, f_c: float) -> float:
    """The thrust rate [N/s] of a lagged rotor at thrust f [N] under the (clamped) command f_c
    [N]: the lag of :mod:`tiltrotor.model.actuators` (tau_up rising, tau_down falling, slew)."""
    tau = a["tau_up"] if f_c > f else a["tau_down"]
    raw = (f_c - f) / tau
    slew = a["thrust_slew"]
    return min(max(raw, -slew), slew) if slew > 0 else raw


def _servo_demand(a: dict, alpha: float, dalpha: float, alpha_c: float) -> float:
    """The tilt acceleration [rad/s^2] a position servo demands at the tilt alpha [rad] and
    rate dalpha [rad/s] under the command alpha_c [rad]: the servo law of
    :mod:`tiltrotor.model.actuators` (angle limits, encoder, deadband, slew, velocity loop).
    Plain floats: MuJoCo calls it at every evaluation."""
    res = a["resolution"]
    measured = alpha if res <= 0 else res * math.floor(alpha / res + 0.5)
    e = min(max(alpha_c, a["angle_min"]), a["angle_max"]) - measured
    e = math.copysign(max(abs(e) - a["deadband"], 0.0), e)
    v = min(max(a["kp"] * e, -a["tilt_slew"]), a["tilt_slew"])
    return a["kv"] * (v - dalpha)


class MujocoPlant:
    """The vehicle in MuJoCo (:class:`tiltrotor.interfaces.Plant`).

    With actuator dynamics (``[actuators.rotor]``, ``[actuators.tilt]``) the inputs are
    commands and a rotor lag appends the two thrusts to the state, as in
    :class:`~tiltrotor.model.plant.ModelPlant`.

    Parameters
    ----------
    params : PlantParameters
        The vehicle; ``forces`` must be ``"physical"`` (the only force model with an MJCF form).
    dt : float
        MuJoCo's RK4 step [s]; it must divide the interval T of :meth:`step`.

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    xml : str
        The MJCF text (:func:`tiltrotor.model.mjcf.mjcf_string`).
    actuator_states : tuple of (str, str)
        Name and unit of each state after the rigid-body (20,): ``("f_R", "N"), ("f_L", "N")``
        with a rotor lag (MuJoCo's ``act``), else none.
    """

    def __init__(self, params: PlantParameters, dt: float = 1e-3):
        mujoco = _import_mujoco()
        if params.forces != "physical":
            raise ValueError(
                "forces.model: MuJoCo applies each thrust as a wrench at its rotor, and eq. (4) "
                'as printed is not one: fly it with [forces] model = "physical" '
                '(load_parameters(forces="physical"))'
            )
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive step in seconds, got {dt}")
        self._mj = mujoco
        self.params = params
        self.dt = float(dt)
        lagged = params.rotor.lagged
        self.xml = mjcf_string(params, timestep=self.dt, rotor_states=lagged)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self._load = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "load")
        p = params
        self._lo, self._hi = p.actuator_limits()
        self._trim: Trim | None = None
        self._ideal = p.ideal_actuators
        self._servo = isinstance(p.tilt, PositionServo)
        self.actuator_states = tuple((name, "N") for name in ROTOR_STATE_NAMES if lagged)
        self._a = dict(zip(ACTUATOR_LAYOUT, pack_actuators(p), strict=True))
        self._alpha_c = np.zeros(2)  # the servos' commanded angles [rad] of this interval
        self._unit = np.zeros((2, self.model.nv))  # the servo torques' generalized directions
        self._unit[:, _TILT] = np.eye(2)
        self._minv_e = np.zeros_like(self._unit)
        #: What the actuators exerted at the start of the last interval (4,) [N, N, N m, N m]
        #: (the input itself with ideal actuators; NaN before the first step).
        self.last_effort = np.full(NU, np.nan)
        self._first = False  # the next evaluation is the interval's start (last_effort)

    def _set(self, x, u, d, d_load) -> None:
        """The state x (20 + n,), the commands u (4,) and the forces d, d_load (3,) [N] into
        MuJoCo's data."""
        dat = self.data
        dat.qpos[:] = x[Q_SLICE][_PERM]
        dat.qvel[:] = x[DQ_SLICE][_PERM]
        if self._ideal:
            dat.ctrl[:] = u
        else:
            # the commands: clamped thrusts (MuJoCo's act follows them with a lag), and the
            # servo torques or the angles the position servos take (their torque: _control)
            dat.ctrl[_ROTORS] = np.clip(u[THRUST], self._a["thrust_min"], self._a["thrust_max"])
            dat.ctrl[_SERVOS] = 0.0 if self._servo else u[TILT_TORQUE]
            self._alpha_c[:] = u[TILT_TORQUE]
            dat.act[:] = x[NX:]
        dat.qfrc_applied[:] = 0.0
        dat.qfrc_applied[0:3] = d
        dat.xfrc_applied[:] = 0.0
        dat.xfrc_applied[self._load, 0:3] = d_load

    def _act_dyn(self, m, d, i: int) -> float:
        """``mjcb_act_dyn``: the thrust rate [N/s] of rotor actuator i."""
        if d is not self.data:  # another model's evaluation while ours are installed
            return 0.0
        return _rotor_rate(self._a, float(d.act[i]), float(d.ctrl[i]))

    def _control(self, m, d) -> None:
        """``mjcb_control``: the position servos' torques at this evaluation's state, and the
        efforts of the interval's start."""
        if d is not self.data:
            return
        mj = self._mj
        if self._servo:
            d.ctrl[_SERVOS] = 0.0
            mj.mj_fwdActuation(m, d)  # the accelerations without servo torque
            mj.mj_fwdAcceleration(m, d)
            # rows M^-1 e_alpha_R, M^-1 e_alpha_L: the tilt block S = (M^-1)_alpha,alpha
            mj.mj_solveM(m, d, self._minv_e, self._unit)
            (s00, s01), (s10, s11) = self._minv_e[:, _TILT].tolist()
            a = self._a
            r0, r1 = (
                _servo_demand(a, alpha, rate, cmd) - ddq0
                for alpha, rate, cmd, ddq0 in zip(
                    d.qpos[_TILT].tolist(),
                    d.qvel[_TILT].tolist(),
                    self._alpha_c.tolist(),
                    d.qacc_smooth[_TILT].tolist(),
                    strict=True,
                )
            )
            det = s00 * s11 - s01 * s10  # tau = S^-1 (demand - ddq0), clipped
            top = a["torque_max"]
            d.ctrl[2] = min(max((s11 * r0 - s01 * r1) / det, -top), top)
            d.ctrl[3] = min(max((s00 * r1 - s10 * r0) / det, -top), top)
        if self._first:
            thrust = d.act if self.actuator_states else d.ctrl[_ROTORS]
            self.last_effort = np.concatenate([thrust, d.ctrl[_SERVOS]])
            self._first = False

    @contextlib.contextmanager
    def _callbacks(self):
        """The actuator callbacks installed for the duration (none with ideal actuators)."""
        if self._ideal:
            yield
            return
        mj = self._mj
        with _CALLBACK_LOCK:
            before = mj.get_mjcb_control(), mj.get_mjcb_act_dyn()
            mj.set_mjcb_control(self._control)
            mj.set_mjcb_act_dyn(self._act_dyn if self.actuator_states else before[1])
            try:
                yield
            finally:
                mj.set_mjcb_control(before[0])
                mj.set_mjcb_act_dyn(before[1])

    def _state(self) -> np.ndarray:
        dat = self.data
        return np.concatenate([dat.qpos[_PERM], dat.qvel[_PERM], dat.act])

    def accelerations(self, q, dq, u, d=None, d_load=None) -> np.ndarray:
        """MuJoCo's rigid-body forward dynamics in our order: ddq (10,) at q, dq (10,) with the
        efforts u (4,) [N, N, N m, N m] applied as they are (the actuator dynamics bypassed)
        and the forces d on the vehicle, d_load on the load (3,) [N]."""
        z3 = np.zeros(3)
        u = np.asarray(u, dtype=float)
        # a lagged thrust acts through its activation: the efforts are the thrust states
        x = np.concatenate(
            [np.asarray(q, float), np.asarray(dq, float), u[_ROTORS][: self.model.na]]
        )
        self._set(x, u, z3 if d is None else d, z3 if d_load is None else d_load)
        self.data.ctrl[:] = u  # the efforts as they are, with no callback
        self._mj.mj_forward(self.model, self.data)
        return self.data.qacc[_PERM].copy()

    def xdot(self, x, u, d=None, d_load=None) -> np.ndarray:
        """MuJoCo's state derivative with the actuator dynamics, in our order: [dq, ddq] (20,),
        then the thrust rates [N/s] with a rotor lag, at the state x (20 + n,) under the
        commands u (4,) and the forces d, d_load (3,) [N]."""
        z3 = np.zeros(3)
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        self._set(x, u, z3 if d is None else d, z3 if d_load is None else d_load)
        with self._callbacks():
            self._mj.mj_forward(self.model, self.data)
        dat = self.data
        return np.concatenate([dat.qvel[_PERM], dat.qacc[_PERM], dat.act_dot])

    def actuator_trim(self, trim: Trim) -> np.ndarray:
        """The actuator states (:attr:`actuator_states`) at the hover ``trim``: its thrusts."""
        return np.asarray(trim.u[: len(self.actuator_states)], dtype=float).copy()

    def step(self, x, u, d, d_load, T: float) -> np.ndarray:
        """State (20 + len(actuator_states),) after T [s]: round(T / dt) MuJoCo RK4 steps with
        u (4,), d (3,) and d_load (3,) [N] held.

        Raises
        ------
        SimulationError
            If an input or the resulting state is not finite.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        d = np.asarray(d, dtype=float)
        d_load = np.asarray(d_load, dtype=float)
        nx = NX + len(self.actuator_states)
        if x.shape != (nx,) or u.shape != (NU,) or d.shape != (3,) or d_load.shape != (3,):
            raise ValueError(
                f"shapes: x {x.shape} ({nx},), u {u.shape} (4,), d {d.shape} (3,), "
                f"d_load {d_load.shape} (3,)"
            )
        if not all(np.isfinite(a).all() for a in (x, u, d, d_load)):
            raise SimulationError(f"non-finite input to the plant: x={x}, u={u}, d={d}")
        ratio = T / self.dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
            raise ValueError(f"dt: the plant step {self.dt:g} s must divide the interval {T:g} s")
        self._set(x, u, d, d_load)
        if self._ideal:
            self.last_effort = u.copy()
        self._first = not self._ideal
        with self._callbacks():
            self._mj.mj_step(self.model, self.data, nstep=n)  # one call: n steps inside MuJoCo
        out = self._state()
        if not np.isfinite(out).all():
            raise SimulationError(f"state became non-finite after the interval from x={x}, u={u}")
        return out

    def saturate(self, u) -> tuple[np.ndarray, bool]:
        """u (4,) clipped to the vehicle's limits (thrusts, and servo torques or, with position
        servos, the angle limits); (u_applied, hit)."""
        u = np.asarray(u, dtype=float)
        ua = np.clip(u, self._lo, self._hi)
        return ua, bool(np.any(ua != u))

    def trim(self, tol: float = 1e-11, max_iter: int = 20) -> Trim:
        """Hover equilibrium of the MuJoCo model: MuJoCo's accelerations at rest vanish.

        Newton's method on the ten unknowns of :data:`tiltrotor.model.plant.TRIM_KEYS` with
        the rigid-body accelerations from ``mj_forward`` (:meth:`accelerations`,
        central-difference Jacobian), started at our model's trim of the same parameters.
        Its ``u`` are the commands that hold it, as :meth:`ModelPlant.trim
        <tiltrotor.model.plant.ModelPlant.trim>`: with position servos the tilt angles [rad]
        instead of the holding torques.

        Raises
        ------
        TrimError
            If the largest acceleration does not fall below ``tol`` [m/s^2, rad/s^2].
        """
        if self._trim is not None:
            return self._trim
        start = Plant(self.params).trim()
        z = np.concatenate([start.q[list(_TRIM_Q)], start.u])
        zero = np.zeros(NQ)

        def residual(zz):
            q = np.zeros(NQ)
            q[list(_TRIM_Q)] = zz[: len(_TRIM_Q)]
            return self.accelerations(q, zero, zz[len(_TRIM_Q) :])

        r = residual(z)
        for _ in range(max_iter):
            if np.abs(r).max() < tol:
                break
            h = 1e-6
            J = np.empty((NQ, _N_TRIM))
            for i in range(_N_TRIM):
                e = np.zeros(_N_TRIM)
                e[i] = h
                J[:, i] = (residual(z + e) - residual(z - e)) / (2 * h)
            z = z - np.linalg.solve(J, r)
            r = residual(z)
        res = float(np.abs(r).max())
        if not res < tol:
            raise TrimError(f"MuJoCo hover trim did not converge: acceleration {res:.3e}")
        q = np.zeros(NQ)
        n = len(_TRIM_Q)
        q[list(_TRIM_Q)] = z[:n]
        u = np.concatenate([z[n:][THRUST], q[TILT]]) if self._servo else z[n:].copy()
        self._trim = Trim(q=q, u=u, residual=res)
        return self._trim
