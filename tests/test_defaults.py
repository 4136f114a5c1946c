"""One source of defaults (issue 30, item 3): the shipped TOML files. A user's controller or
vehicle file that omits a key gets the shipped value, no field has a default in code that
could disagree with them, and ``--debug`` says which keys a file set."""

import numpy as np
import pytest

from tiltrotor._config import ConfigError, defaults_in_code, merged_over
from tiltrotor.cli import main
from tiltrotor.control.config import (
    ControllerConfig,
    controller_table,
    default_controller_path,
    load_controller_config,
)
from tiltrotor.model.params import (
    ParameterError,
    ParameterFile,
    default_parameter_path,
    load_parameters,
    parameter_table,
)
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop


def test_no_configuration_field_has_a_default_in_code():
    # the shipped TOML is then the only place a default can live: code and file cannot disagree
    assert defaults_in_code(ControllerConfig) == []
    assert defaults_in_code(ParameterFile) == ["source"]  # provenance strings, not a value


def test_a_file_holding_one_key_is_the_shipped_controller_otherwise(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[outer]\nNp = 5\n")
    assert load_controller_config(f) == load_controller_config()
    assert controller_table(f)[1] == ["outer.Np"]
    f.write_text("[outer]\nNp = 4\n")
    mine = load_controller_config(f)
    assert mine.outer.Np == 4 and mine.inner == load_controller_config().inner


def test_a_file_written_before_a_key_existed_flies_exactly_the_shipped_controller(tmp_path):
    # the shipped file without its disturbance_gain and soft_penalty lines (issue 30's case)
    lines = default_controller_path().read_text().splitlines(keepends=True)
    kept = [ln for ln in lines if not ln.startswith(("disturbance_gain", "soft_penalty"))]
    assert len(kept) == len(lines) - 2
    f = tmp_path / "old.toml"
    f.write_text("".join(kept))
    assert load_controller_config(f) == load_controller_config()
    sc = load_scenario().shortened(3.0)
    a = run_closed_loop(sc, load_controller_config(f))
    b = run_closed_loop(sc)
    np.testing.assert_array_equal(a["x"], b["x"])


def test_one_key_flies_exactly_the_shipped_controller(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[outer]\nNp = 5\n")
    sc = load_scenario().shortened(2.0)
    a = run_closed_loop(sc, load_controller_config(f), loop="python")
    b = run_closed_loop(sc, loop="python")
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["u"], b["u"])


def test_a_file_reads_over_the_controller_of_the_vehicle_it_flies(tmp_path):
    # a one-key file on the hardware vehicle keeps its servo tuning (the paper's, read over a
    # position-servo vehicle, has no certified servo inner loop); `extends` says it explicitly
    hardware = load_parameters("hardware")
    f = tmp_path / "c.toml"
    f.write_text("[outer]\nNp = 5\n")
    assert load_controller_config(f, hardware) == load_controller_config("hardware")
    assert load_controller_config(f, load_parameters()) == load_controller_config()
    assert controller_table(f, hardware)[1] == ["outer.Np"]
    f.write_text('extends = "hardware"\n[outer]\nNp = 4\n')
    mine = load_controller_config(f)
    assert mine.outer.Np == 4 and mine.inner == load_controller_config("hardware").inner
    f.write_text('extends = "paper"\n')  # the paper's tuning, whatever the vehicle
    assert load_controller_config(f, hardware) == load_controller_config()
    f.write_text('extends = "hardwre"\n')
    with pytest.raises(ConfigError, match=r"extends: 'hardwre' is not a shipped controller"):
        load_controller_config(f)


@pytest.mark.parametrize(
    "text, field",
    [
        ("[outer]\nNq = 5\n", "outer.Nq: unknown key"),
        ("[outr]\nNp = 5\n", "outr: unknown key"),
        ("outer = 3\n", "outer: expected a table, as in the shipped file"),
        ("[outer.Np]\nx = 1\n", "outer.Np: expected a value, as in the shipped file"),
        ("[outer]\nNp = 0\n", "outer.Np: must be >= 1"),
    ],
)
def test_a_partial_file_is_still_validated_naming_the_field(tmp_path, text, field):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_controller_config(f)


def test_a_vehicle_file_that_omits_keys_gets_the_shipped_values(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text('[source]\nmass = "my scale"\n\n[mass]\nload = 0.6\n')
    mine, paper = load_parameters(f), load_parameters()
    assert mine.m4 == 0.6 and mine == paper.replace(**{"mass.load": 0.6})
    assert mine.source == {"mass": "my scale"}  # its own provenance, never the paper's
    assert parameter_table(f)[1] == ["source", "mass.load"]
    f.write_text("[mass]\nlod = 0.6\n")
    with pytest.raises(ParameterError, match=r"mass\.lod: unknown key"):
        load_parameters(f)


def test_merged_over_merges_tables_and_replaces_values():
    shipped = {"a": {"x": 1, "y": [1, 2], "t": {"k": 1, "j": 2}}, "b": 2}
    out, mine = merged_over(shipped, {"a": {"y": [3], "t": {"j": 5}}, "c": 1})
    assert out == {"a": {"x": 1, "y": [3], "t": {"k": 1, "j": 5}}, "b": 2, "c": 1}
    assert mine == ["a.y", "a.t.j", "c"]
    assert shipped["a"]["t"]["j"] == 2  # not modified


def test_debug_says_which_keys_a_file_set(tmp_path, capsys):
    c = tmp_path / "c.toml"
    c.write_text("[outer]\nNp = 5\nNc = 2\n")
    v = tmp_path / "v.toml"
    v.write_text("[mass]\nload = 0.5\n")
    assert main(["--debug", "trim", "--params", str(v)]) == 0
    err = capsys.readouterr().err
    assert f"--params {v} sets mass.load; every other key: {default_parameter_path()}" in err
    assert main(["design", "--controller", str(c), "--json", "--debug"]) == 0
    err = capsys.readouterr().err
    assert f"--controller {c} sets outer.Np, outer.Nc; every other key:" in err
