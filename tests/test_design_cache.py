"""The design command: JSON keys, caching keyed by parameters and configuration."""

import json
import subprocess
import sys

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


def test_design_is_cached(tmp_path):
    p, c = load_parameters(), load_controller_config()
    d1, cached1 = get_design(p, c, directory=tmp_path)
    d2, cached2 = get_design(p, c, directory=tmp_path)
    assert not cached1 and cached2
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
