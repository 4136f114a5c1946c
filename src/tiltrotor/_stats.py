"""Statistics shared across layers (the PRS certificates of :mod:`tiltrotor.control.prs`, the
chance-constraint and filter-consistency metrics of :mod:`tiltrotor.sim.criteria`, the
estimator's gates)."""

from __future__ import annotations

__all__ = ["CONFIDENCE", "chi2_quantile", "clopper_pearson"]

#: Confidence of the Clopper-Pearson intervals.
CONFIDENCE = 0.95


def clopper_pearson(k, n, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial proportion k / n at ``confidence``
    (NaN for n = 0)."""
    k, n = int(k), int(n)
    if n <= 0:
        return float("nan"), float("nan")
    from scipy import stats  # here: two seconds of imports, for a campaign's tables only

    a = 0.5 * (1.0 - confidence)
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi


def chi2_quantile(probability, dof):
    """The chi-square quantile: ``scipy.stats.chi2.ppf(probability, dof)``, computed as that
    does (2 gammaincinv(dof / 2, probability), the same numbers) without importing
    ``scipy.stats``, 1-2 s of imports in every process that flies with an estimator."""
    import numpy as np
    from scipy.special import gammaincinv

    return 2.0 * gammaincinv(0.5 * np.asarray(dof, dtype=float), probability)
