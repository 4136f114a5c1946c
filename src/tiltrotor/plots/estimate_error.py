"""The estimation error of a run flown through an estimator, with its 3-sigma band: what the
``estimation`` figure (matplotlib) and the report's figure (plotly) both draw.

The error is the estimate the controller read (``x_estimate``) minus the plant state (``x``) at
the same sample; the band is three times the square root of the estimator's own covariance
diagonal (``estimate_variance``) there. A consistent estimator keeps its error inside the band
almost always (99.7 % for a Gaussian error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.layout import GAMMA_1, GAMMA_2, PSI, X, Y, Z
from ..sim.results import Results

#: The states drawn: the position, the yaw and the load's angles (no sensor measures those
#: without a load encoder), as (layout index, name, unit).
DRAWN_STATES = (
    (X, "x", "m"),
    (Y, "y", "m"),
    (Z, "z", "m"),
    (PSI, "psi", "rad"),
    (GAMMA_1, "gamma_1", "rad"),
    (GAMMA_2, "gamma_2", "rad"),
)

#: The band's width in standard deviations.
SIGMAS = 3.0


@dataclass(frozen=True)
class EstimationError:
    """The drawn states' estimation error and band, at the samples where both are finite.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times [s].
    error : ndarray, shape (n, 6)
        Estimate minus truth, per :data:`DRAWN_STATES` (their units).
    band : ndarray, shape (n, 6)
        :data:`SIGMAS` times the estimator's standard deviation (the same units).
    names, units : tuple of str
        The drawn states' names and units.
    """

    t: np.ndarray
    error: np.ndarray
    band: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]

    def inside_fraction(self) -> np.ndarray:
        """Per state, the fraction of samples whose error is inside the band, shape (6,)."""
        return np.mean(np.abs(self.error) <= self.band, axis=0)


def has_estimate(res: Results) -> bool:
    """Whether the run logged an estimate with its covariance (flown through an estimator)."""
    a = res.arrays
    return (
        "x_estimate" in a
        and "estimate_variance" in a
        and bool(np.isfinite(a["estimate_variance"]).any())
    )


def estimation_error(res: Results) -> EstimationError:
    """The error and band of :data:`DRAWN_STATES` (see the module docstring)."""
    a = res.arrays
    idx = [i for i, _, _ in DRAWN_STATES]
    error = a["x_estimate"][:, idx] - a["x"][:, idx]
    variance = a["estimate_variance"][:, idx]
    ok = (
        np.isfinite(error).all(axis=1)
        & np.isfinite(variance).all(axis=1)
        & (variance >= 0).all(axis=1)
    )
    return EstimationError(
        t=a["t"][ok],
        error=error[ok],
        band=SIGMAS * np.sqrt(variance[ok]),
        names=tuple(n for _, n, _ in DRAWN_STATES),
        units=tuple(u for _, _, u in DRAWN_STATES),
    )
