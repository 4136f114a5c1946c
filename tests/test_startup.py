"""What a process imports before it does its work: the command line parses its arguments without
CasADi or SciPy, a results file is read without the loops, a cached design loads without cvxpy.
Each is a fresh interpreter (the CLI's subprocesses and a campaign's workers start as one)."""

import json
import subprocess
import sys

HEAVY = ("casadi", "scipy", "cvxpy", "matplotlib", "xarray", "dask", "plotly", "mujoco")


def _imported_after(code: str) -> set[str]:
    """The heavy packages (and our loop module) in ``sys.modules`` after ``code`` ran."""
    probe = (
        f"{code}\nimport json, sys\n"
        f"print(json.dumps([m for m in {(*HEAVY, 'tiltrotor.sim.closed_loop')!r} "
        "if m in sys.modules]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=300
    ).stdout
    return set(json.loads(out.splitlines()[-1]))


def test_the_command_line_starts_without_the_numerical_packages():
    assert _imported_after("import tiltrotor.cli\nimport tiltrotor") == set()
    # the plant's names are still there, imported on first use
    assert "casadi" in _imported_after("from tiltrotor import load_plant")


def test_a_results_file_is_read_without_the_loops():
    got = _imported_after("from tiltrotor.sim import Results")
    assert "tiltrotor.sim.closed_loop" not in got and "cvxpy" not in got
    assert "tiltrotor.sim.closed_loop" in _imported_after(
        "from tiltrotor.sim import run_closed_loop"
    )


def test_a_cached_design_loads_without_cvxpy(design):
    # `design` has put the default design into the session's cache, which the child inherits
    code = (
        "from tiltrotor.control.config import load_controller_config\n"
        "from tiltrotor.control.design import get_design\n"
        "from tiltrotor.model import load_parameters\n"
        "assert get_design(load_parameters(), load_controller_config())[1]"
    )
    assert "cvxpy" not in _imported_after(code)


def test_a_flight_and_a_campaign_worker_start_without_scipy_stats():
    """The estimator's gates and the filter-consistency bounds take chi-square quantiles
    without ``scipy.stats`` (1-2 s of imports in every process that flies): the same numbers."""
    code = "import tiltrotor.sim.closed_loop, tiltrotor.sim.estimator, tiltrotor.campaign.worker"
    probe = f"{code}\nimport sys\nprint('scipy.stats' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=300
    ).stdout
    assert out.split()[-1] == "False"
    import numpy as np
    import scipy.stats

    from tiltrotor._stats import chi2_quantile

    p = np.array([0.0, 1e-6, 0.025, 0.5, 0.9, 0.95, 0.975, 0.99, 0.999999, 1.0])
    for dof in (1, 2, 3, 4, 6, 9, 20, 41):
        np.testing.assert_array_equal(chi2_quantile(p, dof), scipy.stats.chi2.ppf(p, dof))
