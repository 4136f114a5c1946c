"""Shared fixtures. The whole session uses its own, initially empty, cache directory.

The tests never read or write the user's ``~/.cache/tiltrotor`` (or ``$TILTROTOR_CACHE``): what
they compile and design is built once per session in a temporary directory, removed at the end.
Set ``TILTROTOR_TEST_CACHE`` to a directory to keep that cache between sessions while developing.
The libraries are compiled at ``-O1`` (``TILTROTOR_OPTIMIZE``), the largest generated files at
``-O0`` (``TILTROTOR_OPTIMIZE_FILES``): quicker to build, the same numbers.
With ``pytest -n N`` (pytest-xdist, what ``make test`` runs) the workers share the controller's
directory: a design or a library is built by one worker while the others wait for it.
"""

import os
import shutil
import sys
import tempfile

_KEEP = os.environ.get("TILTROTOR_TEST_CACHE")
_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
# the xdist controller creates the directory before it starts its workers, which inherit it
_CACHE = _KEEP or os.environ.get("TILTROTOR_TEST_SESSION_CACHE")
if _CACHE is None:
    _CACHE = tempfile.mkdtemp(prefix="tiltrotor-test-cache-")
    os.environ["TILTROTOR_TEST_SESSION_CACHE"] = _CACHE
os.environ["TILTROTOR_CACHE"] = _CACHE  # before tiltrotor is imported anywhere
# one BLAS thread per process (before numpy is imported; the processes the tests start inherit
# it): the xdist workers are one per core, and two OpenBLAS threads each on 2 cores spin waiting
# for the core the other worker holds (the margins, LMI and outer tests: 67-68 against 71-75
# CPU-seconds, two runs each); OPENBLAS_NUM_THREADS in the environment overrides
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# the generated C compiled at -O1: about a quarter less compiler time than -O3 (the plant: 6.1
# against 7.9 CPU-seconds) and the same numbers (no fast-math, no FMA contraction: IEEE rounding
# at any level; tests/test_cache.py compares the plant bit for bit); TILTROTOR_OPTIMIZE=-O3 (or
# another level) in the environment overrides
os.environ.setdefault("TILTROTOR_OPTIMIZE", "-O1")
# the largest generated files at -O0 (their compiler time is what a fresh cache waits for; the
# same numbers, as above): the hardware vehicle's inner step 56 -> 3 s, each filter 40-67 -> 8-20
# s, the library's outer step (-O2) 4-22 -> 1-3 s, the inner oracle's step (inner_step.c, tests
# only) 6-9 -> 1-2 s; the flights run 2.2-2.5 x longer (a 20 s paper flight 0.05 -> 0.125 s,
# with the filter 0.23 -> 0.49 s), and what the suite flies is short
os.environ.setdefault(
    "TILTROTOR_OPTIMIZE_FILES",
    "tr_gen_inner.c=-O0,tr_gen_ekf.c=-O0,tr_gen_outer.c=-O0,inner_step.c=-O0",
)
# Without bytecode caching (PYTHONDONTWRITEBYTECODE set, as in this machine's sessions) every
# process the tests start (a CLI command, a campaign's Dask worker) compiles each module it
# imports from source again: 7 of the 11.5 CPU-seconds of a one-second `tiltrotor run`. The
# session keeps the bytecode in a directory of its own (PYTHONPYCACHEPREFIX; the workers and
# every process they start inherit it), removed at the end: nothing is written beside the sources.
_PYCACHE = os.environ.get("TILTROTOR_TEST_SESSION_PYCACHE")
if sys.dont_write_bytecode and not sys.pycache_prefix:
    _PYCACHE = _PYCACHE or tempfile.mkdtemp(prefix="tiltrotor-test-pycache-")
    os.environ["TILTROTOR_TEST_SESSION_PYCACHE"] = os.environ["PYTHONPYCACHEPREFIX"] = _PYCACHE
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    sys.pycache_prefix, sys.dont_write_bytecode = _PYCACHE, False

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tiltrotor import load_plant  # noqa: E402

#: Designed in the background while the workers start (see pytest_sessionstart): the hardware
#: vehicle's design, 26-36 s of one core on a fresh cache, which tests in both workers' halves
#: of the suite need within their first minute.
_PREBUILD = """
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters

get_design(load_parameters("hardware"), load_controller_config("hardware"))
"""
_PREBUILDER: list = []


def pytest_sessionstart(session):
    """With two or more xdist workers, the controller designs the hardware vehicle in a process
    of its own: the first worker to need it held its lock for 26-36 s while the other waited
    (a fresh-cache `.ci/run`: 14.7 and 36.4 s idle, two runs). The design cache's lock still
    decides: a worker that needs it first waits for this process, or finds it stored."""
    workers = getattr(session.config.option, "numprocesses", None)
    if _WORKER is None and isinstance(workers, int) and workers >= 2:
        import subprocess

        _PREBUILDER.append(
            subprocess.Popen(
                [sys.executable, "-c", _PREBUILD],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )


def pytest_sessionfinish(session, exitstatus):
    for proc in _PREBUILDER:  # done long before the end, or stopped (a run cut short)
        if proc.poll() is None:
            proc.terminate()
        proc.wait()
    if _WORKER is None:  # the controller (or a run without workers) cleans up
        if not _KEEP:
            shutil.rmtree(_CACHE, ignore_errors=True)
        if _PYCACHE:
            shutil.rmtree(_PYCACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def test_cache_dir():
    """The session's cache directory (never the user's)."""
    return _CACHE


@pytest.fixture(scope="session")
def plant():
    return load_plant()


@pytest.fixture(scope="session")
def trim(plant):
    return plant.trim()


def random_state(rng, scale_q=0.6, scale_dq=1.5):
    """A random, generic (non-singular Euler angles) state."""
    q = rng.uniform(-scale_q, scale_q, 10)
    q[0:3] = rng.uniform(-3, 3, 3)
    dq = rng.uniform(-scale_dq, scale_dq, 10)
    return q, dq


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def design():
    """The default controller design, computed once per session (in the session cache)."""
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.design import get_design
    from tiltrotor.model import load_parameters

    return get_design(load_parameters(), load_controller_config())[0]


@pytest.fixture(scope="session")
def inner_design():
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.inner import design_inner

    return design_inner(load_controller_config().inner)
