"""The wind's vectorised velocity (what the compiled loop reads per block) against its
per-time form (what the Python loop reads per step)."""

import numpy as np

from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import Wind, load_scenario


def test_velocity_series_is_velocity_at_each_time(rng):
    wind_cfg = next(d for d in load_scenario("windy").disturbance if isinstance(d, Wind))
    wind = wind_cfg.prepare(load_parameters(), 5.0, 0.012, np.random.default_rng(3))
    # the loop's own grid, times between its points, and times before and past the series
    ts = np.concatenate(
        [np.arange(420) * 0.012, rng.uniform(0.0, 5.0, 200), [-1.0, -1e-9, 0.0, 7.5, 1e6]]
    )
    expected = np.array([wind.velocity(float(t)) for t in ts])
    assert np.array_equal(wind.velocity_series(ts), expected)
