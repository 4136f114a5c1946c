"""Controller configuration (TOML) validated into frozen dataclasses.

The shipped ``params/controller.toml`` holds the paper's tuning (Sec. 6) and documented defaults for
the choices the paper leaves open. ``load_controller_config(path)`` reads a user's file with the same
layout; every key it omits takes the shipped value: the shipped file is the one source of
defaults (no field has a default in code).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .._config import ConfigError, from_table, merged_over, read_toml, spec, to_table
from ..model.layout import N_ERROR, RESPONSE_TAPS_MAX
from ..model.params import PlantParameters, PositionServo

__all__ = [
    "InnerConfig",
    "OuterConfig",
    "ControllerConfig",
    "load_controller_config",
    "controller_table",
    "shipped_controller",
    "vehicle_controller",
    "SHIPPED_CONTROLLERS",
]


@dataclass(frozen=True)
class InnerConfig:
    """Inner loop (Sec. 5): IOFL with dynamic extension and discrete mixed H2/Hinf gain."""

    Ts: float = spec(gt=0, doc="s")
    decoupling: str = spec(choices=("coupled", "literal", "full", "reaction"))
    bandwidths: tuple[float, ...] = spec(len=4, gt=0, doc="rad/s")
    state_weights: tuple[float, ...] = spec(len=5, ge=0)
    rho: float = spec(gt=0)
    epsilon: float = spec(ge=0, lt=1, doc="lower bound of Re(z) of the closed-loop poles, (41)")
    decay_rate: float = spec(gt=0, doc="1/s: every closed-loop mode decays at least this fast")
    singular_det: float = spec(gt=0, lt=1)
    singular_damping: float = spec(gt=0)
    reference_filter: float = spec(gt=0, doc="rad/s")
    reference_shaper: str = spec(choices=("filter", "smoothstep"))
    shaper_duration: float = spec(gt=0, doc="s: C4 smooth step of each command change")
    # the box filter keeps one entry per step in the compiled step's memory: 100 steps is 1.2 s
    # at the paper's T_si, far longer than any outer period
    shaper_box: int = spec(
        ge=1, le=100, doc="inner steps each change is spread over (1: none); <= 100"
    )
    predict_steps: int = spec(
        ge=0,
        le=8,
        doc="inner steps of measurement delay the controller compensates: it predicts the "
        "state that many steps ahead with its nominal model and the inputs it applied (0: none)",
    )
    predict_substeps: int = spec(ge=1, le=16, doc="RK4 substeps per inner step of it")
    predict_measured_delay: bool = spec(
        doc="with predict_steps = 0: compensate the delay the sensor reports with each "
        "measurement (its age, as a timestamp gives it)",
    )

    @property
    def varpi(self) -> float:
        """Radius of the pole disc of (42), ``exp(-Ts * decay_rate)`` (derived, not typed)."""
        return math.exp(-self.Ts * self.decay_rate)

    def validate(self, prefix: str) -> None:
        if self.epsilon >= self.varpi:
            raise ConfigError(
                f"{prefix}.epsilon: the pole region is empty (epsilon >= varpi = "
                f"exp(-Ts * decay_rate) = {self.varpi:.6g})"
            )


@dataclass(frozen=True)
class OuterConfig:
    """Outer loop (Sec. 4): tube-based MPC."""

    Ts: float = spec(gt=0, doc="s")
    # The outer step is generated straight-line C whose size grows with Np^2: compiling it (and
    # the design around it) took 89 s at Np = 10, 148 s at 20 and 387 s at 40 on the 2-core
    # sandbox (`tiltrotor design`, empty cache), so Np = 200 would run for hours.
    Np: int = spec(ge=1, le=50, doc="outer steps; <= 50, the compiled step grows with Np^2")
    Nc: int = spec(ge=1, le=50, doc="outer steps; <= Np")
    accel_max: float = spec(gt=0, doc="m/s^2")
    E: tuple[float, ...] = spec(len=4, gt=0)
    V: tuple[float, ...] = spec(len=2, gt=0, doc="N")
    W: tuple[float, ...] = spec(len=10, ge=0)
    Q: tuple[float, ...] = spec(len=10, gt=0)
    R: tuple[float, ...] = spec(len=2, gt=0)
    initial_condition: str = spec(choices=("measured", "literal"))
    beyond_Nc: str = spec(choices=("terminal", "zero", "hold"))
    # each depth of the terminal-set iteration solves up to one LP per new row (0.01-0.03 s each
    # here): 5000 depths bound it to minutes, where the shipped design converges in tens
    rpi_max_iter: int = spec(ge=1, le=5000, doc="iterations; <= 5000")
    load_reference: str = spec(choices=("hover", "accelerated"))
    delay_steps: int = spec(ge=0, le=1, doc="outer steps the shaped attitude lags (predicted)")
    prediction: str = spec(
        choices=("delay", "response"),
        doc="what the outer model takes the command in flight to do: delay (delay_steps of a "
        "pure delay, the paper's model) or response (the realised attitude response_taps, the "
        "past commands as states; delay_steps is then not used)",
    )
    response_taps: tuple[tuple[float, ...], ...] = spec(
        min_len=1,
        item_len=2,
        doc="with prediction = response: the share of a command realised in each outer period "
        f"after it, [Delta Upsilon_1, Delta Upsilon_2] per period, <= {RESPONSE_TAPS_MAX} periods",
    )
    history_weight: float = spec(
        gt=0, doc="with prediction = response: Q on each past command, relative to R"
    )
    rate_limit: float = spec(ge=0, doc="N per outer step: |change of Delta Upsilon| (0: none)")
    rate_weight: tuple[float, ...] = spec(
        len=2, ge=0, doc="1/N^2: QP cost on the change of Delta Upsilon per step"
    )
    tilt_max: float = spec(
        gt=0, le=0.5, doc="rad: |phi_d|, |theta_d| of the command, inside E's 0.5"
    )
    soft_penalty: float = spec(
        ge=0,
        doc="penalty of the slack when the QP is infeasible: state, input and terminal rows "
        "relaxed (exact penalty), the rate rows hard; 0: no soft problem, a fallback",
    )
    disturbance_gain: float = spec(
        ge=0,
        le=1,
        doc="gain of the offset-free disturbance estimate, a planar force entering like "
        "Delta Upsilon, updated from each step's residual and compensated in the command "
        "(0: none, the paper)",
    )
    discretisation: str = spec(
        choices=("euler", "zoh"),
        doc="the outer model's: Euler (16)-(17) as the paper, or zero-order hold",
    )
    guarantee: str = spec(
        choices=("robust", "stochastic"),
        doc="robust: the tube of W (the paper); stochastic: chance constraints at chance_level "
        "by indirect feedback (Hewing, Wabersich & Zeilinger 2020)",
    )
    chance_level: float = spec(
        gt=0,
        lt=1,
        doc="with guarantee = stochastic: each E and V row holds with this probability per step",
    )
    prs: str = spec(
        choices=("chebyshev", "gaussian", "chi2"),
        doc="the probabilistic reachable set's quantile: Chebyshev (any distribution with the "
        "second moment), Gaussian per row, or the chi-square ellipsoid of all rows",
    )
    w_second_moment: tuple[tuple[float, ...], ...] = spec(
        len=N_ERROR,
        item_len=N_ERROR,
        doc="E[w w'] of the outer model's residual (10 x 10), with guarantee = stochastic",
    )

    def validate(self, prefix: str) -> None:
        if len(self.response_taps) > RESPONSE_TAPS_MAX:
            raise ConfigError(
                f"{prefix}.response_taps: at most {RESPONSE_TAPS_MAX} outer periods, got "
                f"{len(self.response_taps)}"
            )
        if self.prediction == "response" and self.guarantee == "stochastic":
            raise ConfigError(
                f"{prefix}.prediction: the response model has no stochastic tube (its PRS and "
                "second moment are of the 10 error states); use guarantee = robust"
            )
        if self.Nc > self.Np:
            raise ConfigError(f"{prefix}.Nc: the control horizon must not exceed Np={self.Np}")
        M = np.array(self.w_second_moment, dtype=float)
        if not np.allclose(M, M.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(M).max())):
            raise ConfigError(f"{prefix}.w_second_moment: must be symmetric")
        eig = np.linalg.eigvalsh(M)
        # printed to 6 digits, a positive semidefinite matrix may round to tiny negative
        # eigenvalues: tolerated up to 1e-9 of the largest
        if eig.min() < -1e-9 * max(eig.max(), 0.0) or eig.max() <= 0:
            raise ConfigError(
                f"{prefix}.w_second_moment: must be positive semidefinite and non-zero "
                f"(least eigenvalue {eig.min():.3g})"
            )


@dataclass(frozen=True)
class ControllerConfig:
    inner: InnerConfig
    outer: OuterConfig

    def validate(self, prefix: str) -> None:
        ratio = self.outer.Ts / self.inner.Ts
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError("outer.Ts: must be an integer multiple of inner.Ts")

    def to_dict(self) -> dict:
        return to_table(self)

    @property
    def inner_steps_per_outer(self) -> int:
        return int(round(self.outer.Ts / self.inner.Ts))


def default_controller_path() -> Path:
    return Path(str(resources.files("tiltrotor") / "params" / "controller.toml"))


#: The shipped controllers by name: ``params/controller.toml`` (the paper's) and
#: ``params/<name>-controller.toml`` read over it.
SHIPPED_CONTROLLERS = ("paper", "hardware")


def shipped_controller(path: str | Path | None) -> str | Path | None:
    """``path``, or the shipped controller file of that name (``"hardware"``) when no such file
    exists (``"paper"``: the shipped ``params/controller.toml`` itself)."""
    if path is None or Path(path).is_file() or str(path) not in SHIPPED_CONTROLLERS:
        return path
    if str(path) == "paper":
        return None
    return default_controller_path().parent / f"{path}-controller.toml"


def vehicle_controller(params: PlantParameters) -> str | None:
    """The shipped controller a vehicle flies when none is named: ``"hardware"`` (the inner loop
    for position servos and its tuning) for a vehicle whose tilts take angles, else None (the
    paper's)."""
    return "hardware" if isinstance(params.tilt, PositionServo) else None


#: The top-level key of a user's controller file that names what it reads over: a shipped
#: controller (:data:`SHIPPED_CONTROLLERS`). Without it, the controller of the vehicle it flies.
EXTENDS = "extends"


def _shipped_table(name: str | None) -> tuple[dict, list[str]]:
    """The table of the shipped controller ``name`` (None: the paper's), read over the paper's
    file, and the dotted keys its own file sets."""
    data = read_toml(default_controller_path())
    path = shipped_controller(name)
    return (data, []) if path is None else merged_over(data, read_toml(path))


def controller_table(
    path: str | Path | None = None, vehicle: PlantParameters | None = None
) -> tuple[dict, list[str]]:
    """The controller table a file gives, and the dotted keys the file set.

    A shipped name (:data:`SHIPPED_CONTROLLERS`) is that controller. A user's file reads over
    the shipped controller its ``extends`` key names, or, without one, over the controller
    ``vehicle`` flies when none is named (:func:`vehicle_controller`: a file that sets only
    ``outer.Np`` keeps the hardware vehicle's servo tuning), the paper's when ``vehicle`` is
    None. Every key is ultimately the shipped ``params/controller.toml``'s (the one source of
    defaults)."""
    if path is None or shipped_controller(path) != path:
        return _shipped_table(None if path is None else str(path))
    user = read_toml(path)
    base = user.pop(EXTENDS, None)
    if base is not None and base not in SHIPPED_CONTROLLERS:
        raise ConfigError(
            f"{path}: {EXTENDS}: {base!r} is not a shipped controller "
            f"(one of {', '.join(SHIPPED_CONTROLLERS)})"
        )
    if base is None and vehicle is not None:
        base = vehicle_controller(vehicle)
    try:
        return merged_over(_shipped_table(base)[0], user)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_controller_config(
    path: str | Path | None = None, vehicle: PlantParameters | None = None
) -> ControllerConfig:
    """Load and validate a controller configuration.

    Parameters
    ----------
    path : str or Path, optional
        TOML file with the layout of the shipped ``params/controller.toml``, or the name of a
        shipped controller (:data:`SHIPPED_CONTROLLERS`). The paper's when omitted. Every key a
        file omits comes from the controller it reads over (:func:`controller_table`, which
        also says which keys it set).
    vehicle : PlantParameters, optional
        The vehicle the controller flies: a file without ``extends`` reads over this vehicle's
        shipped controller.
    """
    return from_table(ControllerConfig, controller_table(path, vehicle)[0])
