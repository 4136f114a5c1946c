"""MuJoCo as a second plant engine, behind the plant seam (:class:`tiltrotor.interfaces.Plant`).

:class:`MujocoPlant` loads the MJCF of :mod:`tiltrotor.model.mjcf` (the physical force model)
and integrates it with MuJoCo's RK4 at the plant step, inputs and disturbances held over each
interval as our simulator holds them. ``[simulation] engine = "mujoco"`` flies a scenario on it;
``pip install tiltrotor[mujoco]`` installs MuJoCo.
"""

from __future__ import annotations

import numpy as np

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
)
from ..model.mjcf import QPOS_FROM_Q, mjcf_string
from ..model.params import PlantParameters
from ..model.plant import Plant, Trim, TrimError
from ..model.simulate import SimulationError

__all__ = ["MujocoPlant", "mujoco_available"]

_PERM = QPOS_FROM_Q  # an involution: q -> qpos and qpos -> q alike
_TRIM_Q = (PHI, THETA, ALPHA_R, ALPHA_L, GAMMA_1, GAMMA_2)  # the coordinates a trim solves for
_N_TRIM = len(_TRIM_Q) + NU  # its unknowns: those and the input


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


class MujocoPlant:
    """The vehicle in MuJoCo (:class:`tiltrotor.interfaces.Plant`).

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
        self.xml = mjcf_string(params, timestep=self.dt)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self._load = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "load")
        p = params
        self._lo, self._hi = p.actuator_limits()
        self._trim: Trim | None = None

    def _set(self, x, u, d, d_load) -> None:
        dat = self.data
        dat.qpos[:] = x[Q_SLICE][_PERM]
        dat.qvel[:] = x[DQ_SLICE][_PERM]
        dat.ctrl[:] = u
        dat.qfrc_applied[:] = 0.0
        dat.qfrc_applied[0:3] = d
        dat.xfrc_applied[:] = 0.0
        dat.xfrc_applied[self._load, 0:3] = d_load

    def accelerations(self, q, dq, u, d=None, d_load=None) -> np.ndarray:
        """MuJoCo's forward dynamics in our order: ddq (10,) at q, dq (10,), u (4,) and the
        forces d on the vehicle, d_load on the load (3,) [N]."""
        z3 = np.zeros(3)
        x = np.concatenate([np.asarray(q, float), np.asarray(dq, float)])
        self._set(x, u, z3 if d is None else d, z3 if d_load is None else d_load)
        self._mj.mj_forward(self.model, self.data)
        return self.data.qacc[_PERM].copy()

    def step(self, x, u, d, d_load, T: float) -> np.ndarray:
        """State (20,) after T [s]: round(T / dt) MuJoCo RK4 steps with u (4,), d (3,) and
        d_load (3,) [N] held.

        Raises
        ------
        SimulationError
            If an input or the resulting state is not finite.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        d = np.asarray(d, dtype=float)
        d_load = np.asarray(d_load, dtype=float)
        if x.shape != (NX,) or u.shape != (NU,) or d.shape != (3,) or d_load.shape != (3,):
            raise ValueError(
                f"shapes: x {x.shape} (20,), u {u.shape} (4,), d {d.shape} (3,), "
                f"d_load {d_load.shape} (3,)"
            )
        if not all(np.isfinite(a).all() for a in (x, u, d, d_load)):
            raise SimulationError(f"non-finite input to the plant: x={x}, u={u}, d={d}")
        ratio = T / self.dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
            raise ValueError(f"dt: the plant step {self.dt:g} s must divide the interval {T:g} s")
        self._set(x, u, d, d_load)
        self._mj.mj_step(self.model, self.data, nstep=n)  # one call: n steps inside MuJoCo
        out = np.concatenate([self.data.qpos[_PERM], self.data.qvel[_PERM]])
        if not np.isfinite(out).all():
            raise SimulationError(f"state became non-finite after the interval from x={x}, u={u}")
        return out

    def saturate(self, u) -> tuple[np.ndarray, bool]:
        """u (4,) clipped to the vehicle's thrust and servo-torque limits; (u_applied, hit)."""
        u = np.asarray(u, dtype=float)
        ua = np.clip(u, self._lo, self._hi)
        return ua, bool(np.any(ua != u))

    def trim(self, tol: float = 1e-11, max_iter: int = 20) -> Trim:
        """Hover equilibrium of the MuJoCo model: MuJoCo's accelerations at rest vanish.

        Newton's method on the ten unknowns of :data:`tiltrotor.model.plant.TRIM_KEYS` with
        the accelerations from ``mj_forward`` (central-difference Jacobian), started at our
        model's trim of the same parameters.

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
        q[list(_TRIM_Q)] = z[: len(_TRIM_Q)]
        self._trim = Trim(q=q, u=z[len(_TRIM_Q) :].copy(), residual=res)
        return self._trim
