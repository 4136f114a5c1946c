"""CSV paths are fitted, not interpolated: a densely logged path with rounded values loads,
passes the reference check, stays within trajectory.tolerance of every sample and flies; noise
within the tolerance flies; a jump is refused in one line naming its time span."""

import json
import math
import time

import numpy as np
import pytest

from tiltrotor._config import ConfigError, from_table
from tiltrotor.interfaces import check_reference
from tiltrotor.scenario import csv_path as refs
from tiltrotor.scenario.describe import describe_scenario, format_description
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.sim import load_scenario, run_closed_loop

PERIOD = 200.0  # [s] of the cosine path
OMEGA = 2 * math.pi / PERIOD


def _write(path, t, x, y=None, z=None, psi=None, decimals=9):
    n = t.size
    cols = [t, x, np.zeros(n) if y is None else y, np.ones(n) if z is None else z]
    header = "t,x,y,z" + (",psi" if psi is not None else "")
    if psi is not None:
        cols.append(psi)
    np.savetxt(path, np.column_stack(cols), fmt=f"%.{decimals}f", delimiter=",",
               header=header, comments="")  # fmt: skip
    return path


def _cosine(t):
    return 0.5 - 0.5 * np.cos(OMEGA * t)


def _scenario(path, duration=None, **traj) -> Scenario:
    data = load_scenario().to_dict()
    data["trajectory"] = {"type": "csv", "file": str(path), **traj}
    if duration:
        data["simulation"]["duration"] = duration
    return from_table(Scenario, data)


def _samples(path):
    rows = [ln for ln in open(path) if ln.strip() and not ln.lstrip().startswith("#")]
    return np.loadtxt(rows[1:], delimiter=",", ndmin=2)  # the header row skipped


@pytest.fixture(scope="module")
def cosine_csv(tmp_path_factory):
    """200 s at 1 kHz (200,001 rows), 9 decimals: what a motion-capture log looks like."""
    path = tmp_path_factory.mktemp("csv") / "cosine.csv"
    t = np.linspace(0.0, PERIOD, 200001)
    return _write(path, t, _cosine(t))


def test_dense_rounded_log_is_fitted_within_tolerance_and_fast(cosine_csv):
    refs._CSV_FITS.clear()
    t0 = time.perf_counter()
    sc = _scenario(cosine_csv, duration=PERIOD)  # validates: checks, limits, polytope
    ref = sc.reference()
    loading = time.perf_counter() - t0
    assert loading < 10.0, loading  # 200,001 rows: about 1.5 s on one core
    check_reference(ref, times=np.linspace(0.0, PERIOD, 401))
    tol = sc.trajectory.tolerance
    data = _samples(cosine_csv)
    fitted = ref.sample(data[:, 0])
    dev = np.abs(fitted[:, 0:3, 0] - data[:, 1:4])
    assert dev.max() <= tol
    # what the reference reports is what the samples show
    assert ref.deviation["x"]["value"] == pytest.approx(dev[:, 0].max(), rel=1e-9, abs=1e-15)
    assert data[np.argmax(dev[:, 0]), 0] == ref.deviation["x"]["t"]
    # rest at both ends (C4 into the hover before and after)
    for t_end in (0.0, PERIOD):
        assert np.abs(ref(t_end)[0:3, 1:]).max() == 0.0


def test_derivatives_match_the_analytic_cosine(cosine_csv):
    """Within tol / (1 s)^k for the k-th derivative over the whole path: a fit within tol of the
    samples whose error bends on time scales of 1 s or more (the cosine's own is 32 s; at the
    ends the rest conditions must take its 0.49 mm/s^2 of acceleration away, which this bound
    also holds). The interpolating spline missed the snap by ~1e2 m/s^4."""
    ref = _scenario(cosine_csv).reference()
    tol = ref.tolerance
    tt = np.linspace(0.0, PERIOD, 20001)
    R = ref.sample(tt)
    for k in range(5):
        exact = -0.5 * OMEGA**k * np.cos(OMEGA * tt + k * math.pi / 2) + (0.5 if k == 0 else 0.0)
        assert np.abs(R[:, 0, k] - exact).max() <= tol, k
    assert np.abs(R[:, 1:3, 1:]).max() == 0.0  # y and z constant: no motion at all
    assert np.abs(R[:, 2, 0] - 1.0).max() < 1e-12 and np.abs(R[:, 1, 0]).max() == 0.0


def test_the_dense_log_flies_a_short_closed_loop(cosine_csv, tmp_path):
    (tmp_path / "cos.toml").write_text(
        f'[trajectory]\ntype = "csv"\nfile = "{cosine_csv}"\n\n'
        "[simulation]\nduration = 4.0\nplant_dt = 0.003\n"
    )
    res = run_closed_loop(load_scenario(tmp_path / "cos.toml"))
    assert res.metrics["status"] == "completed" and res.metrics["no_nan"]
    assert res.metrics["max_xy"] < 0.05  # the cosine moves 0.4 mm in 4 s: a hover


def test_the_fit_is_deterministic(cosine_csv):
    refs._CSV_FITS.clear()
    a = refs.CsvReference(cosine_csv, 1e-3).sample(np.linspace(0, PERIOD, 5001))
    refs._CSV_FITS.clear()  # fitted again, not read from the cache
    b = refs.CsvReference(cosine_csv, 1e-3).sample(np.linspace(0, PERIOD, 5001))
    assert np.array_equal(a, b)


