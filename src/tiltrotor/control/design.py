"""The whole offline design (trim, inner gain, outer tube MPC), cached on disk.

The cache key is a hash of the plant parameters, the controller configuration, the package
version and the package's source files, so a changed vehicle, load, tuning or code never reuses a
stale design. Designs are stored as data (:mod:`tiltrotor._codec`, an ``.npz`` of JSON and
arrays, verified by :mod:`tiltrotor.build.cache`); loading one never executes code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from .._codec import CodecError, dumps, loads
from ..build.cache import (
    cache_dir,
    discard,
    exclusive,
    read_verified,
    source_hash,
    write_verified,
)
from ..build.progress import stage
from ..model.params import (
    FirstOrderResponse,
    PlantParameters,
    PositionServo,
    RotorLag,
    SecondOrderResponse,
    TorqueServo,
)
from ..model.plant import Plant, Trim
from .config import ControllerConfig, InnerConfig, OuterConfig
from .inner import InnerDesign, design_inner
from .invariant import RPIResult
from .lmi import MixedH2HinfDesign, OuterLyapunovDesign
from .outer import OuterDesign, design_outer
from .outer_model import OuterLPV
from .polytope import Box, Polytope
from .prs import PRSResult
from .servo_inner import design_servo_inner, uses_servo_inner

__all__ = ["ControllerDesign", "get_design", "design_key", "DESIGN_TYPES"]


@dataclass(frozen=True)
class ControllerDesign:
    """Everything the cascade needs offline."""

    params: PlantParameters
    config: ControllerConfig
    trim: Trim
    inner: InnerDesign
    outer: OuterDesign
    seconds: float
    key: str

    def summary(self) -> dict:
        """Outer summary keys at the top level (``tiltrotor design --json``) plus the inner one."""
        out = self.outer.summary()
        out["inner"] = self.inner.summary()
        out["design_seconds"] = self.seconds
        out["cache_key"] = self.key
        return out


#: The only classes a stored design may contain (the decoder's allow-list).
DESIGN_TYPES = (
    ControllerDesign,
    PlantParameters,
    RotorLag,
    TorqueServo,
    PositionServo,
    FirstOrderResponse,
    SecondOrderResponse,
    ControllerConfig,
    InnerConfig,
    OuterConfig,
    Trim,
    InnerDesign,
    MixedH2HinfDesign,
    OuterDesign,
    OuterLPV,
    OuterLyapunovDesign,
    RPIResult,
    Polytope,
    Box,
    PRSResult,
)


#: Keys of the inner and outer configurations no offline design reads (the run reads them from
#: its own configuration): a change of them reuses the cached design.
RUN_TIME_KEYS = ("predict_steps", "predict_substeps", "predict_measured_delay")
OUTER_RUN_TIME_KEYS = ("soft_penalty", "disturbance_gain", "rate_limit", "rate_weight")


def design_key(params: PlantParameters, config: ControllerConfig) -> str:
    """Hash of everything a design depends on: parameters, configuration (less
    :data:`RUN_TIME_KEYS`), version, source."""
    table = config.to_dict()
    table["inner"] = {k: v for k, v in table["inner"].items() if k not in RUN_TIME_KEYS}
    table["outer"] = {k: v for k, v in table["outer"].items() if k not in OUTER_RUN_TIME_KEYS}
    blob = json.dumps(
        {
            "params": params.fingerprint(),
            "config": table,
            "version": __version__,
            "source": source_hash(),
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def get_design(
    params: PlantParameters,
    config: ControllerConfig,
    use_cache: bool = True,
    directory: str | Path | None = None,
) -> tuple[ControllerDesign, bool]:
    """The design for (params, config), from the cache when present. Returns (design, cached).

    ``directory`` defaults to ``<cache_dir()>/designs``.
    """
    key = design_key(params, config)
    base = Path(directory) if directory is not None else cache_dir() / "designs"
    path = base / f"{key}.npz"
    if not use_cache:
        return _compute_design(params, config, key), False
    with exclusive(path):  # one process designs, the others wait and read it
        design, cached = _cached_design(params, config, key, path)
    return _with_run_time_keys(design, config), cached


def _with_run_time_keys(design: ControllerDesign, config: ControllerConfig) -> ControllerDesign:
    """The design with the configuration asked for: a cached design may have been computed
    for a configuration that differs only in :data:`RUN_TIME_KEYS` (and
    :data:`OUTER_RUN_TIME_KEYS`), which its own copies of the
    configuration must not carry into the run."""
    if design.config == config:
        return design
    inner = dataclasses.replace(design.inner, config=config.inner)
    outer = dataclasses.replace(design.outer, config=config.outer)
    return dataclasses.replace(design, config=config, inner=inner, outer=outer)


def _cached_design(params, config, key, path) -> tuple[ControllerDesign, bool]:
    data = read_verified(path, "design")
    if data is not None:
        try:
            design = loads(data, DESIGN_TYPES)
            if not isinstance(design, ControllerDesign) or design.key != key:
                raise CodecError("the stored design has another key")
            return design, True
        except Exception as exc:  # noqa: BLE001 - any decode failure (BadZipFile, EOFError...)
            # Verified bytes that still do not decode: written by incompatible code.
            discard(path, f"unusable cached design: {type(exc).__name__}: {exc}")
    design = _compute_design(params, config, key)
    write_verified(path, dumps(design, DESIGN_TYPES))
    return design, False


def _compute_design(params: PlantParameters, config: ControllerConfig, key: str):
    t0 = time.perf_counter()
    trim = Plant(params).trim()
    with stage("design: inner loop (mixed H2/Hinf LMIs)"):
        # position servos: the same LMIs on the error model that keeps the actuators' dynamics
        inner = (
            design_servo_inner(params, config.inner)
            if uses_servo_inner(params)
            else design_inner(config.inner)
        )
    with stage("design: outer loop (LMIs (24)-(25), terminal set (30))"):
        outer = design_outer(params, trim.q, config.outer)
    return ControllerDesign(
        params=params,
        config=config,
        trim=trim,
        inner=inner,
        outer=outer,
        seconds=time.perf_counter() - t0,
        key=key,
    )


def design_mpc(design: ControllerDesign):
    """The design's online tube MPC (:class:`~tiltrotor.control.mpc.TubeMPC`), for analyses of
    its QP (feasible sets, tightening)."""
    from .outer import OuterController

    return OuterController(design.params, design.outer).mpc


def tightened_bounds(design: ControllerDesign) -> dict:
    """Tightened half-widths of E and V per prediction step at zeta = 0 (for the summary)."""
    iota, _ = design.outer.lpv.weights(np.zeros(2))
    mpc = design_mpc(design)  # its state: the error (10,), with the response model and more
    sol, _, _, _ = mpc.solve_at(iota, np.zeros(mpc.n))
    return {
        "E_per_step": sol.problem.tightened_E.tolist(),
        "V_per_step": sol.problem.tightened_V.tolist(),
        "terminal_rhs_min": float(sol.problem.terminal_rhs.min()),
    }
