"""The design command: JSON keys, caching keyed by parameters and configuration."""

import json
import subprocess
import sys

import pytest

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import design_key, get_design
from tiltrotor.model import load_parameters


def test_key_depends_on_parameters_and_config():
    p = load_parameters()
    c = load_controller_config()
    k = design_key(p, c)
    assert design_key(p.scaled({"mass.load": 1.1}), c) != k
    import dataclasses

    c2 = dataclasses.replace(c, outer=dataclasses.replace(c.outer, Np=6))
    assert design_key(p, c2) != k
    assert design_key(load_parameters(), load_controller_config()) == k


@pytest.fixture
def computations(monkeypatch, design):
    """Count design computations; each returns the session's design (the cache logic is tested
    here, the design itself elsewhere)."""
    from tiltrotor.control import design as design_mod

    calls = []

    def fake(params, config, key):
        calls.append(key)
        return design

    monkeypatch.setattr(design_mod, "_compute_design", fake)
    return calls


def test_design_is_cached(tmp_path, computations):
    p, c = load_parameters(), load_controller_config()
    d1, cached1 = get_design(p, c, directory=tmp_path)
    d2, cached2 = get_design(p, c, directory=tmp_path)
    assert not cached1 and cached2 and len(computations) == 1
    assert d2.key == d1.key
    assert (d2.outer.P == d1.outer.P).all()


def test_design_cli_json():
    out = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "design", "--json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    data = json.loads(out)
    for key in (
        "trace_P",
        "lmi_certificate_margin",
        "spectral_radius_max",
        "terminal_halfspaces",
        "terminal_seconds",
        "terminal_certified",
    ):
        assert key in data
    assert data["lmi_certificate_margin"] < 0
    assert data["terminal_certified"] is True
    assert data["spectral_radius_max"] < 1


def test_key_depends_on_the_source(monkeypatch):
    from tiltrotor.control import design as design_mod

    p, c = load_parameters(), load_controller_config()
    k = design_key(p, c)
    monkeypatch.setattr(design_mod, "source_hash", lambda: "edited-source")
    assert design_key(p, c) != k


def _assert_same_tree(a, b, path="design"):
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            if f.init:
                _assert_same_tree(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=path)
        assert a.dtype == b.dtype, path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_same_tree(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same_tree(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and a != a:
        assert b != b, path
    else:
        assert a == b, path


def test_stored_design_is_data_and_round_trips_exactly(tmp_path, computations):
    import zipfile

    p, c = load_parameters(), load_controller_config()
    d1, _ = get_design(p, c, directory=tmp_path)
    d2, cached = get_design(p, c, directory=tmp_path)
    assert cached
    _assert_same_tree(d1, d2)
    (stored,) = tmp_path.glob("*.npz")
    with zipfile.ZipFile(stored) as z:  # numeric arrays and one JSON tree, no pickled object
        for name in z.namelist():
            assert name.endswith(".npy")
            assert b"\x80" not in z.read(name)[:16] or name == "__tree__.npy"


def test_damaged_or_foreign_design_is_rebuilt_with_a_warning(tmp_path, computations):
    import pickle

    from tiltrotor.build.cache import CacheWarning, write_verified

    p, c = load_parameters(), load_controller_config()
    d1, _ = get_design(p, c, directory=tmp_path)
    (stored,) = tmp_path.glob("*.npz")
    stored.write_bytes(stored.read_bytes()[:1000])  # truncated
    with pytest.warns(CacheWarning, match="damaged cache entry"):
        d2, cached = get_design(p, c, directory=tmp_path)
    assert not cached and (d2.outer.P == d1.outer.P).all()
    # a pickle with a valid record (someone wrote the cache): refused, never unpickled
    marker = tmp_path / "executed"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    write_verified(stored, pickle.dumps(Evil()))
    with pytest.warns(CacheWarning, match="unusable cached design"):
        d3, cached = get_design(p, c, directory=tmp_path)
    assert not cached and not marker.exists()
    assert get_design(p, c, directory=tmp_path)[1]  # the rebuilt entry is used again
    assert len(computations) == 3  # first, after the truncation, after the pickle
