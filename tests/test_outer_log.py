"""The outer-step log's one schema (tiltrotor.control.outer_log): every producer (the Python
cascade, the C library, the compiled loop) writes exactly its entries, with their shapes and
types, and the one log class gathers them for both Python loops."""

import numpy as np
import pytest

from tiltrotor.control.outer_log import OUTER_FIELDS, OUTER_LOG, OuterLog, allocate


def _conforms(outer: dict, Np: int) -> None:
    assert list(outer) and set(outer) == set(OUTER_FIELDS)
    for name, value in outer.items():
        f = OUTER_FIELDS[name]
        v = np.asarray(value)
        assert v.shape == f.shape(Np), name
        assert (v.dtype.kind in "iu") == (f.dtype is np.int32), name


def test_both_cascades_report_the_schema(design, trim):
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.model import load_parameters
    from tiltrotor.native.library import NativeCascade

    params, Np = load_parameters(), design.config.outer.Np
    ref = np.zeros((4, 5))
    ref[:3, 0], ref[3, 0] = trim.q[:3], trim.q[5]
    for cls in (CascadeController, NativeCascade):
        ctrl = cls(params, design)
        ctrl.reset(trim)
        _, info = ctrl.step(0.0, np.array(trim.x, dtype=float), ref)
        _conforms(info["outer"], Np)


def test_the_compiled_loop_and_the_results_follow_the_schema():
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.native import abi
    from tiltrotor.sim import load_scenario, run_closed_loop
    from tiltrotor.sim.results import VARIABLES

    res = run_closed_loop(load_scenario().shortened(0.5), loop="compiled")
    Np = load_controller_config().outer.Np
    logged = {k[len("outer_") :]: res[k] for k in res.arrays if k.startswith("outer_")}
    _conforms({**{k: v[0] for k, v in logged.items()}, "seconds": 0.0}, Np)
    for f in OUTER_LOG:
        if f.name != "seconds":
            assert VARIABLES[f"outer_{f.name}"][1:] == (f.units, f.doc)
            assert logged[f.name].dtype == f.dtype
    # every entry has its pointer in the C loop's struct, of its type
    sim = {fld.name: fld.ctype for fld in abi.SIM.fields}
    for f in OUTER_LOG:
        assert sim[f"o_{f.c_log}"] == ("int *" if f.dtype is np.int32 else "double *")
    assert allocate(3, Np)["x_nom"].shape == (3, Np + 1, 10)


def test_the_log_gathers_outer_steps_preallocated_or_growing():
    infos = [
        {"outer": {"error": np.full(10, k), "status": k, "seconds": 0.1 * k}} for k in range(5)
    ]
    grown, sized = OuterLog(), OuterLog(8)
    for k, info in enumerate(infos):
        grown.record(info)
        grown.record({"saturated": True})  # no outer step: skipped
        sized.record(info, 2 * k - (k > 3))  # at the rows the caller says
    a = grown.arrays()
    assert set(a) == {"error", "status"} and a["status"].dtype == np.int32
    np.testing.assert_array_equal(a["status"], np.arange(5))
    np.testing.assert_array_equal(a["error"][:, 0], np.arange(5.0))
    np.testing.assert_allclose(grown.seconds, 0.1 * np.arange(5))
    b = sized.arrays("outer_")
    assert b["outer_status"].shape == (8,) and list(b["outer_status"]) == [0, 0, 1, 0, 2, 0, 3, 4]
    # a plug-in's own key, first seen later: earlier rows zero, the type from its value
    grown.record({"outer": {"flag": True, "status": 5}})
    assert grown.arrays()["flag"].dtype == np.int32 and list(grown.arrays()["flag"]) == [0] * 5 + [
        1
    ]
    with pytest.raises(IndexError, match="outer step 8"):
        sized.record(infos[0], 8)
