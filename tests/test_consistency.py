"""The estimator's consistency (issue 32): the plant state's NEES the loops log against the true
state (``nees_state``: :func:`tiltrotor.model.estimation.nees_function`, compiled into both
loops), the metrics a run reports of it and the pooling of a campaign's flights. References:
numpy's solve of e^T P^-1 e, seeded chi-square draws, and the Python filter's own covariance."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from tiltrotor.campaign import consistency_table
from tiltrotor.model.estimation import NE, augmented_size, nees_function
from tiltrotor.model.layout import NX
from tiltrotor.model.params import load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.criteria import chi_square_interval, estimation_metrics
from tiltrotor.sim.estimator import ExtendedKalmanFilter
from tiltrotor.sim.thresholds import shipped_thresholds


@pytest.mark.parametrize("actuated", [False, True])
def test_the_nees_function_is_the_quadratic_form_of_the_state_block(actuated):
    rng = np.random.default_rng(7)
    f, ne = nees_function(actuated), augmented_size(actuated)
    for _ in range(5):
        A = rng.standard_normal((ne, ne))
        P = A @ A.T / ne + 1e-6 * np.eye(ne)  # condition numbers up to about 1e7
        xe, x = rng.standard_normal(ne), rng.standard_normal(NX)
        e = xe[:NX] - x
        ref = e @ np.linalg.solve(P[:NX, :NX], e)
        assert float(f(xe, P, x)) == pytest.approx(ref, rel=1e-9)
    P = np.eye(ne)
    P[3, 3] = -1.0  # not positive definite: no number
    assert math.isnan(float(f(np.ones(ne), P, np.zeros(NX))))


def _arrays(nees: np.ndarray, dt: float = 0.012) -> dict:
    n = nees.size
    x = np.zeros((n, NX))
    xe = x.copy()
    xe[:, 0], xe[:, 5] = 0.003, 0.004  # x and yaw errors
    return {"t": np.arange(n) * dt, "x": x, "x_estimate": xe, "nees_state": nees}


def test_the_metrics_count_the_nees_inside_its_interval_after_the_start():
    c = shipped_thresholds().consistency
    lo, hi = chi_square_interval(NX, c.probability)
    ref_lo, ref_hi = scipy.stats.chi2.ppf([0.025, 0.975], NX)
    assert (lo, hi) == pytest.approx((ref_lo, ref_hi), rel=1e-12)
    rng = np.random.default_rng(3)
    n = 20000
    nees = rng.chisquare(NX, n)
    settle = int(round(c.settle / 0.012))
    nees[:settle] = 1e6  # the start is left out
    nees[settle + 5] = np.nan  # a step with no estimate is not a sample
    m = estimation_metrics(_arrays(nees), {})
    kept = nees[settle:]
    kept = kept[np.isfinite(kept)]
    assert m["nees_samples"] == kept.size == n - settle - 1
    assert m["nees_state_inside"] == np.mean((kept >= lo) & (kept <= hi))
    # a consistent filter's samples: 95 %, to 4 binomial standard deviations
    assert abs(m["nees_state_inside"] - c.probability) < 4 * math.sqrt(0.05 * 0.95 / kept.size)
    assert m["nees_state_mean"] == pytest.approx(NX, rel=0.02)
    assert m["estimate_rms_xy"] == pytest.approx(0.003, rel=1e-12)
    assert m["estimate_rms_psi"] == pytest.approx(0.004, rel=1e-12)
    # an overconfident filter (its P a quarter of the error's): NEES 4 x, mostly outside
    m4 = estimation_metrics(_arrays(4 * rng.chisquare(NX, n)), {})
    assert m4["nees_state_inside"] < 0.05 and m4["nees_state_mean"] == pytest.approx(80, rel=0.02)


def test_a_run_without_an_estimator_reports_no_consistency():
    arrays = _arrays(np.ones(10))
    del arrays["x_estimate"], arrays["nees_state"]
    m = estimation_metrics(arrays, {})
    assert m["nees_samples"] == 0
    assert all(math.isnan(m[k]) for k in m if k != "nees_samples")


def test_the_campaign_pools_the_flights_by_their_samples():
    df = pd.DataFrame(
        {
            "controller": ["tube", "tube", "tube", "lqr"],
            "nees_samples": [1000, 3000, 0, 500],
            "nees_state_inside": [0.80, 0.96, np.nan, 0.5],
            "nees_state_mean": [22.0, 19.0, np.nan, 40.0],
        }
    )
    t = consistency_table(df).set_index("controller")
    assert t.loc["tube", "flights"] == 2 and t.loc["tube", "samples"] == 4000
    assert t.loc["tube", "inside_fraction"] == pytest.approx((800 + 2880) / 4000, rel=1e-12)
    assert t.loc["tube", "nees_mean"] == pytest.approx((22000 + 57000) / 4000, rel=1e-12)
    assert t.loc["tube", "least_flight"] == 0.80 and bool(t.loc["tube", "meets"])
    assert not bool(t.loc["lqr", "meets"])
    assert consistency_table(pd.DataFrame({"controller": ["tube"]})).empty


class _Recorded(ExtendedKalmanFilter):
    """The built-in filter, keeping each step's estimate and covariance (the Python loop)."""

    def reset(self, trim):
        super().reset(trim)
        self.posts = []

    def step(self, t, y, u):
        out = super().step(t, y, u)
        self.posts.append(self.posterior())
        return out


