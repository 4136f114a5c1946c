"""Physical parameters of the tilt-rotor with suspended load, loaded from TOML into frozen dataclasses.

The shipped file ``params/paper.toml`` holds the numbers of Sec. 6 of the paper. A user may pass
their own file with the same layout. Every value is validated on load and a :class:`ParameterError`
names the offending field (``section.key``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ParameterError", "PlantParameters", "load_parameters", "default_parameter_path"]


class ParameterError(ValueError):
    """A parameter file is malformed or physically impossible; the message names the field."""


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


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
            "environment": {"g_z": self.g_z},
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
            "aerodynamics": {"k_d": self.k_d},
            "friction": {
                "mu_gamma_1": float(self.mu_gamma[0]),
                "mu_gamma_2": float(self.mu_gamma[1]),
            },
            "actuators": {
                "thrust_min": self.thrust_min,
                "thrust_max": self.thrust_max,
                "tilt_torque_max": self.tilt_torque_max,
            },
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
            changes[key] = (np.asarray(d[section][name], dtype=float) * float(factor)).tolist()
        return self.replace(**changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlantParameters:
        """Validate a nested dict in the TOML layout and build the parameters."""
        r = _Reader(data)
        params = cls(
            g_z=r.positive("environment", "g_z"),
            d_C1=r.vector("geometry", "d_C1", 3),
            d_C2=r.vector("geometry", "d_C2", 3),
            d_C3=r.vector("geometry", "d_C3", 3),
            beta=math.radians(r.scalar("geometry", "beta_deg", lo=-90.0, hi=90.0, open_=True)),
            rope_length=r.positive("geometry", "rope_length"),
            m1=r.positive("mass", "main_body"),
            m2=r.positive("mass", "thruster_right"),
            m3=r.positive("mass", "thruster_left"),
            m4=r.positive("mass", "load"),
            I1=r.inertia("inertia", "main_body"),
            I2=r.inertia("inertia", "thruster_right"),
            I3=r.inertia("inertia", "thruster_left"),
            I4=r.inertia("inertia", "load"),
            k_d=r.scalar("aerodynamics", "k_d"),
            mu_gamma=_ro([r.nonneg("friction", "mu_gamma_1"), r.nonneg("friction", "mu_gamma_2")]),
            thrust_min=r.nonneg("actuators", "thrust_min"),
            thrust_max=r.positive("actuators", "thrust_max"),
            tilt_torque_max=r.positive("actuators", "tilt_torque_max"),
            source=dict(data.get("source", {})),
        )
        if params.thrust_max <= params.thrust_min:
            raise ParameterError("actuators.thrust_max: must exceed actuators.thrust_min")
        r.check_unknown()
        return params


_LAYOUT: dict[str, tuple[str, ...]] = {
    "environment": ("g_z",),
    "geometry": ("d_C1", "d_C2", "d_C3", "beta_deg", "rope_length"),
    "mass": ("main_body", "thruster_right", "thruster_left", "load"),
    "inertia": ("main_body", "thruster_right", "thruster_left", "load"),
    "aerodynamics": ("k_d",),
    "friction": ("mu_gamma_1", "mu_gamma_2"),
    "actuators": ("thrust_min", "thrust_max", "tilt_torque_max"),
}
_OPTIONAL_SECTIONS = ("source",)


class _Reader:
    """Reads and validates fields, remembering which were used to report unknown ones."""

    def __init__(self, data: dict[str, Any]):
        if not isinstance(data, dict):
            raise ParameterError("<root>: expected a table of sections")
        self.data = data
        for section, keys in _LAYOUT.items():
            if section not in data:
                raise ParameterError(f"{section}: missing section")
            if not isinstance(data[section], dict):
                raise ParameterError(f"{section}: expected a table")
            for key in keys:
                if key not in data[section]:
                    raise ParameterError(f"{section}.{key}: missing key")

    def check_unknown(self) -> None:
        for section, content in self.data.items():
            if section in _OPTIONAL_SECTIONS:
                continue
            if section not in _LAYOUT:
                raise ParameterError(f"{section}: unknown section")
            for key in content:
                if key not in _LAYOUT[section]:
                    raise ParameterError(f"{section}.{key}: unknown key")

    def _raw(self, section: str, key: str) -> Any:
        return self.data[section][key]

    def scalar(
        self,
        section: str,
        key: str,
        lo: float = -math.inf,
        hi: float = math.inf,
        open_: bool = False,
    ) -> float:
        name = f"{section}.{key}"
        v = self._raw(section, key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ParameterError(f"{name}: expected a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise ParameterError(f"{name}: must be finite, got {v}")
        if open_ and not (lo < v < hi):
            raise ParameterError(f"{name}: must lie in ({lo}, {hi}), got {v}")
        if not open_ and not (lo <= v <= hi):
            raise ParameterError(f"{name}: must lie in [{lo}, {hi}], got {v}")
        return v

    def positive(self, section: str, key: str) -> float:
        v = self.scalar(section, key)
        if v <= 0:
            raise ParameterError(f"{section}.{key}: must be positive, got {v}")
        return v

    def nonneg(self, section: str, key: str) -> float:
        v = self.scalar(section, key)
        if v < 0:
            raise ParameterError(f"{section}.{key}: must be non-negative, got {v}")
        return v

    def _array(self, section: str, key: str, shape: tuple[int, ...]) -> np.ndarray:
        name = f"{section}.{key}"
        try:
            a = np.array(self._raw(section, key), dtype=float)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"{name}: expected numbers with shape {shape} ({exc})") from None
        if a.shape != shape:
            raise ParameterError(f"{name}: expected shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"{name}: entries must be finite (found NaN or Inf)")
        return a

    def vector(self, section: str, key: str, n: int) -> np.ndarray:
        return _ro(self._array(section, key, (n,)))

    def inertia(self, section: str, key: str) -> np.ndarray:
        name = f"{section}.{key}"
        inertia = self._array(section, key, (3, 3))
        scale = float(np.max(np.abs(inertia))) or 1.0
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * scale):
            raise ParameterError(f"{name}: inertia tensor must be symmetric")
        eig = np.linalg.eigvalsh(inertia)
        if eig[0] <= 0:
            raise ParameterError(
                f"{name}: inertia tensor must be positive definite (eigenvalues {eig.tolist()})"
            )
        # Principal moments of a real body satisfy I_a + I_b >= I_c.
        tol = 1e-9 * float(eig.sum())
        if eig[0] + eig[1] < eig[2] - tol:
            raise ParameterError(
                f"{name}: principal moments {eig.tolist()} violate the triangle inequality "
                "I_a + I_b >= I_c (no physical body has this inertia)"
            )
        return _ro(inertia)


def default_parameter_path() -> Path:
    """Path of the shipped ``params/paper.toml``."""
    return Path(str(resources.files("tiltrotor") / "params" / "paper.toml"))


def load_parameters(path: str | Path | None = None) -> PlantParameters:
    """Load and validate plant parameters.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file with the layout of ``params/paper.toml``; the paper's parameters by default.

    Raises
    ------
    ParameterError
        If a field is missing, unknown, of the wrong shape, non-finite or physically impossible.
    """
    p = Path(path) if path is not None else default_parameter_path()
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: not valid TOML ({exc})") from None
    return PlantParameters.from_dict(data)
