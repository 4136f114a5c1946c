"""Physical parameters of the tilt-rotor with suspended load, loaded from TOML into frozen dataclasses.

The shipped file ``params/paper.toml`` holds the numbers of Sec. 6 of the paper. A user may pass
their own file with the same layout. Every value is validated on load and a :class:`ParameterError`
names the offending field (``section.key``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._config import ConfigError, from_table, merged_over, read_toml, spec

__all__ = [
    "ParameterError",
    "PlantParameters",
    "load_parameters",
    "default_parameter_path",
    "FORCE_MODELS",
]

#: The force models of ``[forces] model``: eq. (4) as printed, or the physical rotor wrenches.
FORCE_MODELS = ("paper", "physical")


class ParameterError(ConfigError):
    """A parameter file is malformed or physically impossible; the message names the field."""


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _numeric(value: Any) -> bool:
    """A number, or a (nested) list of numbers: what a scale factor can multiply."""
    if isinstance(value, list | tuple):
        return all(_numeric(v) for v in value)
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclass(frozen=True, eq=False)
class PlantParameters:
    """Physical parameters (SI units) of the four-body model of Sec. 2.

    Attributes
    ----------
    g_z : float
        Gravitational acceleration [m/s^2].
    d_C1, d_C2, d_C3 : ndarray, shape (3,)
        Centres of mass of main body, right and left thruster groups in B [m].
    beta : float
        Constant thruster cant about X^B [rad].
    rope_length : float
        Load pendulum length l [m].
    m1, m2, m3, m4 : float
        Masses of main body, right thruster, left thruster, load [kg].
    I1, I2, I3, I4 : ndarray, shape (3, 3)
        Inertia tensors in each body's own frame [kg m^2].
    k_d : float
        Rotor drag torque constant [m].
    mu_gamma : ndarray, shape (2,)
        Viscous friction on dgamma_1, dgamma_2 [N m s/rad].
    thrust_min, thrust_max : float
        Per-rotor thrust limits [N].
    tilt_torque_max : float
        Servo torque limit [N m] (not in the paper; used for saturation only).
    air_density : float
        Air density [kg/m^3] (wind drag only).
    drag_area_body, drag_area_load : float
        Drag coefficient times reference area C_d A of the vehicle and of the load [m^2] (not in
        the paper; used only by the wind disturbance).
    forces : {"paper", "physical"}
        Force model of the input matrix B(q): eq. (4) as printed (the paper's numbers), or each
        thrust applied at its rotor point along the tilted axis plus the drag torque along that
        axis (docs/design-notes.md, "Force models").
    spin : ndarray, shape (2,)
        Spin direction of the right and left rotor, +1 when the rotor's angular velocity points
        along its thrust axis, -1 against it (the drag torque on the vehicle is
        -spin_i k_d f_i along the axis). Used by ``forces = "physical"`` only.
    source : dict
        Provenance strings from the file.
    """

    g_z: float
    d_C1: np.ndarray
    d_C2: np.ndarray
    d_C3: np.ndarray
    beta: float
    rope_length: float
    m1: float
    m2: float
    m3: float
    m4: float
    I1: np.ndarray
    I2: np.ndarray
    I3: np.ndarray
    I4: np.ndarray
    k_d: float
    mu_gamma: np.ndarray
    thrust_min: float
    thrust_max: float
    tilt_torque_max: float
    air_density: float
    drag_area_body: float
    drag_area_load: float
    forces: str
    spin: np.ndarray
    source: dict = dataclasses.field(default_factory=dict, compare=False)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PlantParameters):
            return NotImplemented
        a, b = self.to_dict(), other.to_dict()
        a.pop("source")
        b.pop("source")
        return a == b

    def __hash__(self) -> int:
        return hash(self.fingerprint())

    def fingerprint(self) -> str:
        """Stable hash of the numeric values (for design caches)."""
        import hashlib
        import json

        d = self.to_dict()
        d.pop("source")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def actuator_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds of u = [f_R, f_L, tau_alpha_R, tau_alpha_L] [N, N, N m, N m]:
        what every plant's actuators deliver at most (the Python and the compiled loops)."""
        lo = np.array(
            [self.thrust_min, self.thrust_min, -self.tilt_torque_max, -self.tilt_torque_max]
        )
        hi = np.array(
            [self.thrust_max, self.thrust_max, self.tilt_torque_max, self.tilt_torque_max]
        )
        return lo, hi

    @property
    def total_mass(self) -> float:
        """Total mass m = sum m_i [kg]."""
        return self.m1 + self.m2 + self.m3 + self.m4

    @property
    def d_y(self) -> float:
        """Lateral rotor arm d^y = |d_C2,y| of eq. (4) [m]."""
        return abs(float(self.d_C2[1]))

    @property
    def d_z(self) -> float:
        """Vertical rotor offset d^z = d_C2,z of eq. (4) [m]."""
        return float(self.d_C2[2])

    def to_dict(self) -> dict[str, Any]:
        """Nested dict in the TOML layout (SI units), so that ``from_dict(to_dict())`` round-trips."""
        return {
            "source": dict(self.source),
            "environment": {"g_z": self.g_z, "air_density": self.air_density},
            "geometry": {
                "d_C1": self.d_C1.tolist(),
                "d_C2": self.d_C2.tolist(),
                "d_C3": self.d_C3.tolist(),
                "beta_deg": math.degrees(self.beta),
                "rope_length": self.rope_length,
            },
            "mass": {
                "main_body": self.m1,
                "thruster_right": self.m2,
                "thruster_left": self.m3,
                "load": self.m4,
            },
            "inertia": {
                "main_body": self.I1.tolist(),
                "thruster_right": self.I2.tolist(),
                "thruster_left": self.I3.tolist(),
                "load": self.I4.tolist(),
            },
            "aerodynamics": {
                "k_d": self.k_d,
                "drag_area_body": self.drag_area_body,
                "drag_area_load": self.drag_area_load,
            },
            "friction": {
                "mu_gamma_1": float(self.mu_gamma[0]),
                "mu_gamma_2": float(self.mu_gamma[1]),
            },
            "actuators": {
                "thrust_min": self.thrust_min,
                "thrust_max": self.thrust_max,
                "tilt_torque_max": self.tilt_torque_max,
            },
            "forces": {"model": self.forces, "spin": [int(v) for v in self.spin]},
        }

    def replace(self, **changes: Any) -> PlantParameters:
        """Copy with some fields changed; the copy is validated again."""
        d = self.to_dict()
        for key, value in changes.items():
            section, _, name = key.partition(".")
            if not name or section not in d or name not in d[section]:
                raise ParameterError(
                    f"{key}: unknown parameter (use 'section.key', e.g. 'mass.load')"
                )
            d[section][name] = value
        return PlantParameters.from_dict(d)

    def with_forces(self, model: str) -> PlantParameters:
        """Copy with another force model (``"paper"`` or ``"physical"``)."""
        return self.replace(**{"forces.model": model})

    def scaled(self, overrides: dict[str, float]) -> PlantParameters:
        """Copy with multiplicative factors, e.g. ``{"mass.load": 1.3}`` (the TOML key path)."""
        d = self.to_dict()
        changes = {}
        for key, factor in overrides.items():
            section, _, name = key.partition(".")
            if not name or section not in d or name not in d[section]:
                raise ParameterError(
                    f"{key}: unknown parameter (use 'section.key', e.g. 'mass.load')"
                )
            value = d[section][name]
            if isinstance(value, str | bool) or not _numeric(value):
                raise ParameterError(f"{key}: not a numeric parameter (a scale factor needs one)")
            changes[key] = (np.asarray(value, dtype=float) * float(factor)).tolist()
        return self.replace(**changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlantParameters:
        """Validate a nested dict in the TOML layout and build the parameters."""
        try:
            t = from_table(ParameterFile, data)
        except ConfigError as exc:
            raise ParameterError(str(exc)) from None
        g, m, i, a = t.geometry, t.mass, t.inertia, t.actuators
        return cls(
            g_z=t.environment.g_z,
            d_C1=_ro(g.d_C1),
            d_C2=_ro(g.d_C2),
            d_C3=_ro(g.d_C3),
            beta=math.radians(g.beta_deg),
            rope_length=g.rope_length,
            m1=m.main_body,
            m2=m.thruster_right,
            m3=m.thruster_left,
            m4=m.load,
            I1=_ro(i.main_body),
            I2=_ro(i.thruster_right),
            I3=_ro(i.thruster_left),
            I4=_ro(i.load),
            k_d=t.aerodynamics.k_d,
            air_density=t.environment.air_density,
            drag_area_body=t.aerodynamics.drag_area_body,
            drag_area_load=t.aerodynamics.drag_area_load,
            mu_gamma=_ro([t.friction.mu_gamma_1, t.friction.mu_gamma_2]),
            thrust_min=a.thrust_min,
            thrust_max=a.thrust_max,
            tilt_torque_max=a.tilt_torque_max,
            forces=t.forces.model,
            spin=_ro(t.forces.spin),
            source=dict(t.source),
        )


# The TOML layout, validated by the one mechanism of :mod:`tiltrotor._config`.
_VEC3 = {"len": 3, "doc": "m"}


@dataclass(frozen=True)
class _Environment:
    g_z: float = spec(gt=0, doc="m/s^2")
    air_density: float = spec(gt=0, doc="kg/m^3 (ISA sea level)")


@dataclass(frozen=True)
class _Geometry:
    d_C1: tuple[float, ...] = spec(**_VEC3)
    d_C2: tuple[float, ...] = spec(**_VEC3)
    d_C3: tuple[float, ...] = spec(**_VEC3)
    beta_deg: float = spec(gt=-90.0, lt=90.0, doc="deg")
    rope_length: float = spec(gt=0, doc="m")


@dataclass(frozen=True)
class _Mass:
    main_body: float = spec(gt=0, doc="kg")
    thruster_right: float = spec(gt=0, doc="kg")
    thruster_left: float = spec(gt=0, doc="kg")
    load: float = spec(gt=0, doc="kg")


def _check_inertia(name: str, rows) -> None:
    inertia = np.array(rows, dtype=float)
    scale = float(np.max(np.abs(inertia))) or 1.0
    if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * scale):
        raise ConfigError(f"{name}: inertia tensor must be symmetric")
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 0:
        raise ConfigError(
            f"{name}: inertia tensor must be positive definite (eigenvalues {eig.tolist()})"
        )
    # Principal moments of a real body satisfy I_a + I_b >= I_c.
    if eig[0] + eig[1] < eig[2] - 1e-9 * float(eig.sum()):
        raise ConfigError(
            f"{name}: principal moments {eig.tolist()} violate the triangle inequality "
            "I_a + I_b >= I_c (no physical body has this inertia)"
        )


_MAT3 = {"len": 3, "doc": "kg m^2, [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]] in the body frame"}


@dataclass(frozen=True)
class _Inertia:
    main_body: tuple[tuple[float, ...], ...] = spec(**_MAT3)
    thruster_right: tuple[tuple[float, ...], ...] = spec(**_MAT3)
    thruster_left: tuple[tuple[float, ...], ...] = spec(**_MAT3)
    load: tuple[tuple[float, ...], ...] = spec(**_MAT3)

    def validate(self, prefix: str) -> None:
        for f in dataclasses.fields(self):
            _check_inertia(f"{prefix}.{f.name}", getattr(self, f.name))


@dataclass(frozen=True)
class _Aerodynamics:
    k_d: float = spec(doc="m")
    drag_area_body: float = spec(ge=0, doc="m^2: C_d A of the vehicle (wind drag)")
    drag_area_load: float = spec(ge=0, doc="m^2: C_d A of the load (wind drag)")


@dataclass(frozen=True)
class _Friction:
    mu_gamma_1: float = spec(ge=0, doc="N m s/rad")
    mu_gamma_2: float = spec(ge=0, doc="N m s/rad")


@dataclass(frozen=True)
class _Actuators:
    thrust_min: float = spec(ge=0, doc="N")
    thrust_max: float = spec(gt=0, doc="N")
    tilt_torque_max: float = spec(gt=0, doc="N m")

    def validate(self, prefix: str) -> None:
        if self.thrust_max <= self.thrust_min:
            raise ConfigError(f"{prefix}.thrust_max: must exceed {prefix}.thrust_min")


@dataclass(frozen=True)
class _Forces:
    model: str = spec(choices=FORCE_MODELS)
    spin: tuple[int, ...] = spec(
        len=2, doc="+1/-1 per rotor [right, left]: angular velocity along/against the axis"
    )

    def validate(self, prefix: str) -> None:
        for i, v in enumerate(self.spin):
            if v not in (-1, 1):
                raise ConfigError(f"{prefix}.spin[{i}]: a spin direction is +1 or -1, got {v}")


@dataclass(frozen=True)
class ParameterFile:
    """The layout of a parameter TOML file (``params/paper.toml``)."""

    environment: _Environment
    geometry: _Geometry
    mass: _Mass
    inertia: _Inertia
    aerodynamics: _Aerodynamics
    friction: _Friction
    actuators: _Actuators
    forces: _Forces
    # provenance strings, not a physical value: a file's own (never the shipped file's)
    source: dict[str, str] = dataclasses.field(default_factory=dict)

    def validate(self, prefix: str) -> None:
        # A vehicle that cannot hover is rejected here, before any compilation or design: the
        # two rotors' largest vertical thrust is 2 f_max cos(beta) (untilted). The exact trim is
        # checked against the limits again by Plant.trim.
        a = self.actuators
        weight = self.environment.g_z * sum(
            getattr(self.mass, f.name) for f in dataclasses.fields(self.mass)
        )
        cos_beta = math.cos(math.radians(self.geometry.beta_deg))
        need = weight / (2.0 * cos_beta)
        if need > a.thrust_max:
            # name what to change: the cant if the vehicle could hover without it
            field = "geometry.beta_deg" if weight / 2.0 <= a.thrust_max else "actuators.thrust_max"
            raise ConfigError(
                f"{field}: {a.thrust_max:g} N per rotor cannot hover this vehicle "
                f"(weight {weight:.4g} N with beta = {self.geometry.beta_deg:g} deg needs at "
                f"least {need:.4g} N per rotor)"
            )


def default_parameter_path() -> Path:
    """Path of the shipped ``params/paper.toml``."""
    return Path(str(resources.files("tiltrotor") / "params" / "paper.toml"))


def parameter_table(path: str | Path | None = None) -> tuple[dict, list[str]]:
    """The parameter table a vehicle file gives: its keys over the shipped ``params/paper.toml``
    (the one source of defaults; its ``[source]`` provenance is the file's own, never the
    shipped one's), and the dotted keys the file set."""
    shipped = read_toml(default_parameter_path())
    if path is None:
        return shipped, []
    user = read_toml(path)
    try:
        data, mine = merged_over({k: v for k, v in shipped.items() if k != "source"}, user)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return data, mine


def load_parameters(path: str | Path | None = None, forces: str | None = None) -> PlantParameters:
    """Load and validate plant parameters.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file with the layout of ``params/paper.toml`` (every key it omits takes the
        shipped value: :func:`parameter_table` says which it set); the paper's by default.
    forces : {"paper", "physical"}, optional
        Overrides the file's ``[forces] model``.

    Raises
    ------
    ParameterError
        If a field is missing, unknown, of the wrong shape, non-finite or physically impossible.
    """
    p = Path(path) if path is not None else default_parameter_path()
    try:
        data = parameter_table(path)[0]
    except ConfigError as exc:
        raise ParameterError(str(exc)) from None
    if forces is not None:
        data.setdefault("forces", {})["model"] = forces
    try:
        return PlantParameters.from_dict(data)
    except ParameterError as exc:
        raise ParameterError(f"{p}: {exc}") from None
