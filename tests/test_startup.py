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
