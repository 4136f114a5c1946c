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

from .._config import (
    ConfigError,
    from_table,
    get_path,
    merged_over,
    read_toml,
    set_path,
    spec,
    to_table,
)

__all__ = [
    "ParameterError",
    "RotorLag",
    "TorqueServo",
    "PositionServo",
    "FirstOrderResponse",
    "SecondOrderResponse",
    "PlantParameters",
    "load_parameters",
    "default_parameter_path",
    "shipped_vehicles",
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
        Servo torque limit [N m] (not in the paper): the torque input's saturation, or the most a
        position servo exerts.
    rotor : RotorLag
        First-order thrust lag of each rotor (``[actuators.rotor]``; zero time constants are the
        paper's instantaneous thrust).
    tilt : TorqueServo or PositionServo
        The tilt servos (``[actuators.tilt]``): the paper's torque input, or position-controlled.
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
    rotor: RotorLag
    tilt: TorqueServo | PositionServo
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
        """(lower, upper) bounds of u: [f_R, f_L, tau_alpha_R, tau_alpha_L] [N, N, N m, N m] with
        torque servos, [f_R, f_L, alpha_c_R, alpha_c_L] [N, N, rad, rad] with position servos:
        what every plant's actuators deliver at most (the Python and the compiled loops)."""
        if isinstance(self.tilt, PositionServo):
            a_lo, a_hi = (
                math.radians(self.tilt.angle_min_deg),
                math.radians(self.tilt.angle_max_deg),
            )
        else:
            a_lo, a_hi = -self.tilt_torque_max, self.tilt_torque_max
        lo = np.array([self.thrust_min, self.thrust_min, a_lo, a_lo])
        hi = np.array([self.thrust_max, self.thrust_max, a_hi, a_hi])
        return lo, hi

    @property
    def ideal_actuators(self) -> bool:
        """True for the paper's actuators: instantaneous thrust and torque-input tilt joints
        (the plant is then exactly the model of Sec. 2, with no actuator state)."""
        return not self.rotor.lagged and isinstance(self.tilt, TorqueServo)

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
                "rotor": to_table(self.rotor),
                "tilt": to_table(self.tilt),
            },
            "forces": {"model": self.forces, "spin": [int(v) for v in self.spin]},
        }

    def replace(self, **changes: Any) -> PlantParameters:
        """Copy with some fields changed; the copy is validated again."""
        d = self.to_dict()
        for key, value in changes.items():
            _parameter_at(d, key)
            set_path(d, key, value)
        return PlantParameters.from_dict(d)

    def with_forces(self, model: str) -> PlantParameters:
        """Copy with another force model (``"paper"`` or ``"physical"``)."""
        return self.replace(**{"forces.model": model})

    def scaled(self, overrides: dict[str, float]) -> PlantParameters:
        """Copy with multiplicative factors, e.g. ``{"mass.load": 1.3}`` (the TOML key path)."""
        d = self.to_dict()
        changes = {}
        for key, factor in overrides.items():
            value = _parameter_at(d, key)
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
            rotor=a.rotor,
            tilt=a.tilt,
            forces=t.forces.model,
            spin=_ro(t.forces.spin),
            source=dict(t.source),
        )


def _parameter_at(table: dict, key: str) -> Any:
    """The value at the dotted ``key`` of a parameter table (``section.key``, or deeper as
    ``actuators.rotor.tau_up``); a :class:`ParameterError` names an unknown one."""
    if "." not in key:
        raise ParameterError(f"{key}: unknown parameter (use 'section.key', e.g. 'mass.load')")
    try:
        value = get_path(table, key)
    except ConfigError:
        raise ParameterError(
            f"{key}: unknown parameter (use 'section.key', e.g. 'mass.load')"
        ) from None
    if isinstance(value, dict):
        raise ParameterError(f"{key}: a table, not a parameter (name one of its keys)")
    return value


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


def _check_inertias(names: list[str], tensors) -> None:
    """Each of ``tensors`` (3 x 3 rows, named ``names``) is symmetric, positive definite and
    satisfies the triangle inequality of principal moments; the first that is not raises
    :class:`ConfigError`. One eigenvalue call for all (a campaign reads a vehicle a flight)."""
    inertia = np.array(tensors, dtype=float).reshape(-1, 3, 3)
    scale = np.max(np.abs(inertia), axis=(1, 2))
    scale[scale == 0.0] = 1.0
    asym = np.max(np.abs(inertia - inertia.transpose(0, 2, 1)), axis=(1, 2)) > 1e-12 * scale
    # (eigvalsh reads one triangle: an asymmetric tensor is reported before its eigenvalues)
    for name, bad, eig in zip(names, asym, np.linalg.eigvalsh(inertia), strict=True):
        if bad:
            raise ConfigError(f"{name}: inertia tensor must be symmetric")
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
        names = [f.name for f in dataclasses.fields(self)]
        _check_inertias([f"{prefix}.{n}" for n in names], [getattr(self, n) for n in names])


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
class RotorLag:
    """First-order thrust lag of each rotor, f' = clip((f_c - f) / tau, +-slew) with tau =
    ``tau_up`` while the command is above the thrust and ``tau_down`` below it. Both zero: the
    paper's instantaneous thrust (no rotor state)."""

    tau_up: float = spec(ge=0, lt=1.0, doc="s: time constant of a rising thrust")
    tau_down: float = spec(ge=0, lt=1.0, doc="s: time constant of a falling thrust")
    slew: float = spec(ge=0, doc="N/s: largest |df/dt| (0: no limit)")

    @property
    def lagged(self) -> bool:
        """Whether the thrust is a state (a nonzero time constant)."""
        return self.tau_up > 0 or self.tau_down > 0

    def validate(self, prefix: str) -> None:
        if (self.tau_up > 0) != (self.tau_down > 0):
            raise ConfigError(
                f"{prefix}.tau_down: both time constants are zero (instantaneous thrust) or both "
                f"positive, got tau_up = {self.tau_up:g} s, tau_down = {self.tau_down:g} s"
            )
        if self.slew > 0 and not self.lagged:
            raise ConfigError(
                f"{prefix}.slew: a slew limit needs the thrust lag (tau_up, tau_down > 0)"
            )


