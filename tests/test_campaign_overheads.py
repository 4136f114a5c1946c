"""What a campaign's flight computes outside its loop, made cheaper (issue 33) without changing
a number: each fast path against the computation it replaces, bit for bit, and each per-process
cache against a fresh computation."""

import math
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.signal

from tiltrotor.interfaces import ConformanceError, check_controller_once
from tiltrotor.model.kinematics import equivalent_load_angle_series
from tiltrotor.scenario import wind
from tiltrotor.scenario.references import SquareReference, _square_samples
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim import results
from tiltrotor.sim.criteria import SWING_ROWS, load_swing_series


@pytest.mark.parametrize("n", [0, 1, SWING_ROWS - 1, SWING_ROWS, 2 * SWING_ROWS + 3])
def test_compiled_load_angles_equal_the_virtual_machine(n):
    """The compiled map gives CasADi's VM's load angles bit for bit, the padded last call
    included, on states far from hover (large angles, every quadrant)."""
    rng = np.random.default_rng(n)
    x = rng.normal(scale=0.8, size=(n, 20))
    for att, rope in (((0.0, 0.0), 1.0), ((0.03, -0.11), 1.37)):
        fast = load_swing_series(x, att, rope)
        assert fast.shape == (n, 2)
        assert np.array_equal(fast, equivalent_load_angle_series(x, att, rope))


def _dryden_reference(n, dt, airspeed, intensity, height, rng):
    """The turbulence as it was computed before the filter cache: scipy's zero-order hold on
    the default BLAS threads, for every series."""
    sigma, L = wind.dryden_parameters(intensity, height)
    V = max(airspeed, 1.0)
    out = np.zeros((n, 3))
    for axis in range(3):
        tau = L[axis] / V
        if axis == 0:
            num, den = [sigma[0] * math.sqrt(2 * L[0] / (math.pi * V))], [tau, 1.0]
        else:
            g = sigma[axis] * math.sqrt(L[axis] / (math.pi * V))
            num, den = [g * math.sqrt(3) * tau, g], [tau * tau, 2 * tau, 1.0]
        A, B, C, D, _ = scipy.signal.cont2discrete(scipy.signal.tf2ss(num, den), dt, "zoh")
        b, a = scipy.signal.ss2tf(A, B, C, D)
        w = rng.standard_normal(n) * math.sqrt(math.pi / dt)
        out[:, axis] = scipy.signal.lfilter(b[0], a, w)
    return out


@pytest.mark.parametrize("airspeed", [0.0, 1.0, 2.37, 9.5])
def test_dryden_series_unchanged_by_the_filter_cache(airspeed):
    """The same turbulence as the uncached computation, bit for bit, on a miss and on a hit;
    the cached coefficients are read-only (a caller cannot change the next run's)."""
    args = (3000, 0.012, airspeed, "moderate", 25.0)
    expected = _dryden_reference(*args, np.random.default_rng(7))
    for _ in range(2):  # the second call hits the cache
        got = wind.dryden_series(*args, np.random.default_rng(7))
        assert np.array_equal(got, expected)
    b, a = wind._zoh_filter((0.5,), (3.0, 1.0), 0.012)
    assert not b.flags.writeable and not a.flags.writeable
    assert wind._zoh_filter((0.5,), (3.0, 1.0), 0.012)[0] is b
    with pytest.raises(ValueError):
        b[0] = 1.0


def test_square_reference_cache_returns_fresh_copies():
    """The cached square equals the computed one at any times, and every call returns a new,
    writable array: writing into one changes no later sample."""
    ref = load_scenario().reference()
    assert isinstance(ref, SquareReference)
    times = np.linspace(-1.0, ref.duration + 2.0, 777)
    first = ref.sample(times)
    assert np.array_equal(first, ref._computed(times))
    first[:] = np.nan
    again = ref.sample(times)
    assert np.isfinite(again).all() and np.array_equal(again, ref._computed(times))
    assert np.array_equal(ref.sample(times[5:9]), np.array([ref(float(t)) for t in times[5:9]]))
    assert _square_samples.cache_info().hits >= 1


def test_git_revision_asked_once_per_process(monkeypatch):
    calls = []
    real = subprocess.run

    def counting(*args, **kwargs):
        calls.append(args[0])
        return real(*args, **kwargs)

    results.git_revision.cache_clear()
    monkeypatch.setattr(results.subprocess, "run", counting)
    try:
        first = results.git_revision()
        assert results.git_revision() == first and len(calls) == 1
    finally:
        results.git_revision.cache_clear()


class _Counting:
    """A conforming controller that counts its resets (two per check)."""

    def __init__(self, output=0.0):
        self.resets, self.output = 0, output

    def reset(self, trim):
        self.resets += 1

    def step(self, t, x, reference):
        return np.full(4, self.output), {}


class _Unhashable(_Counting):
    __hash__ = None


_TRIM = SimpleNamespace(x=np.zeros(20), q=np.zeros(10))


def test_controller_checked_once_per_object_trim_and_period():
    ctl = _Counting()
    check_controller_once(ctl, _TRIM, 0.012)
    assert ctl.resets == 2
    check_controller_once(ctl, _TRIM, 0.012)
    assert ctl.resets == 2  # the same object at the same trim and period: not again
    check_controller_once(ctl, _TRIM, 0.006)
    assert ctl.resets == 4  # another inner period: checked
    other = SimpleNamespace(x=np.full(20, 0.1), q=np.full(10, 0.1))
    check_controller_once(ctl, other, 0.006)
    assert ctl.resets == 6  # another trim: checked
    fresh = _Counting()
    check_controller_once(fresh, _TRIM, 0.012)
    assert fresh.resets == 2  # another object: checked


def test_failing_and_unhashable_controllers_checked_every_time():
    bad = _Counting(output=math.nan)
    for _ in range(2):
        with pytest.raises(ConformanceError, match="not finite"):
            check_controller_once(bad, _TRIM, 0.012)
    loose = _Unhashable()
    for k in (1, 2):
        check_controller_once(loose, _TRIM, 0.012)
        assert loose.resets == 2 * k
