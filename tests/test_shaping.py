"""The smooth-step shaper against its definition: a superposition of C4 smooth steps, one per
command change (split over ``box`` steps), each evaluated on its own by ``smooth_step``."""

import numpy as np
import pytest

from tiltrotor.control.shaping import SmoothStepShaper, smooth_step


def _oracle(commands, start, duration, Ts, box):
    """State after each step, summed entry by entry from the definition."""
    entries, target, out = [], np.array(start, dtype=float), []
    for k, u in enumerate(commands):
        t = k * Ts
        if np.any(u != target):
            entries += [(t + i * Ts, (u - target) / box) for i in range(box)]
            target = u
        st = np.zeros((2, 5))
        st[:, 0] = start
        for t0, d in entries:
            st += np.outer(d, smooth_step(t + Ts, t0, duration, 5))
        out.append(st)
    return out


@pytest.mark.parametrize("duration, box", [(0.14, 10), (0.05, 1), (0.3, 3)])
def test_shaper_is_the_superposition_of_smooth_steps(duration, box):
    rng = np.random.default_rng(2)
    Ts, start = 0.012, np.array([0.01, -0.02])
    commands = []
    u = start.copy()
    for k in range(300):
        if k % 10 == 0 and rng.random() < 0.7:  # changes at the outer rate, sometimes none
            u = u + rng.normal(scale=0.1, size=2)
        commands.append(u.copy())
    shaper = SmoothStepShaper(duration, Ts, 2, box)
    shaper.reset(start)
    for k, (u, ref) in enumerate(
        zip(commands, _oracle(commands, start, duration, Ts, box), strict=True)
    ):
        st = shaper.step(u)
        # per derivative order, relative to its largest value (the 4th derivative of a fast
        # step is ~1e3 rad/s^4 and sums ten degree-9 polynomials)
        scale = np.maximum(np.abs(ref).max(axis=0), 1.0)
        assert np.all(np.abs(st - ref) <= 1e-10 * scale), f"step {k}"
    # settled: the last command with zero derivatives, and nothing left running
    for _ in range(int(np.ceil((duration + box * Ts) / Ts)) + 1):
        st = shaper.step(commands[-1])
    np.testing.assert_allclose(st[:, 0], commands[-1], atol=1e-12)
    np.testing.assert_allclose(st[:, 1:], 0.0, atol=1e-12)
    assert shaper._t0.size == 0


@pytest.mark.parametrize("r", [4, 6])
def test_the_step_polynomial_is_a_smooth_step_of_its_order(r):
    from tiltrotor.control.shaping import step_polynomial

    S = step_polynomial(r)
    assert S.degree() == 2 * r + 1
    assert S(0.0) == 0.0 and S(1.0) == pytest.approx(1.0, abs=1e-12)
    for k in range(1, r + 1):  # derivatives 1..r vanish at both ends, the next does not
        assert S.deriv(k)(0.0) == 0.0 and S.deriv(k)(1.0) == pytest.approx(0.0, abs=1e-9)
    assert abs(S.deriv(r + 1)(0.0)) > 1.0


def test_the_peaks_are_the_maxima_of_the_derivatives():
    from tiltrotor.control.shaping import SMOOTH_STEP, SMOOTH_STEP_PEAKS, peak_derivatives

    assert SMOOTH_STEP_PEAKS[0] == 1.0
    assert SMOOTH_STEP_PEAKS[1] == 315 / 128  # s'(1/2) = 630 / 2^8, exactly
    # against a dense grid (independent of the root finding): never below it but by the
    # rounding of its float evaluation, and close
    tau = np.linspace(0.0, 1.0, 200_001)
    grid = [np.abs(SMOOTH_STEP.deriv(k)(tau)).max() for k in range(5)]
    assert np.all(SMOOTH_STEP_PEAKS >= np.array(grid) * (1 - 1e-12))  # float evaluation
    np.testing.assert_allclose(SMOOTH_STEP_PEAKS, grid, rtol=1e-9)
    # a polynomial whose maximum is inside, at a root of the derivative: 4 tau (1 - tau)
    np.testing.assert_allclose(
        peak_derivatives(np.polynomial.Polynomial([0.0, 4.0, -4.0]), 2), [1.0, 4.0]
    )


def test_one_evaluation_for_a_time_and_many():
    from tiltrotor.control.shaping import smooth_step_jets

    t = np.linspace(-0.5, 2.5, 301)
    many = smooth_step_jets(t, 0.2, 2.0, per_time=True)
    one = np.array([smooth_step_jets([ti], 0.2, 2.0, per_time=True)[0] for ti in t])
    np.testing.assert_array_equal(many, one)  # the same bits
    # the batched matrix product agrees to rounding (the 4th derivative sums terms of 1e5 that
    # cancel), and the scalar form is its row
    batched = smooth_step_jets(t, 0.2, 2.0)
    np.testing.assert_allclose(batched, many, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(smooth_step(1.3, 0.2, 2.0), smooth_step_jets([1.3], 0.2, 2.0)[0])
    # before: 0, after: 1, both with zero derivatives; the derivatives are those of the value
    np.testing.assert_array_equal(many[t <= 0.2], 0.0)
    np.testing.assert_array_equal(many[t >= 2.2], np.tile([1.0, 0, 0, 0, 0], ((t >= 2.2).sum(), 1)))
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(many[:, 0], dt)[1:-1], many[1:-1, 1], atol=2e-4)
