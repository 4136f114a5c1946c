"""Numeric plant API: M, C, G, B, forward dynamics, energy, hover trim and the simulator.

>>> from tiltrotor import load_plant
>>> plant = load_plant()                     # paper parameters
>>> tr = plant.trim()                        # hover trim
>>> plant.accelerations(tr.q, np.zeros(10), tr.u).round(12)   # at rest
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np

from ..build.compiler import VMFunction, compile_native
from .dynamics import NQ, NU, pack_parameters, symbolic_model
from .params import PlantParameters, PositionServo, load_parameters
from .simulate import external_forces

__all__ = ["Plant", "ModelPlant", "Trim", "TrimError", "load_plant", "TRIM_KEYS", "TRIM_TOL"]

#: Unknowns of the hover trim, in order (radians, newtons, newton-metres).
TRIM_KEYS = (
    "phi",
    "theta",
    "alpha_R",
    "alpha_L",
    "gamma_1",
    "gamma_2",
    "f_R",
    "f_L",
    "tau_alpha_R",
    "tau_alpha_L",
)
_TRIM_Q = (3, 4, 6, 7, 8, 9)  # indices of q solved for by the trim
#: The largest residual of the trim equations G(q) = B(q) u accepted [N, N m] (a stricter
#: ``tol`` may be asked for): 5e-12 of the paper vehicle's weight.
TRIM_TOL = 1e-10


class TrimError(RuntimeError):
    """The hover trim did not converge."""


@dataclass(frozen=True)
class Trim:
    """Hover equilibrium G(q) = B(q) u with dq = 0 at x = y = z = psi = 0 (psi may be set).

    Attributes
    ----------
    q : ndarray, shape (10,)
        Equilibrium coordinates.
    u : ndarray, shape (4,)
        Equilibrium inputs [f_R, f_L, tau_alpha_R, tau_alpha_L].
    residual : float
        max |G(q) - B(q) u| [N or N m].
    """

    q: np.ndarray
    u: np.ndarray
    residual: float

    def as_dict(self) -> dict[str, float]:
        """The ten trim unknowns by name (:data:`TRIM_KEYS`)."""
        vals = [*(self.q[i] for i in _TRIM_Q), *self.u]
        return {k: float(v) for k, v in zip(TRIM_KEYS, vals, strict=True)}

    @property
    def x(self) -> np.ndarray:
        """Equilibrium state [q, 0], shape (20,)."""
        return np.concatenate([self.q, np.zeros(NQ)])


@cache
def _functions() -> dict[str, ca.Function]:
    m = symbolic_model()
    f = m.function
    return {
        "M": f("mass_matrix", ["q", "p"], {"M": m.M}),
        "C": f("coriolis", ["q", "dq", "p"], {"C": m.C}),
        "G": f("gravity", ["q", "p"], {"G": m.G}),
        "B": f("input_matrix", ["q", "p"], {"B": m.B}),
        "ddq": f("accelerations", ["q", "dq", "u", "d", "p"], {"ddq": m.ddq}),
        "energy": f("energy", ["q", "dq", "p"], {"T": m.T, "U": m.U}),
        "Mdot": f("mass_matrix_rate", ["q", "dq", "p"], {"Mdot": m.Mdot}),
        "trim_res": _trim_residual(m),
        "geometry": _geometry(m),
    }


#: Points and directions of :meth:`Plant.geometry`, each (3,) in the inertial frame.
GEOMETRY_KEYS = (
    "origin",  # body origin xi (the rope's attachment) [m]
    "body",  # main-body CoM C1 [m]
    "rotor_right",  # right thruster group CoM C2, on its tilt axis [m]
    "rotor_left",  # left thruster group CoM C3 [m]
    "load",  # load C4 [m]
    "thrust_right",  # unit thrust direction of the right group (eq. 4)
    "thrust_left",  # unit thrust direction of the left group
    "body_x",  # body axes (columns of R_B^I)
    "body_y",
    "body_z",
)


def _geometry(m) -> ca.Function:
    r_r, r_l = m.thrust_directions()
    pts = [m.q[0:3], *m.positions, m.R @ r_r, m.R @ r_l, m.R[:, 0], m.R[:, 1], m.R[:, 2]]
    return ca.Function("geometry", [m.q, m.p], [ca.horzcat(*pts).T])


@cache
def _native_trim_residual():
    """The trim residual of :func:`_trim_residual` compiled (the same operations in the same
    order: the same numbers as CasADi's virtual machine; the CasADi function without a C
    compiler): 8 us a call instead of 52 us. Each flight checks that its vehicle trims
    (a campaign draws the flown vehicle per run): the check's ~10 calls were half its time."""
    return compile_native(_functions()["trim_res"])


