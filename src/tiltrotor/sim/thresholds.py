"""Pass/fail thresholds (TOML) validated into frozen dataclasses.

The shipped ``params/thresholds.toml`` holds every bound a flight is judged by, each with its
unit and source: a run's acceptance (:func:`tiltrotor.sim.criteria.acceptance`, the report),
the robustness relaxation, the envelope's recovery and margin-case criteria, and the margins'
targets; a campaign's ``[campaign.success]`` may name any of them (``"acceptance.rms_xy"``).
``load_thresholds(path)`` reads a user's file with the same layout; every key it omits takes
the shipped value (no field has a default in code). A bad value is a
:class:`~tiltrotor._config.ConfigError` naming the field.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .._config import ConfigError, from_table, get_path, merged_over, read_toml, spec, to_table

__all__ = [
    "Acceptance",
    "Robustness",
    "Recovery",
    "MarginCases",
    "MarginTargets",
    "Thresholds",
    "default_thresholds_path",
    "thresholds_table",
    "load_thresholds",
    "shipped_thresholds",
    "threshold",
]


@dataclass(frozen=True)
class Acceptance:
    """A run's acceptance bounds, ``metric <= bound``; each field's doc is its unit."""

    rms_xy: float = spec(gt=0, doc="m")
    rms_z: float = spec(gt=0, doc="m")
    rms_psi: float = spec(gt=0, doc="rad")
    max_gamma_dev: float = spec(gt=0, doc="rad")
    E_violations: int = spec(ge=0, doc="outer steps")
    V_violations: int = spec(ge=0, doc="outer steps")
    qp_fallbacks: int = spec(ge=0, doc="outer steps")
    qp_soft_steps: int = spec(ge=0, doc="outer steps")

    def table(self) -> dict[str, tuple[float, str]]:
        """{metric: (bound, unit)}."""
        return {
            f.name: (getattr(self, f.name), f.metadata["doc"]) for f in dataclasses.fields(self)
        }


@dataclass(frozen=True)
class Robustness:
    perturbed_relax: float = spec(ge=1, doc="1: factor on the tracking bounds, perturbed plant")


@dataclass(frozen=True)
class Recovery:
    """The envelope's recovery criteria (issue 9)."""

    position_tol: float = spec(gt=0, doc="m")
    position_settle: float = spec(gt=0, doc="s")
    load_tol: float = spec(gt=0, doc="rad")
    load_settle: float = spec(gt=0, doc="s")
    gust_max_error: float = spec(gt=0, doc="m")
    mismatch_rms_xy: float = spec(gt=0, doc="m")
    mismatch_gamma_dev: float = spec(gt=0, doc="rad")


@dataclass(frozen=True)
class MarginCases:
    """The envelope's margin cases (issue 20)."""

    held_max_error: float = spec(gt=0, doc="m")
    held_psi_error: float = spec(gt=0, doc="rad")
    held_settle: float = spec(ge=0, doc="s")
    held_torque_hf_rms: float = spec(gt=0, doc="N m")
    delay_rms_xy: float = spec(gt=0, doc="m")
    sine_swing: float = spec(gt=0, doc="rad")


@dataclass(frozen=True)
class MarginTargets:
    """The margins' targets (issue 20); a disk's phase margin is below 90 deg."""

    delay_margin: float = spec(ge=0, doc="s")
    hover_gain_db: float = spec(ge=0, doc="dB")
    hover_phase_deg: float = spec(ge=0, lt=90, doc="deg")
    gain_db: float = spec(ge=0, doc="dB")
    phase_deg: float = spec(ge=0, lt=90, doc="deg")


@dataclass(frozen=True)
class Consistency:
    """The estimator's consistency (issue 32): the NEES's interval and how often it holds."""

    settle: float = spec(ge=0, doc="s: the filter's start, left out")
    probability: float = spec(gt=0, lt=1, doc="1: the two-sided chi-square interval's")
    inside_fraction: float = spec(gt=0, le=1, doc="1: of the samples, pooled over flights")


@dataclass(frozen=True)
class Thresholds:
    acceptance: Acceptance
    robustness: Robustness
    recovery: Recovery
    margin_cases: MarginCases
    margins: MarginTargets
    consistency: Consistency

    @property
    def tracking_bounds(self) -> dict[str, float]:
        """The paper scenario's tracking bounds: the first four acceptance bounds."""
        return {
            k: getattr(self.acceptance, k) for k in ("rms_xy", "rms_z", "rms_psi", "max_gamma_dev")
        }


def default_thresholds_path() -> Path:
    return Path(str(resources.files("tiltrotor") / "params" / "thresholds.toml"))


def thresholds_table(path: str | Path | None = None) -> tuple[dict, list[str]]:
    """The thresholds table a file gives: its keys over the shipped ``params/thresholds.toml``,
    and the dotted keys the file set."""
    data = read_toml(default_thresholds_path())
    if path is None:
        return data, []
    try:
        return merged_over(data, read_toml(path))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_thresholds(path: str | Path | None = None) -> Thresholds:
    """Load and validate the thresholds: a user's file (every key it omits takes the shipped
    value) or the shipped ones.

    Raises
    ------
    ConfigError
        One line naming the file and the field (``acceptance.rms_xy: must be > 0, got -1``).
    """
    table, _ = thresholds_table(path)
    try:
        return from_table(Thresholds, table)
    except ConfigError as exc:
        raise ConfigError(f"{path or default_thresholds_path()}: {exc}") from None


@functools.cache
def shipped_thresholds() -> Thresholds:
    """The shipped thresholds (read once)."""
    return load_thresholds()


def vehicle_thresholds_path(params) -> Path | None:
    """The shipped thresholds file a vehicle is judged by when none is named:
    ``params/hardware-thresholds.toml`` for a vehicle whose tilt servos take angles, else None
    (the shipped ones)."""
    from ..model.params import PositionServo

    if isinstance(params.tilt, PositionServo):
        return default_thresholds_path().parent / "hardware-thresholds.toml"
    return None


def vehicle_thresholds(params) -> Thresholds:
    """The thresholds ``params`` (a :class:`~tiltrotor.model.params.PlantParameters`) is judged
    by when none are named (:func:`vehicle_thresholds_path`)."""
    path = vehicle_thresholds_path(params)
    return shipped_thresholds() if path is None else load_thresholds(path)


def threshold(name: str, thresholds: Thresholds | None = None) -> float:
    """The threshold at the dotted ``name`` (``"acceptance.rms_xy"``) of ``thresholds`` (the
    shipped ones by default); a :class:`ConfigError` names it if there is none."""
    value = get_path(to_table(thresholds or shipped_thresholds()), name)
    if isinstance(value, dict):
        raise ConfigError(f"{name}: a section of the thresholds, not a threshold")
    return value
