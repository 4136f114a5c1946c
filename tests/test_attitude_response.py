"""The outer model with the realised attitude response (tiltrotor.control.attitude_response):
its taps against an independent evaluation of the smooth steps, and its extended model against
the convolution it stands for."""

from __future__ import annotations

import numpy as np
import pytest

from tiltrotor.control.attitude_response import extended_model, inner_lag_taps, shaper_taps
from tiltrotor.control.shaping import smooth_step_jets

TS, RATIO = 0.012, 10


def _taps_from_smooth_steps(duration, box):
    """The period means of the reference after a unit command held for one outer period,
    written from the smooth steps themselves: each change is split into ``box`` steps started
    on consecutive inner steps, the first one step after the change (the cascade's timing)."""
    n = RATIO * 8
    t = np.arange(n + 1) * TS
    r = np.zeros(n + 1)
    for sign, t_change in ((1.0, 0.0), (-1.0, RATIO * TS)):
        for b in range(box):
            r += sign / box * smooth_step_jets(t, t_change + b * TS, duration)[:, 0]
    means = (0.5 * (r[:-1] + r[1:])).reshape(-1, RATIO).mean(axis=1)
    keep = np.flatnonzero(np.abs(means) > 1e-4)
    means = means[: keep[-1] + 1]
    return means / means.sum()


@pytest.mark.parametrize("duration, box", [(0.14, 10), (0.12, 20), (0.09, 1)])
def test_shaper_taps_are_the_period_means_of_the_smooth_steps(duration, box):
    taps = shaper_taps(duration, box, TS, RATIO)
    assert taps.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(taps, _taps_from_smooth_steps(duration, box), atol=1e-12, rtol=0)
    # box = 2 T_so / T_si averages the command over two outer periods: no response at the
    # outer Nyquist frequency
    if box * TS == pytest.approx(2 * RATIO * TS):
        assert abs(np.sum(taps * (-1.0) ** np.arange(taps.size))) < 1e-9


def test_an_inner_lag_delays_the_taps_and_keeps_their_sum():
    plain = shaper_taps(0.14, 10, TS, RATIO)
    lagged = shaper_taps(0.14, 10, TS, RATIO, lag=inner_lag_taps(20.0, 2, TS))
    assert lagged.sum() == pytest.approx(1.0, abs=1e-12)
    centre = lambda h: np.sum(np.arange(h.size) * h)  # noqa: E731
    # a critically damped 2nd-order lag at 20 rad/s delays by 2 / 20 s = 0.1 s = 0.83 T_so
    assert centre(lagged) - centre(plain) == pytest.approx(0.1 / (RATIO * TS), abs=0.05)


def test_extended_model_is_the_convolution_with_the_taps():
    rng = np.random.default_rng(3)
    v, n, m, k = 4, 10, 2, 12
    A = rng.normal(size=(v, n, n)) * 0.2
    B = rng.normal(size=(v, n, m))
    taps = np.abs(rng.normal(size=(4, m)))
    Ax, Bx = extended_model(A, B, taps)
    assert Ax.shape == (v, n + m * 3, n + m * 3)
    c = rng.normal(size=(k, m))
    for i in range(v):
        e = rng.normal(size=n)
        xi = np.concatenate([e, np.zeros(m * 3)])
        for step in range(k):
            forced = sum(taps[j] * c[step - j] for j in range(4) if step - j >= 0)
            e = A[i] @ e + B[i] @ forced
            xi = Ax[i] @ xi + Bx[i] @ c[step]
            assert np.allclose(xi[:n], e, atol=1e-10, rtol=1e-10)
    # one set of taps for both channels is the same model as the same taps per channel
    one = extended_model(A, B, taps[:, 0])
    both = extended_model(A, B, np.column_stack([taps[:, 0]] * m))
    assert all(np.array_equal(a, b) for a, b in zip(one, both, strict=True))