def _trim_residual(m) -> ca.Function:
    z = ca.SX.sym("z", 10)
    psi = ca.SX.sym("psi")
    q = ca.vertcat(0, 0, 0, z[0], z[1], psi, z[2], z[3], z[4], z[5])
    u = z[6:10]
    res = ca.substitute(m.G - m.B @ m.u, ca.vertcat(m.q, m.u), ca.vertcat(q, u))
    # the size of the terms that cancel in each equation, |G_i| + sum_j |B_ij u_j|: the scale
    # of the residual double precision can reach
    size = ca.substitute(
        ca.fabs(m.G) + ca.fabs(m.B) @ ca.fabs(m.u), ca.vertcat(m.q, m.u), ca.vertcat(q, u)
    )
    return ca.Function("trim_residual", [z, psi, m.p], [res, ca.jacobian(res, z), size])


class Plant:
    """The nonlinear 10-DOF model (1) with numeric parameters.

    Parameters
    ----------
    params : PlantParameters
        Physical parameters.

    Notes
    -----
    All methods take and return numpy arrays: q, dq (10,), u (4,), d (3,). The symbolic CasADi model
    (for controller design) is :attr:`symbolic` with the numeric parameter vector :attr:`p`.
    """

    def __init__(self, params: PlantParameters):
        self.params = params
        self.p = pack_parameters(params)
        self.symbolic = symbolic_model()
        self._f = {k: VMFunction(v) for k, v in _functions().items()}

    def _q(self, q, n=NQ, name="q"):
        a = np.asarray(q, dtype=float)
        if a.shape != (n,):  # no reshaping: a (2, 5) array is an error, not 10 coordinates
            raise ValueError(f"{name}: expected shape ({n},), got {np.shape(q)}")
        return a

    def mass_matrix(self, q) -> np.ndarray:
        """Inertia matrix M(q), shape (10, 10) [kg, kg m, kg m^2]."""
        return self._f["M"](self._q(q), self.p)

    def mass_matrix_rate(self, q, dq) -> np.ndarray:
        """dM/dt along dq, shape (10, 10)."""
        return self._f["Mdot"](self._q(q), self._q(dq, name="dq"), self.p)

    def coriolis(self, q, dq) -> np.ndarray:
        """Coriolis matrix C(q, dq) from the Christoffel symbols of M, shape (10, 10)."""
        return self._f["C"](self._q(q), self._q(dq, name="dq"), self.p)

    def gravity(self, q) -> np.ndarray:
        """Gravity vector G(q) = dU/dq, shape (10,)."""
        return self._f["G"](self._q(q), self.p)

    def input_matrix(self, q) -> np.ndarray:
        """Input matrix B(q), shape (10, 4): eq. (4) as printed, or the physical rotor wrenches
        (``params.forces``, docs/design-notes.md "Force models")."""
        return self._f["B"](self._q(q), self.p)

    def friction_matrix(self) -> np.ndarray:
        """Friction matrix mu of eq. (5), shape (10, 10) [N m s/rad]."""
        mu = np.zeros((NQ, NQ))
        mu[8, 8], mu[9, 9] = self.params.mu_gamma
        return mu

    def accelerations(self, q, dq, u, d=None) -> np.ndarray:
        """Forward dynamics ddq = M^-1 (B u - mu dq + d_gen - C dq - G), shape (10,)."""
        d = external_forces(d)
        return self._f["ddq"](self._q(q), self._q(dq, name="dq"), self._q(u, NU, "u"), d, self.p)

    def kinetic_energy(self, q, dq) -> float:
        """Kinetic energy T [J]."""
        return float(self._f["energy"](self._q(q), self._q(dq, name="dq"), self.p)[0][0])

    def potential_energy(self, q) -> float:
        """Potential energy U = sum m_i g_z z_i [J]."""
        return float(self._f["energy"](self._q(q), np.zeros(NQ), self.p)[1][0])

    def energy(self, q, dq) -> float:
        """Total mechanical energy T + U [J]."""
        t, u = self._f["energy"](self._q(q), self._q(dq, name="dq"), self.p)
        return float(t[0] + u[0])

    def _culprits(self, psi: float) -> str:
        """Which parameters keep the trim from converging: those whose shipped value (the
        paper's vehicle), put back alone, lets it converge; '' when none does."""
        shipped = load_parameters()
        mine, ref = self.params.to_dict(), shipped.to_dict()
        found = []
        for section, table in mine.items():
            if section in ("source", "forces"):
                continue
            for key, value in table.items():
                if value == ref[section][key]:
                    continue
                try:
                    candidate = self.params.replace(**{f"{section}.{key}": ref[section][key]})
                    Plant(candidate).trim(psi, explain=False)
                except (TrimError, ValueError):
                    continue
                found.append(
                    f"{section}.{key} = {value} (it trims at the shipped {ref[section][key]})"
                )
        if not found:
            return ""
        return f"; the parameter behind it: {', '.join(found)}: check its value and unit"

    def trim(
        self, psi: float = 0.0, tol: float = 1e-12, max_iter: int = 50, explain: bool = True
    ) -> Trim:
        """Hover trim: solve G(q) = B(q) u at rest for the ten unknowns of :data:`TRIM_KEYS`.

        Parameters
        ----------
        psi : float
            Yaw at which to trim [rad] (the paper's trim is at psi = 0).
        tol : float
            Required max-norm of the residual [N, N m] (at least :data:`TRIM_TOL` is accepted).
        explain : bool
            On failure, name the parameters behind it (each one put back at its shipped value
            alone, the trim converges).

        Raises
        ------
        TrimError
            If Newton's method does not reach ``tol``, or a trim thrust lies outside the
            actuator limits (the vehicle cannot hover).
        """
        fres = _native_trim_residual()
        hover = self.params.total_mass * self.params.g_z / 2.0
        z0 = np.array([0, 0, 0, 0, 0, 0, hover, hover, 0, 0], dtype=float)

        def fun(z):
            r, jac, _ = fres(z, psi, self.p)
            return np.array(r).ravel(), np.array(jac)

        import scipy.optimize  # here: the import costs more than a trim

        sol = scipy.optimize.root(fun, z0, jac=True, method="hybr", options={"xtol": 1e-14})
        z = sol.x
        for _ in range(max_iter):  # polish with plain Newton steps
            r, jac = fun(z)
            if np.max(np.abs(r)) < tol:
                break
            z = z - np.linalg.solve(jac, r)
        r, _, size = fres(z, psi, self.p)
        residual = float(np.max(np.abs(np.array(r))))
        bound = max(tol, TRIM_TOL)
        if not np.isfinite(residual) or residual > bound:
            # the terms that cancel in the equations: double precision reaches about 1e-16 of
            # them, so a vehicle whose forces are huge cannot trim to the tolerance
            scale = float(np.max(np.abs(np.array(size))))
            raise TrimError(
                f"hover trim did not converge: residual {residual:.3e} (N, N m) > the "
                f"tolerance {bound:.3g} (the largest term of the equations is {scale:.3g})"
                f"{self._culprits(psi) if explain else ''}"
            )
        q = np.zeros(NQ)
        q[list(_TRIM_Q)] = z[:6]
        q[5] = psi
        pr = self.params
        for name, f in zip(("f_R", "f_L"), z[6:8], strict=True):
            if not pr.thrust_min <= f <= pr.thrust_max:
                raise TrimError(
                    f"actuators.thrust_max: hover needs {name} = {f:.4g} N, outside the thrust "
                    f"limits [{pr.thrust_min:g}, {pr.thrust_max:g}] N"
                )
        return Trim(q=q, u=z[6:10].copy(), residual=residual)

    def geometry(self, q) -> dict[str, np.ndarray]:
        """Where the bodies are: the points and directions of :data:`GEOMETRY_KEYS`, inertial
        frame, from the model's own kinematics (Sec. 2).

        Parameters
        ----------
        q : array_like, shape (10,) or (N, 10)
            Coordinates (rows of a logged state may be passed whole: only q is read).

        Returns
        -------
        dict of ndarray, each (3,) or (N, 3)
        """
        a = np.asarray(q, dtype=float)
        rows = np.atleast_2d(a)[:, :NQ]
        f = self._f["geometry"].function
        out = np.array(f.map(rows.shape[0])(rows.T, self.p)).reshape(
            len(GEOMETRY_KEYS), 3, -1, order="F"
        )
        res = {k: out[i].T for i, k in enumerate(GEOMETRY_KEYS)}
        return {k: v[0] for k, v in res.items()} if a.ndim == 1 else res

    def saturate(self, u) -> tuple[np.ndarray, bool]:
        """The input the actuators deliver: u (4,) clipped to this plant's own limits.

        Returns (u_applied, saturated). The controllers saturate at their nominal limits; a
        flown vehicle with other limits (a scenario override) enforces its own here.
        """
        lo, hi = self.params.actuator_limits()
        ua = np.clip(self._q(u, NU, "u"), lo, hi)
        return ua, bool(np.any(ua != u))

    def simulator(self, dt: float = 1e-3, method: str = "rk4", **kw):
        """A :class:`~tiltrotor.model.simulate.PlantSimulator` for this plant."""
        from .simulate import PlantSimulator

        return PlantSimulator(self, dt=dt, method=method, **kw)


