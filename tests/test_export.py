"""``tiltrotor export-c``: the exported C99 library builds warning-free with the issue's flags,
needs nothing beyond libm, and its commands equal the Python controller's on replayed flights
(the paper scenario and one with active MPC constraints and fallbacks)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from export_support import run_check_reusing

from tiltrotor.control.config import load_controller_config
from tiltrotor.model import load_parameters
from tiltrotor.native.export import export_c, run_check
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None or shutil.which("make") is None or shutil.which("nm") is None,
    reason="export-c checks need a C compiler (cc), make and nm; none found on PATH",
)


def _flight(scenario):
    res = run_closed_loop(scenario)
    ref = scenario.reference()
    t = res["t"][:-1]
    return res["x"][:-1], np.array([ref(float(tk)) for tk in t])


@pytest.fixture(scope="module")
def exported(tmp_path_factory, design, test_cache_dir):
    out = tmp_path_factory.mktemp("export")
    states, refs = _flight(load_scenario().shortened(4.0))
    export_c(out, load_parameters(), design, load_controller_config(), states, refs)
    # the library's objects of the session's other paper-vehicle exports (export_support)
    report, log = run_check_reusing(out, Path(test_cache_dir) / "export-objects")
    return out, report, log


def test_the_export_builds_without_warnings_and_matches_python(exported):
    out, report, log = exported
    # 0 compiler diagnostics (an object reused from another export was compiled with -Werror)
    assert "warning:" not in log and "error:" not in log, log
    assert report["faults"] == 0 and report["steps"] == 333 and report["outer_steps"] == 34
    assert report["max_abs_difference"] <= 1e-9
    assert report["text_bytes"] > 0 and report["static_ram_bytes"] >= report["context_bytes"]
    makefile = (out / "Makefile").read_text()
    assert "-std=c99 -O2 -Wall -Wextra -Werror" in makefile
    # the offline data are constants of the library
    assert "static const double TR_OMEGA_F" in (out / "tr_config.h").read_text()


def test_no_dynamic_memory_and_nothing_beyond_libm(exported):
    out, _, _ = exported
    objs = [str(out / f) for f in ("tiltrotor.o", "tr_qp.o", "tr_gen_outer.o", "tr_gen_inner.o")]
    undefined = subprocess.run(["nm", "-u", *objs], capture_output=True, text=True).stdout
    names = {ln.split()[-1] for ln in undefined.splitlines() if len(ln.split()) == 2}
    assert not names & {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "abort"}
    libm = {"asin", "atan2", "cos", "sin", "sincos", "sqrt", "pow", "hypot", "fmin", "fmax"}
    own = {"tr_inner", "tr_outer_pre", "tr_outer_post", "tr_qp_solve"}
    assert names <= libm | own | {"memcpy", "memmove", "memset"}, names
    # and the Makefile's own check says the same (it fails the build otherwise)
    assert subprocess.run(["make", "-s", "-C", str(out), "nm-check"]).returncode == 0


def test_replay_with_active_constraints_and_fallbacks(exported, tmp_path, design):
    """A 0.97 m offset and a 0.27 rad swing: tightened and rate rows active, rate rows
    dropped, fallbacks; the C commands still equal the Python ones."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_compiled_loop import _hover

    out, _, _ = exported
    states, refs = _flight(_hover(5.0, position=(0.8, -0.5, 0.2), load=(0.25, -0.1)))
    export_c(out, load_parameters(), design, load_controller_config(), states, refs)
    report, _ = run_check(out)  # the same library: only check/flight.txt changed
    assert report["faults"] == 0 and report["active_steps"] >= 3
    assert report["events"] & 4  # TR_EV_RATE_DROPPED happened during the replay
    assert report["max_abs_difference"] <= 1e-9


def test_export_c_command_line(tmp_path, design):
    out = tmp_path / "c"
    proc = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "export-c", "--out", str(out), "--duration", "1"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "tiltrotor.h").is_file() and (out / "check" / "flight.txt").is_file()
    meta = json.loads((out / "check" / "export.json").read_text())
    assert meta["design_key"] == design.key and meta["steps"] == 83
    bad = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "export-c", "--out", str(out), "--flight", "nope"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
