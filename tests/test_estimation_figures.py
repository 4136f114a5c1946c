"""The estimation-error figure: drawn from the results file alone, for a run flown through an
estimator, and only for such a run; the band is the estimator's own 3 sigma."""

from __future__ import annotations

import numpy as np
import pytest

from tiltrotor.model.layout import PSI, X
from tiltrotor.plots.estimate_error import DRAWN_STATES, SIGMAS, estimation_error, has_estimate
from tiltrotor.plots.figures import ESTIMATION_FIGURE, figure_paths, plot_all
from tiltrotor.plots.report import run_report
from tiltrotor.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.results import Results


@pytest.fixture(scope="module")
def mocap_file(tmp_path_factory):
    """A short flight of the shipped paper-mocap scenario, saved and read back."""
    res = run_closed_loop(load_scenario("paper-mocap").shortened(1.2))
    return res.save(tmp_path_factory.mktemp("mocap") / "results.nc")


def test_the_error_and_band_are_the_logged_estimate_and_variance(mocap_file):
    res = Results.load(mocap_file)
    assert has_estimate(res)
    e = estimation_error(res)
    a = res.arrays
    ok = np.isfinite(a["x_estimate"]).all(axis=1)
    for col, (i, _, _) in enumerate(DRAWN_STATES):
        np.testing.assert_array_equal(e.error[:, col], a["x_estimate"][ok, i] - a["x"][ok, i])
        np.testing.assert_array_equal(
            e.band[:, col], SIGMAS * np.sqrt(a["estimate_variance"][ok, i])
        )
    assert [i for i, _, _ in DRAWN_STATES][:1] == [X] and PSI in [i for i, _, _ in DRAWN_STATES]
    assert e.t.size == int(ok.sum()) > 50
    # a working estimator: its position and yaw errors sit inside their own band
    inside = e.inside_fraction()
    assert inside[0] > 0.9 and inside[3] > 0.9
    assert np.all((inside >= 0) & (inside <= 1))


def test_the_figure_is_written_for_an_estimator_run_and_listed(mocap_file, tmp_path):
    paths = plot_all(mocap_file, tmp_path / "figs")
    assert set(paths) == set(figure_paths(tmp_path / "figs", estimate=True))
    assert (tmp_path / "figs" / f"{ESTIMATION_FIGURE}.png").stat().st_size > 10_000
    page = run_report(mocap_file, tmp_path / "report").read_text()
    assert 'id="estimation"' in page and "3-sigma band" in page


def test_a_state_feedback_run_has_no_estimation_figure(tmp_path):
    res = run_closed_loop(load_scenario().shortened(0.24))
    assert not has_estimate(res)
    paths = plot_all(res, tmp_path / "figs")
    assert set(paths) == set(figure_paths(tmp_path / "figs"))
    assert not any(p.stem == ESTIMATION_FIGURE for p in paths)