def load_plant(path: str | Path | None = None, forces: str | None = None) -> Plant:
    """Load a plant from a parameter TOML file (the paper's parameters by default).

    ``forces`` ("paper" or "physical") overrides the file's ``[forces] model``.
    """
    return Plant(load_parameters(path, forces=forces))


class ModelPlant:
    """Our Euler-Lagrange model and its RK4 simulator behind the plant seam
    (:class:`tiltrotor.interfaces.Plant`): what :func:`~tiltrotor.sim.closed_loop.run_closed_loop`
    flies when no ``plant=`` is given, and a template for a user's own plant.

    With actuator dynamics (``[actuators.rotor]``, ``[actuators.tilt]``, see
    :mod:`~tiltrotor.model.actuators`) the inputs are commands, and a rotor lag appends the two
    thrusts to the state (:attr:`actuator_states`).

    Parameters
    ----------
    params : PlantParameters or Plant
        The flown vehicle (its ``[forces] model`` included).
    dt : float
        RK4 step [s]; it must divide the interval T of :meth:`step`.
    method : {"rk4", "adaptive"}
        See :class:`~tiltrotor.model.simulate.PlantSimulator`.

    Attributes
    ----------
    actuator_states : tuple of (str, str)
        Name and unit of each state after the rigid-body (20,): ``("f_R", "N"), ("f_L", "N")``
        with a rotor lag, else none.
    """

    def __init__(self, params: PlantParameters | Plant, dt: float = 1e-3, method: str = "rk4"):
        self.model = params if isinstance(params, Plant) else Plant(params)
        self.params = self.model.params
        self.simulator = self.model.simulator(dt=dt, method=method)
        n = self.simulator.n_actuator_states
        self.actuator_states = tuple(zip(("f_R", "f_L")[:n], ("N", "N")[:n], strict=True))

    def trim(self) -> Trim:
        """Hover trim of the model (:meth:`Plant.trim`), its ``u`` the commands that hold it:
        with position servos the tilt angles [rad] instead of the holding torques."""
        tr = self.model.trim()
        if isinstance(self.params.tilt, PositionServo):
            u = np.concatenate([tr.u[:2], tr.q[6:8]])
            return Trim(q=tr.q, u=u, residual=tr.residual)
        return tr

    def actuator_trim(self, trim: Trim) -> np.ndarray:
        """The actuator states (:attr:`actuator_states`) at the hover ``trim``: its thrusts."""
        return np.asarray(trim.u[: len(self.actuator_states)], dtype=float).copy()

    def step(self, x, u, d, d_load, T: float) -> np.ndarray:
        """State (20 + len(actuator_states),) after T [s] with u (4,), the vehicle force d (3,)
        and the load force d_load (3,) [N] held (zero-order hold)."""
        return self.simulator.step(x, u, np.concatenate([d, d_load]), T)

    @property
    def last_effort(self) -> np.ndarray:
        """What the actuators exerted at the start of the last interval (4,) [N, N, N m, N m]."""
        return self.simulator.last_effort

    def saturate(self, u) -> tuple[np.ndarray, bool]:
        """The input the actuators deliver (:meth:`Plant.saturate`)."""
        return self.model.saturate(u)
