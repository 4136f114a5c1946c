"""Every malformed or impossible parameter file gives a ParameterError that names the field."""

import copy
import math

import numpy as np
import pytest

from tiltrotor.model import ParameterError, PlantParameters, load_parameters
from tiltrotor.model.params import default_parameter_path


@pytest.fixture(scope="module")
def base():
    return load_parameters().to_dict()


def test_paper_parameters_load(base):
    p = load_parameters()
    assert p.m1 == 1.70249 and p.m4 == 0.090
    assert math.isclose(p.beta, math.radians(5))
    assert p.I2[1, 2] == -1.07006e-6 and p.I3[1, 2] == 1.07006e-6
    assert PlantParameters.from_dict(base) == p


def test_shipped_file_exists():
    assert default_parameter_path().is_file()


def _set(d, path, value):
    d = copy.deepcopy(d)
    section, key = path.split(".")
    d[section][key] = value
    return d


def _inertia_with(base, which, matrix):
    return _set(base, f"inertia.{which}", matrix)


BAD = [
    ("mass.load", -0.09, "must be > 0"),
    ("mass.main_body", 0.0, "must be > 0"),
    ("geometry.rope_length", -1.0, "must be > 0"),
    ("geometry.beta_deg", 90.0, "must be < 90"),
    ("geometry.beta_deg", -95.0, "must be > -90"),
    ("geometry.d_C1", [0.0, 0.0], "expected 3 entries"),
    ("geometry.d_C2", [0.0, float("nan"), 0.0], "finite"),
    ("environment.g_z", float("nan"), "finite"),
    ("environment.g_z", float("inf"), "finite"),
    ("aerodynamics.k_d", "abc", "expected a number"),
    ("friction.mu_gamma_1", -0.1, "must be >= 0"),
    ("actuators.thrust_max", -1.0, "must be > 0"),
    ("inertia.main_body", [[1.0, 0.0], [0.0, 1.0]], "expected 3 entries"),
    ("inertia.load", [[1e-6, 2e-7, 0], [0, 1e-6, 0], [0, 0, 1e-6]], "symmetric"),
    ("inertia.load", [[1e-6, 0, 0], [0, -1e-6, 0], [0, 0, 1e-6]], "positive definite"),
    ("inertia.thruster_left", [[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, 3e-6]], "triangle"),
    ("inertia.load", [[1e-6, 0, 0], [0, 1e-6, 0], [0, 0]], "expected 3 entries"),
    ("source.paper", 3, "expected a string"),
    # a vehicle that cannot hover (hover needs 10.2 N per rotor) is rejected at load time
    ("actuators.thrust_max", 5.0, "cannot hover"),
    ("geometry.beta_deg", 89.9, "cannot hover"),
]


@pytest.mark.parametrize("field,value,message", BAD)
def test_bad_value_names_the_field(base, field, value, message):
    with pytest.raises(ParameterError) as exc:
        PlantParameters.from_dict(_set(base, field, value))
    assert field in str(exc.value) and message in str(exc.value)


def test_missing_and_unknown_keys(base):
    d = copy.deepcopy(base)
    del d["mass"]["load"]
    with pytest.raises(ParameterError, match=r"mass\.load: missing"):
        PlantParameters.from_dict(d)
    with pytest.raises(ParameterError, match=r"mass\.lod: unknown"):
        PlantParameters.from_dict(_set(base, "mass.lod", 1.0))
    d = copy.deepcopy(base)
    d["massses"] = {}
    with pytest.raises(ParameterError, match="massses: unknown key"):
        PlantParameters.from_dict(d)


def test_thrust_limits_ordered(base):
    with pytest.raises(ParameterError, match="thrust_max"):
        PlantParameters.from_dict(_set(base, "actuators.thrust_min", 20.0))


def test_hover_check_names_the_numbers(base):
    with pytest.raises(ParameterError) as exc:
        PlantParameters.from_dict(_set(base, "actuators.thrust_max", 5.0))
    msg = str(exc.value)
    assert msg.startswith("actuators.thrust_max: 5 N per rotor cannot hover")
    assert "10.2" in msg and "\n" not in msg


def test_user_toml_file(tmp_path):
    text = default_parameter_path().read_text().replace("load = 0.090", "load = 0.12")
    f = tmp_path / "heavy.toml"
    f.write_text(text)
    assert load_parameters(f).m4 == 0.12
    f.write_text(text.replace("rope_length = 1.0", "rope_length = nan"))
    with pytest.raises(ParameterError, match="geometry.rope_length"):
        load_parameters(f)


def test_scaled_copy_is_validated():
    p = load_parameters()
    heavy = p.scaled({"mass.load": 1.3, "geometry.rope_length": 0.8})
    assert np.isclose(heavy.m4, 0.117) and np.isclose(heavy.rope_length, 0.8)
    with pytest.raises(ParameterError, match="mass.load"):
        p.scaled({"mass.load": -1})
    with pytest.raises(ParameterError, match="unknown parameter"):
        p.scaled({"mass.nothing": 2})
