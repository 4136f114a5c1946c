"""The scenario's sensor chain (issue 31, item 3): rates, transport delays in ms, jitter and
low-pass filters per measurement group, in both loops.

Oracles: signals whose delayed, sampled value is known in closed form (a ramp: linear
interpolation is exact on it), scipy's own filter (``lfilter`` on the same coefficients and the
analogue Butterworth's group delay), and the Python loop against the compiled one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from tiltrotor._config import ConfigError, from_table
from tiltrotor.model.sensing import GROUPS, biquad, group_delay_ms
from tiltrotor.scenario import load_scenario
from tiltrotor.scenario.measurement import Measurement
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.sensor_chain import SensorChain, reading_lags

TS, H = 0.012, 0.003  # the shipped inner period and the paper scenario's plant step [s]


def chain_on(signal, entries, n=200, rng=None):
    """Readings (n, 20) of a chain fed signal(t) (20,) at every plant step."""
    rng = rng or np.random.default_rng(0)
    chain = SensorChain(tuple(entries), n, TS, H, rng)
    chain.reset(signal(0.0))
    out = np.empty((n, 20))
    sub = round(TS / H)
    for k in range(n):
        out[k] = chain.read(k)
        for j in range(1, sub + 1):
            chain.push(signal(k * TS + j * H))
    return out


def ramp(t):
    return np.full(20, max(t, 0.0))  # at rest (0) before the start, as the chain assumes


@pytest.mark.parametrize("delay_ms", [0.0, 3.0, 4.5, 10.0, 13.7, 30.0])
def test_a_transport_delay_reads_the_signal_that_long_ago(delay_ms):
    m = Measurement(group="all", delay_ms=delay_ms)
    got = chain_on(ramp, [m])
    t = np.arange(got.shape[0]) * TS
    want = np.maximum(t - delay_ms / 1e3, 0.0)
    assert np.allclose(got, want[:, None], rtol=0, atol=1e-12)


@pytest.mark.parametrize("rate_hz,delay_ms", [(100.0, 0.0), (250.0, 2.0), (40.0, 7.0)])
def test_a_sample_rate_holds_the_newest_sample_that_has_arrived(rate_hz, delay_ms):
    m = Measurement(group="velocity", rate_hz=rate_hz, delay_ms=delay_ms)
    got = chain_on(ramp, [m])
    t = np.arange(got.shape[0]) * TS
    period = 1.0 / rate_hz
    # the newest sample m / rate with m / rate + delay <= t
    taken = np.floor((t - delay_ms / 1e3) / period + 1e-9) * period
    want = np.maximum(taken, 0.0)
    cols = list(GROUPS["velocity"])
    assert np.allclose(got[:, cols], want[:, None], rtol=0, atol=1e-12)
    others = [i for i in range(20) if i not in cols]
    assert np.allclose(got[:, others], t[:, None], rtol=0, atol=1e-12)  # exact, on time


def test_jitter_keeps_each_reading_within_its_bounds_and_is_seeded():
    m = Measurement(group="all", delay_ms=8.0, jitter_ms=3.0, rate_hz=200.0)
    lags = [reading_lags(m, 5000, TS, H, np.random.default_rng(s)) * H for s in (1, 1, 2)]
    assert np.array_equal(lags[0], lags[1]) and not np.array_equal(lags[0], lags[2])
    lag = lags[0]
    assert lag.min() >= (8.0 - 3.0) / 1e3 - 1e-12
    assert lag.max() <= (8.0 + 3.0) / 1e3 + 1.0 / 200.0 + 1e-12
    # without a rate every reading has its own delay, spread over [d - j, d + j]
    c = (
        reading_lags(
            Measurement(group="all", delay_ms=8.0, jitter_ms=3.0),
            5000,
            TS,
            H,
            np.random.default_rng(3),
        )
        * H
    )
    assert c.min() >= 5e-3 - 1e-12 and c.max() <= 11e-3 + 1e-12
    assert abs(c.mean() - 8e-3) < 0.1e-3 and c.std() > 1e-3


@pytest.mark.parametrize("order,cutoff", [(1, 30.0), (2, 40.0), (2, 100.0)])
def test_the_filter_is_scipys_butterworth_at_the_plant_step(order, cutoff):
    coeffs = biquad(order, cutoff, H)
    b, a = scipy.signal.butter(order, cutoff, fs=1.0 / H)
    rng = np.random.default_rng(4)
    u = rng.standard_normal(400)
    m = Measurement(group="body_rates", filter_order=order, filter_cutoff_hz=cutoff)
    chain = SensorChain((m,), 1, TS, H, rng)
    chain.reset(np.zeros(20))
    got = []
    for v in u:
        chain.push(np.full(20, v))
        got.append(chain._history[chain._head].copy())  # the filtered row just written
    got = np.array(got)
    want = scipy.signal.lfilter(b, a, u)
    assert np.allclose(got[:, 13], want, rtol=0, atol=1e-12)
    assert np.array_equal(got[:, 0], u)  # an unfiltered group passes through
    assert coeffs[:3].sum() / (1 + coeffs[3:].sum()) == pytest.approx(1.0, abs=1e-12)


def test_px4s_gyro_filter_delays_the_rates_by_its_group_delay():
    """A 2nd-order 40 Hz Butterworth: sqrt(2) / (2 pi 40) = 5.6 ms at low frequency (the
    issue's figure), measured on a slow sine through the chain."""
    assert group_delay_ms(2, 40.0) == pytest.approx(5.63, abs=0.01)
    m = Measurement(group="body_rates", filter_order=2, filter_cutoff_hz=40.0)
    f = 1.0  # [Hz]
    n = 400
    got = chain_on(lambda t: np.full(20, math.sin(2 * math.pi * f * t)), [m], n=n)
    t = np.arange(n) * TS
    keep = t > 1.0
    # the delay that best explains the output: a least-squares phase fit
    c, s = np.cos(2 * math.pi * f * t[keep]), np.sin(2 * math.pi * f * t[keep])
    (a, b), *_ = np.linalg.lstsq(np.column_stack([s, c]), got[keep, 13], rcond=None)
    delay = -math.atan2(b, a) / (2 * math.pi * f)
    # the digital filter's own delay at 1 Hz (scipy), within 5 % of the analogue one: the
    # bilinear transform at the 3 ms plant step shortens it a little
    b_, a_ = scipy.signal.butter(2, 40.0, fs=1.0 / H)
    digital = scipy.signal.group_delay((b_, a_), w=[f], fs=1.0 / H)[1][0] * H * 1e3
    assert delay * 1e3 == pytest.approx(digital, rel=1e-3)
    assert digital == pytest.approx(group_delay_ms(2, 40.0), rel=0.05)


def test_a_later_entry_overrides_an_earlier_one_for_its_group():
    entries = [Measurement(group="all", delay_ms=6.0), Measurement(group="tilt", delay_ms=0.0)]
    got = chain_on(ramp, entries)
    t = np.arange(got.shape[0]) * TS
    assert np.allclose(got[:, 6:8], t[:, None], atol=1e-12)
    assert np.allclose(got[:, 0], np.maximum(t - 6e-3, 0), atol=1e-12)


def _with_chain(entries, duration=1.5, offset=(0.0, 0.0, 0.0)):
    d = load_scenario().shortened(duration).to_dict()
    d["measurement"] = entries
    d["initial"]["position"] = list(offset)
    return from_table(Scenario, d)


@pytest.mark.parametrize(
    "entry,field",
    [
        ({"group": "gyro"}, "measurement[0].group"),
        ({"group": "all", "delay_ms": 1.0, "jitter_ms": 2.0}, "measurement[0].jitter_ms"),
        ({"group": "all", "filter_order": 2}, "measurement[0].filter_cutoff_hz"),
        (
            {"group": "all", "filter_order": 3, "filter_cutoff_hz": 10},
            "measurement[0].filter_order",
        ),
        (
            {"group": "all", "filter_order": 2, "filter_cutoff_hz": 400},
            "measurement[0].filter_cutoff_hz",
        ),
        ({"group": "all", "rate_hz": 5000.0}, "measurement[0].rate_hz"),
        ({"group": "all", "rate_hz": 0.5}, "measurement[0].rate_hz"),
        ({"group": "all", "delay_ms": 2000.0}, "measurement[0].delay_ms"),
        ({"group": "all", "delay_ms": float("nan")}, "measurement[0].delay_ms"),
    ],
)
def test_bad_measurement_entries_name_their_field(entry, field):
    with pytest.raises(ConfigError, match=rf"^{re_escape(field)}:"):
        _with_chain([entry])


def re_escape(s):
    import re

    return re.escape(s)


def test_both_loops_fly_a_chain_alike_and_the_draws_are_seeded():
    entries = [
        {"group": "all", "delay_ms": 2.0, "jitter_ms": 1.0, "rate_hz": 250.0},
        {"group": "body_rates", "delay_ms": 1.5, "filter_order": 2, "filter_cutoff_hz": 60.0},
        {
            "group": "position",
            "delay_ms": 5.0,
            "rate_hz": 100.0,
            "filter_order": 1,
            "filter_cutoff_hz": 30.0,
        },
    ]
    sc = _with_chain(entries, offset=(0.2, -0.1, 0.05))  # a recovery: the chain has work
    py = run_closed_loop(sc, loop="python")
    c = run_closed_loop(sc, loop="compiled")
    again = run_closed_loop(sc, loop="compiled")
    assert (py.meta["loop"], c.meta["loop"]) == ("python", "compiled")
    for key in ("x", "u"):
        scale = np.maximum(np.max(np.abs(py[key]), axis=0), 1.0)
        assert np.all(np.abs(py[key] - c[key]) <= 1e-9 * scale), key
    assert np.array_equal(c["x"], again["x"])
    plain = run_closed_loop(_with_chain([], offset=(0.2, -0.1, 0.05)), loop="compiled")
    assert np.max(np.abs(plain["x"] - c["x"])) > 1e-4  # the chain acts