@dataclass(frozen=True)
class TorqueServo:
    """The paper's tilt joints: the servo torque is the input (eq. 4)."""

    type: str = spec(choices=("torque",))


@dataclass(frozen=True)
class FirstOrderResponse:
    """alpha' ~ (alpha_c - alpha) / tau: a position loop of gain 1/tau [1/s] around the
    servo's velocity loop of time constant ``velocity_tau`` (the servo law in
    :mod:`tiltrotor.model.actuators`)."""

    type: str = spec(choices=("first_order",))
    tau: float = spec(gt=0, lt=1.0, doc="s: position time constant")
    velocity_tau: float = spec(gt=0, lt=1.0, doc="s: the servo's velocity-loop time constant")

    def gains(self) -> tuple[float, float]:
        """(kp [1/s], kv [1/s]) of the servo law."""
        return 1.0 / self.tau, 1.0 / self.velocity_tau

    def validate(self, prefix: str) -> None:
        if self.velocity_tau >= self.tau:
            raise ConfigError(
                f"{prefix}.velocity_tau: the velocity loop ({self.velocity_tau:g} s) must be "
                f"faster than the position response (tau = {self.tau:g} s)"
            )


@dataclass(frozen=True)
class SecondOrderResponse:
    """alpha'' = omega_n^2 (alpha_c - alpha) - 2 zeta omega_n alpha' in the small: position gain
    omega_n / (2 zeta) around a velocity loop of bandwidth 2 zeta omega_n."""

    type: str = spec(choices=("second_order",))
    omega_n: float = spec(gt=0, doc="rad/s: natural frequency")
    zeta: float = spec(gt=0, doc="1: damping ratio")

    def gains(self) -> tuple[float, float]:
        """(kp [1/s], kv [1/s]) of the servo law."""
        return self.omega_n / (2.0 * self.zeta), 2.0 * self.zeta * self.omega_n


@dataclass(frozen=True)
class PositionServo:
    """A position-controlled tilt servo: the input is the commanded angle; the servo's own
    loop (:mod:`tiltrotor.model.actuators`) exerts the torque, up to ``tilt_torque_max``."""

    type: str = spec(choices=("position",))
    response: FirstOrderResponse | SecondOrderResponse = spec(
        variants={"first_order": FirstOrderResponse, "second_order": SecondOrderResponse},
        doc="the servo's small-signal response",
    )
    slew_deg_s: float = spec(gt=0, doc="deg/s: largest tilt rate the servo demands")
    angle_min_deg: float = spec(gt=-180.0, lt=180.0, doc="deg: lowest commanded angle")
    angle_max_deg: float = spec(gt=-180.0, lt=180.0, doc="deg: highest commanded angle")
    encoder_resolution_deg: float = spec(
        ge=0, lt=10.0, doc="deg: the servo's encoder step (0: exact)"
    )
    deadband_deg: float = spec(ge=0, lt=10.0, doc="deg: error the servo ignores")

    def validate(self, prefix: str) -> None:
        if self.angle_max_deg <= self.angle_min_deg:
            raise ConfigError(f"{prefix}.angle_max_deg: must exceed {prefix}.angle_min_deg")


@dataclass(frozen=True)
class _Actuators:
    thrust_min: float = spec(ge=0, doc="N")
    thrust_max: float = spec(gt=0, doc="N")
    tilt_torque_max: float = spec(gt=0, doc="N m")
    rotor: RotorLag
    tilt: TorqueServo | PositionServo = spec(
        variants={"torque": TorqueServo, "position": PositionServo}, doc="the tilt servos"
    )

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


def shipped_vehicles() -> tuple[str, ...]:
    """Names of the shipped vehicle files (``params/<name>.toml``): ``paper``, ``hardware``."""
    folder = default_parameter_path().parent
    return tuple(n for n in ("paper", "hardware") if (folder / f"{n}.toml").is_file())


def shipped_vehicle(path: str | Path | None) -> str | Path | None:
    """``path``, or the shipped file of that name (``"hardware"``) when no such file exists."""
    if path is not None and not Path(path).is_file() and str(path) in shipped_vehicles():
        return default_parameter_path().parent / f"{path}.toml"
    return path


def parameter_table(path: str | Path | None = None) -> tuple[dict, list[str]]:
    """The parameter table a vehicle file gives: its keys over the shipped ``params/paper.toml``
    (the one source of defaults; its ``[source]`` provenance is the file's own, never the
    shipped one's), and the dotted keys the file set."""
    shipped = read_toml(default_parameter_path())
    path = shipped_vehicle(path)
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
        shipped value: :func:`parameter_table` says which it set), or the name of a shipped
        vehicle (:func:`shipped_vehicles`: ``"hardware"``); the paper's by default.
    forces : {"paper", "physical"}, optional
        Overrides the file's ``[forces] model``.

    Raises
    ------
    ParameterError
        If a field is missing, unknown, of the wrong shape, non-finite or physically impossible.
    """
    path = shipped_vehicle(path)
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