def test_an_edited_file_is_fitted_anew(tmp_path):
    t = np.linspace(0.0, 20.0, 2001)
    path = _write(tmp_path / "p.csv", t, 0.3 * _cosine(10 * t))
    first = refs.CsvReference(path, 1e-3)(10.0)[0, 0]
    _write(path, t, 0.6 * _cosine(10 * t))
    assert refs.CsvReference(path, 1e-3)(10.0)[0, 0] == pytest.approx(2 * first, abs=2e-3)


def test_noisy_log_fits_within_a_few_mm_and_flies(tmp_path):
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 60.0, 60001)
    s = 0.5 - 0.5 * np.cos(2 * math.pi * t / 60.0)
    truth = np.column_stack([s, 0.5 * s, 1.0 + 0.2 * s])
    noisy = truth + rng.normal(0.0, 1e-3, truth.shape)  # 1 mm: max |noise| about 4.6 mm
    path = _write(tmp_path / "noisy.csv", t, noisy[:, 0], noisy[:, 1], noisy[:, 2])
    # 4 mm: some samples' noise is beyond it, which no smooth fit follows: refused, one line
    with pytest.raises(ConfigError) as exc:
        refs.CsvReference(path, 4e-3)
    msg = str(exc.value)
    assert msg.startswith("trajectory.tolerance:") and "\n" not in msg and "t = " in msg
    sc = _scenario(path, duration=6.0, tolerance=6e-3)
    ref = sc.reference()
    R = ref.sample(t)
    assert np.abs(R[:, 0:3, 0] - noisy).max() <= 6e-3
    # the fit averages the noise: it is closer to the truth than the samples are
    assert np.abs(R[:, 0:3, 0] - truth).max() < 3e-3
    check_reference(ref, times=np.linspace(0.0, 60.0, 121))
    res = run_closed_loop(sc)
    assert res.metrics["status"] == "completed" and res.metrics["no_nan"]


def test_a_jump_is_refused_in_one_line_naming_its_span(tmp_path):
    t = np.linspace(0.0, 40.0, 40001)
    x = np.where(t >= 20.0, 1.0, 0.0)  # a jump of 1 m in one sample
    path = _write(tmp_path / "step.csv", t, x)
    with pytest.raises(ConfigError) as exc:
        _scenario(path)
    msg = str(exc.value)
    assert msg.startswith("trajectory.tolerance:") and "\n" not in msg and ";" in msg
    assert msg.count(";") == 1  # one clause and its remedy, not ten
    span = [float(v) for v in msg.split("t = ")[1].split(" s")[0].split("-")]
    assert span[0] <= 20.0 <= span[1] + 1e-3 and span[1] - span[0] < 1.0


def test_non_uniform_sampling_and_a_wrapped_psi_column(tmp_path):
    rng = np.random.default_rng(3)
    t = np.sort(np.concatenate([[0.0, 30.0], rng.uniform(0.0, 30.0, 3000)]))
    t = t[np.concatenate([[True], np.diff(t) > 1e-6])]
    s = 0.5 - 0.5 * np.cos(2 * math.pi * t / 30.0)
    psi = 4.0 * s  # through pi: the log wraps it into (-pi, pi]
    wrapped = np.angle(np.exp(1j * psi))
    path = _write(tmp_path / "nu.csv", t, 2 * s, s, 1 + 0 * s, wrapped, decimals=6)
    sc = _scenario(path, duration=31.0, yaw_rate_max=1.5, yaw_accel_max=3.0)
    ref = sc.reference()
    R = ref.sample(t)
    assert np.abs(R[:, 0, 0] - 2 * s).max() <= 1e-3
    assert np.abs(R[:, 3, 0] - psi).max() <= 1e-3  # unwrapped, within the tolerance in rad
    assert ref.deviation["psi"]["unit"] == "rad" and ref.deviation["psi"]["value"] <= 1e-3
    # away from the ends, where it is C4 only (its 5th derivative jumps; differences see that)
    check_reference(ref, times=np.linspace(0.05, 29.95, 61))


def test_tolerance_is_validated_and_named(tmp_path):
    t = np.linspace(0.0, 10.0, 41)
    path = _write(tmp_path / "p.csv", t, _cosine(20 * t))
    for bad in (0.0, -1e-3):
        with pytest.raises(ConfigError, match=r"^trajectory\.tolerance: must be > 0"):
            _scenario(path, tolerance=bad)


def test_shipped_logged_path_fits_and_describe_reports_the_deviation(capsys):
    from tiltrotor.cli import main

    sc = load_scenario("logged")
    ref = sc.reference()
    data = _samples(sc.trajectory.file)
    R = ref.sample(data[:, 0])
    dev = np.abs(np.concatenate([R[:, 0:3, 0], R[:, 3:4, 0]], axis=1) - data[:, 1:5])
    assert dev.max() <= sc.trajectory.tolerance
    desc = describe_scenario(sc)
    fit = desc["fit"]
    assert fit["tolerance"] == sc.trajectory.tolerance and fit["samples"] == data.shape[0]
    for j, col in enumerate(("x", "y", "z", "psi")):
        assert fit["deviation"][col]["value"] == pytest.approx(dev[:, j].max(), abs=1e-12)
        assert fit["deviation"][col]["unit"] == ("rad" if col == "psi" else "m")
    text = format_description(desc)
    assert "largest deviation from the samples" in text and "psi" in text
    assert main(["describe", "logged", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fit"]["deviation"]["x"]["value"] == pytest.approx(dev[:, 0].max(), abs=1e-12)