def test_the_logged_nees_is_the_filter_s_error_against_the_flown_state():
    """The NEES a step logs (every ``nees_every``-th from the first, NaN between) is e^T P^-1 e
    of that step's estimate and covariance against the true state of the same step (not the
    step before or after), by numpy."""
    sc = load_scenario("paper-mocap").shortened(1.2)
    sc = dataclasses.replace(sc, estimator=dataclasses.replace(sc.estimator, nees_every=3))
    ekf = _Recorded(sc.estimator, sc.sensors(), load_parameters(), 0.012)
    res = run_closed_loop(sc, estimator=ekf)
    x, nees = res["x"], res["nees_state"]
    assert len(ekf.posts) == x.shape[0] - 1 and np.isnan(nees[-1])
    for k, (xe, P) in enumerate(ekf.posts):
        if k % 3:
            assert np.isnan(nees[k]), k
            continue
        e = xe[:NX] - x[k]
        ref = e @ np.linalg.solve(P[:NX, :NX], e)
        assert nees[k] == pytest.approx(ref, rel=1e-8), k
    assert P.shape == (NE, NE)
    assert np.isfinite(nees).sum() == math.ceil((x.shape[0] - 1) / 3)


def test_the_shipped_filter_is_consistent_on_the_paper_square_and_deterministic():
    """Three seeds of the paper square on mocap-lab (20 s, compiled; the campaign
    ``consistency`` flies 100 of 50 s): the NEES inside its 95 % interval on at least 85 % of
    the pooled samples (measured 0.89-0.95 per 50 s flight, 0.916 over seeds 2-9), its mean
    within 25 % of the 20 degrees of freedom (an underconfident filter's was 15); the same seed
    logs the same NEES."""
    base = load_scenario("paper-mocap").shortened(20.0)
    runs = []
    for seed in range(3):
        sc = dataclasses.replace(base, simulation=dataclasses.replace(base.simulation, seed=seed))
        runs.append(run_closed_loop(sc, loop="compiled"))
    m = [r.metrics for r in runs]
    n = np.array([v["nees_samples"] for v in m], dtype=float)
    inside = np.sum([v["nees_state_inside"] for v in m] * n) / n.sum()
    mean = np.sum([v["nees_state_mean"] for v in m] * n) / n.sum()
    assert inside >= 0.85, inside
    assert abs(mean - NX) <= 0.25 * NX, mean
    again = run_closed_loop(
        dataclasses.replace(base, simulation=dataclasses.replace(base.simulation, seed=0)),
        loop="compiled",
    )
    np.testing.assert_array_equal(again["nees_state"], runs[0]["nees_state"])
