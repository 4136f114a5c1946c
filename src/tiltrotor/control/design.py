"""The whole offline design (trim, inner gain, outer tube MPC), cached on disk.

The cache key is a hash of the plant parameters, the controller configuration and the package
version, so a changed vehicle, load or tuning never reuses a stale design.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..model.compiled import cache_dir
from ..model.params import PlantParameters
from ..model.plant import Plant, Trim
from .config import ControllerConfig
from .inner import InnerDesign, design_inner
from .outer import OuterDesign, design_outer

__all__ = ["ControllerDesign", "get_design", "design_key"]

#: Bumped whenever the pickled design classes change shape.
DESIGN_FORMAT = 2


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


def design_key(params: PlantParameters, config: ControllerConfig) -> str:
    blob = json.dumps(
        {
            "params": params.fingerprint(),
            "config": config.to_dict(),
            "version": __version__,
            "format": DESIGN_FORMAT,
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
    path = base / f"{key}.pkl"
    if use_cache and path.is_file():
        try:
            with open(path, "rb") as fh:
                design = pickle.load(fh)
            if isinstance(design, ControllerDesign) and design.key == key:
                return design, True
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError):
            pass  # a corrupt or outdated cache entry is recomputed
    t0 = time.perf_counter()
    trim = Plant(params).trim()
    inner = design_inner(config.inner)
    outer = design_outer(params, trim.q, config.outer)
    design = ControllerDesign(
        params=params,
        config=config,
        trim=trim,
        inner=inner,
        outer=outer,
        seconds=time.perf_counter() - t0,
        key=key,
    )
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump(design, fh)
        tmp.replace(path)
    return design, False


def tightened_bounds(design: ControllerDesign) -> dict:
    """Tightened half-widths of E and V per prediction step at zeta = 0 (for the summary)."""
    from .outer import OuterController

    ctl = OuterController(design.params, design.outer)
    iota, _ = design.outer.lpv.weights(np.zeros(2))
    sol, _, _, _ = ctl.mpc.solve_at(iota, np.zeros(10))
    return {
        "E_per_step": sol.problem.tightened_E.tolist(),
        "V_per_step": sol.problem.tightened_V.tolist(),
        "terminal_rhs_min": float(sol.problem.terminal_rhs.min()),
    }
