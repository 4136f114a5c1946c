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
