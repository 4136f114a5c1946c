"""``tiltrotor export-c`` with the extended Kalman filter (issue 32): the exported flight computer
(tiltrotor_fc.h) builds warning-free, needs nothing beyond libm, and fed the readings its filter
was given in a flight of the compiled loop gives that flight's estimates and commands to 1e-9;
the check fails when a reading or a tuning constant is not the flight's.

The generated files take minutes to compile (the filter's tr_gen_ekf.c, 8 MB, one or two at
-O1): their text is the compiled loop's, so the objects the flight's library compiled from them
(the cache's, keyed by that text) are put next to them and make takes them as built; the
hand-written files (the API, the filter's and the cascade's logic, the harness) are compiled by
the export's Makefile with its flags. The generated outer and inner files build warning-free
with those flags in tests/test_export.py; tr_gen_ekf.c does with -std=c99 -pedantic -Wall
-Wextra -Werror at -O0 and -O1 (not repeated here: minutes)."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tiltrotor.build import compiler
from tiltrotor.control.config import load_controller_config
from tiltrotor.model import load_parameters
from tiltrotor.native.ekf import EKF_OPTIMIZE, EKF_STEM
from tiltrotor.native.export import run_check
from tiltrotor.native.export_ekf import EKF_FILES, EKF_FLIGHT_FORMAT
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.replay import export_with_replay

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None or shutil.which("make") is None or shutil.which("nm") is None,
    reason="export-c checks need a C compiler (cc), make and nm; none found on PATH",
)

SECONDS = 2.0  # 167 steps: the flight computer moves its step window on 13 times


#: The generated files and the optimisation the libraries of the package compile them at
#: (:func:`tiltrotor.native.library.native_library`; None: the session's level).
GENERATED = {"tr_gen_outer.c": "-O1", "tr_gen_inner.c": None, f"{EKF_STEM}.c": EKF_OPTIMIZE}


def _seed_generated(out):
    """The cache's objects of the export's generated files (each keyed by its text: compiled
    for the flight's library), put where make finds them built."""
    levels = compiler._file_levels()  # the suite's levels of named files (tests/conftest.py)
    for name, opt in GENERATED.items():
        opt = levels.get(name, opt)
        key = compiler._object_key(name, {name: (out / name).read_text()}, opt)
        obj = compiler.cache_dir() / f"{name[:-2]}_{key}.o"
        if obj.is_file():
            shutil.copy(obj, out / f"{name[:-2]}.o")  # newer than the source: make keeps it


@pytest.fixture(scope="module")
def exported(tmp_path_factory, design):
    out = tmp_path_factory.mktemp("export_ekf")
    scenario = load_scenario("paper-mocap").shortened(SECONDS)
    steps, delay = export_with_replay(out, scenario, load_controller_config(), load_parameters())
    _seed_generated(out)
    report, log = run_check(out)
    return out, steps, report, log


def _harness(out, flight):
    proc = subprocess.run([str(out / "harness"), str(flight)], capture_output=True, text=True)
    return proc.returncode, json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_export_replays_the_compiled_loop_with_its_filter(exported):
    out, steps, report, log = exported
    assert "warning:" not in log and "error:" not in log, log  # 0 compiler diagnostics
    assert all((out / f).is_file() for f in EKF_FILES)
    header = (out / "check" / "flight.txt").read_text().splitlines()[0].split()
    assert header[:2] == EKF_FLIGHT_FORMAT.split() and int(header[2]) == steps == 167
    assert report["pass"] and report["faults"] == 0 and report["refused"] == 0
    assert report["steps"] == 167 and report["outer_steps"] == 17
    # the IMU every step and the mocap's fixes: every reading fused, none too old
    assert report["readings"] > 4 * steps and report["accepted"] == report["readings"]
    assert report["estimate_difference"] <= 1e-9 and report["max_abs_difference"] <= 1e-9
    assert report["static_ram_bytes"] >= report["context_bytes"] > 0
    meta = json.loads((out / "check" / "export.json").read_text())
    assert meta["estimator"]["kinds"] == ["imu", "position", "velocity", "attitude", "tilt"]


def test_the_filter_is_not_the_state(exported):
    """What the check compares is the filter's: the flight's estimate is not its true state."""
    out, steps, _, _ = exported
    res = run_closed_loop(load_scenario("paper-mocap").shortened(SECONDS))
    assert res.meta["loop"] == "compiled"
    error = np.abs(res["x_estimate"][:steps] - res["x"][:steps]).max(axis=0)
    assert error[:3].max() > 1e-5  # mm noise on the fixes: the estimate is off by more


def test_pedantic_c99_no_allocation_nothing_beyond_libm(exported):
    out, _, _, _ = exported
    for src in ("tiltrotor_fc.c", "tr_ekf.c", "harness.c"):
        cmd = ["cc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-fsyntax-only"]
        proc = subprocess.run([*cmd, src], cwd=out, capture_output=True, text=True)
        assert proc.returncode == 0 and not proc.stderr, proc.stderr
    objs = [str(out / f) for f in ("tiltrotor_fc.o", "tr_ekf.o")]
    undefined = subprocess.run(["nm", "-u", *objs], capture_output=True, text=True).stdout
    names = {ln.split()[-1] for ln in undefined.splitlines() if len(ln.split()) == 2}
    assert not names & {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "abort"}
    assert subprocess.run(["make", "-s", "-C", str(out), "nm-check"]).returncode == 0


def test_a_corrupted_reading_fails_the_check(exported, tmp_path):
    out, _, _, _ = exported
    lines = (out / "check" / "flight.txt").read_text().splitlines()
    # a position fix (kind 1) a micrometre off
    at = next(
        i for i, ln in enumerate(lines) if i > 2 and ln.split()[0] == "1" and len(ln.split()) == 8
    )
    fields = lines[at].split()
    fields[2] = repr(float(fields[2]) + 1e-6)
    lines[at] = " ".join(fields)
    bad = tmp_path / "flight.txt"
    bad.write_text("\n".join(lines) + "\n")
    code, report = _harness(out, bad)
    assert code == 1 and not report["pass"] and report["estimate_difference"] > 1e-9
    code, report = _harness(out, out / "check" / "flight.txt")  # the flight's own passes
    assert code == 0 and report["pass"]


def test_a_corrupted_tuning_constant_fails_the_check(exported, tmp_path):
    """The position fixes' variance doubled in tr_fc_config.h: the build passes, the check not."""
    out, _, _, _ = exported
    copy = tmp_path / "export"
    shutil.copytree(out, copy)  # the objects with their times: only what the header feeds rebuilds
    config = copy / "tr_fc_config.h"
    text = config.read_text()
    line = next(
        ln for ln in text.splitlines() if ln.startswith("static const double TR_FC_VARIANCE")
    )
    values = line.split("{")[1].rstrip("};").split(", ")
    position = 6  # kind 1's first entry
    values[position] = repr(2 * float(values[position]))
    config.write_text(text.replace(line, line.split("{")[0] + "{" + ", ".join(values) + "};"))
    with pytest.raises(RuntimeError, match='"pass": false'):
        run_check(copy)


def test_the_window_keeps_the_readings_order(exported, tmp_path):
    """RTK's fixes arrive 10 steps late, the IMU's reading of the same instant long before: the
    flight computer's moves of its step window (every 39 steps here) keep their times equal
    (with times moved by a sum of shifts, the order of the two flipped at step 93 and the
    estimate was 5e-5 off)."""
    out, _, _, _ = exported
    copy = tmp_path / "export"
    shutil.copytree(out, copy)  # the same cascade and filter: only the configuration changes
    scenario = load_scenario("paper-rtk").shortened(1.5)
    steps, _ = export_with_replay(copy, scenario, load_controller_config(), load_parameters())
    assert "#define TR_FC_WINDOW 52" in (copy / "tr_fc_config.h").read_text()
    report, _ = run_check(copy)
    assert report["pass"] and report["steps"] == steps == 125 and report["too_old"] == 0
    assert report["estimate_difference"] <= 1e-9 and report["max_abs_difference"] <= 1e-9


REFUSALS = r"""
#include <math.h>
#include <stdio.h>
#include "tiltrotor_fc.h"
static tiltrotor_fc fc;
int main(void) {
    const double launch[4] = {0.0, 0.0, 0.0, 0.0}, v[6] = {0.0}, bad[6] = {NAN};
    tiltrotor_fc_init(&fc, launch);
    printf("%d %d %d %d", tiltrotor_fc_reading(&fc, TR_FC_HEADING, 0.0, v),
           tiltrotor_fc_reading(&fc, TR_FC_POSITION, TR_FC_TS, v),
           tiltrotor_fc_reading(&fc, TR_FC_POSITION, 0.0, bad), tiltrotor_fc_reading(&fc, 99, 0.0, v));
    int full = 0, n = 0;
    while ((full = tiltrotor_fc_reading(&fc, TR_FC_POSITION, 0.0, v)) == 0) ++n;
    printf(" %d %d\n", full, n);
    return 0;
}
"""


def test_readings_it_cannot_hold_are_refused(exported, tmp_path):
    """A kind the sensors do not report, a reading from the future, a NaN, no such kind, and
    more readings in one step than it holds: each refused with its code, nothing kept."""
    out, _, _, _ = exported
    (tmp_path / "refusals.c").write_text(REFUSALS)
    exe = tmp_path / "refusals"
    cmd = [
        "cc",
        "-std=c99",
        "-Wall",
        "-Wextra",
        "-Werror",
        f"-I{out}",
        str(tmp_path / "refusals.c"),
    ]
    subprocess.run([*cmd, str(out / "libtiltrotor.a"), "-lm", "-o", str(exe)], check=True)
    codes = [
        int(c) for c in subprocess.run([str(exe)], capture_output=True, text=True).stdout.split()
    ]
    config = (out / "tr_fc_config.h").read_text()
    per_step = int(config.split("#define TR_FC_STEP_READINGS ")[1].split()[0])
    assert codes == [-11, -13, -1, -11, -12, per_step]  # TR_FC_ERR_KIND, _TIME, NONFINITE, _FULL


def test_a_users_python_estimator_is_refused(tmp_path, capsys):
    """A flight whose controller read a user's Python estimator: one line naming the field and
    the estimator, exit 2, nothing written."""
    from tiltrotor.cli import main

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_estimator_seam import Passthrough

    res = run_closed_loop(load_scenario().shortened(0.3), estimator=Passthrough(), loop="python")
    flight = res.save(tmp_path / "flight.nc")
    code = main(["export-c", "--out", str(tmp_path / "c"), "--flight", str(flight)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "estimator" in err and "Passthrough" in err
    assert not (tmp_path / "c" / "tiltrotor.h").exists()


def test_a_late_imu_is_refused_before_anything_is_built(tmp_path, capsys):
    """The exported filter steps on the IMU reading of now: an IMU with a delay_ms, and a noise
    delay on a scenario with sensors (which delays the IMU too), are refused in one line
    naming the field, exit 2, before any design or flight."""
    import dataclasses

    from tiltrotor._config import ConfigError, from_table
    from tiltrotor.cli import main
    from tiltrotor.scenario.scenario import Scenario
    from tiltrotor.scenario.sensors import sensor_profiles
    from tiltrotor.sim.replay_ekf import check_estimator_exportable

    imu = next(r for r in sensor_profiles()["mocap-lab"] if r.type == "imu")
    data = load_scenario("paper-mocap").to_dict()
    data["sensor"] = [dataclasses.asdict(imu) | {"type": "imu", "delay_ms": 5.0}]
    with pytest.raises(ConfigError, match=r"^sensor\[0\]\.delay_ms: "):
        check_estimator_exportable(from_table(Scenario, data), None)
    from importlib import resources

    shipped = resources.files("tiltrotor") / "scenarios" / "paper-mocap.toml"
    path = tmp_path / "late.toml"
    path.write_text(shipped.read_text() + '\n[[disturbance]]\ntype = "noise"\ndelay_steps = 1\n')
    code = main(["export-c", str(path), "--duration", "1", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "disturbance: a noise delay_steps" in err
    assert not (tmp_path / "c" / "tiltrotor.h").exists()


def test_the_hardware_vehicles_filter_exports_and_replays(tmp_path):
    """On position servos and lagging rotors the exported filter is the actuated one (33
    entries, tr_ekf_size.h): its replay of the compiled loop's flight holds 1e-9."""
    from tiltrotor.control.config import vehicle_controller

    hardware = load_parameters("hardware")
    config = load_controller_config(vehicle_controller(hardware))
    scenario = load_scenario("paper-mocap").shortened(1.0)
    out = tmp_path / "hw"
    export_with_replay(out, scenario, config, hardware)
    _seed_generated(out)
    report, log = run_check(out)
    assert "warning:" not in log and "error:" not in log, log
    assert "#define TR_EKF_NE 33 " in (out / "tr_ekf_size.h").read_text()
    assert json.loads((out / "check" / "export.json").read_text())["estimator"]["actuated"]
    assert report["pass"] and report["faults"] == 0 and report["refused"] == 0
    assert report["estimate_difference"] <= 1e-9 and report["max_abs_difference"] <= 1e-9
    assert report["accepted"] >= 0.99 * report["readings"] > 0  # the tilts fused too
