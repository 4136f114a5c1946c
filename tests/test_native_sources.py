"""What the C library's sources take from the design: the structural nonzeros of the terminal
rows' generators (``TR_AFW_START``, ``TR_AFW_ROW``), which the outer step's support sum walks
instead of every entry."""

import re

import numpy as np

from tiltrotor.control.outer import OuterController
from tiltrotor.control.outer_step import pre_function
from tiltrotor.native.sources import _afw_pattern


def _int_array(text: str, name: str) -> np.ndarray:
    body = re.search(rf"static const int {name}\[\d+\] = \{{([^}}]*)\}};", text).group(1)
    return np.array([int(v) for v in body.split(",")])


def test_afw_pattern_holds_every_entry_that_can_be_nonzero(design, plant, rng):
    outer = OuterController(plant.params, design.outer)
    pre, dims = pre_function(outer)
    start, rows = _afw_pattern(pre)
    nafw = dims["nafw"]
    assert start.shape == (nafw + 1,) and start[0] == 0 and start[-1] == rows.size
    assert np.all(np.diff(start) >= 0) and np.all((rows >= 0) & (rows < 10))
    inside = np.zeros((10, nafw), dtype=bool)
    for j in range(nafw):
        inside[rows[start[j] : start[j + 1]], j] = True
    assert not inside.all()  # the paper design has structural zeros to skip
    out = pre.name_out().index("AfW")
    x0, mem = design.trim.x, np.zeros(pre.size_in(2)[0])
    for _ in range(20):  # flight-like states and references: off the pattern, exact zeros
        x = x0 + np.concatenate([rng.uniform(-0.3, 0.3, 10), rng.uniform(-0.5, 0.5, 10)])
        planar = rng.uniform(-1.0, 1.0, 6)
        afw = np.array(pre(x, planar, mem)[out])
        assert np.all(afw[~inside] == 0.0)


def test_config_header_carries_the_pattern(design, plant):
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.native.library import NativeCascade

    native = NativeCascade(plant.params, design, load_controller_config())
    text = native.sources.files["tr_config.h"]
    outer = OuterController(plant.params, design.outer)
    start, rows = _afw_pattern(pre_function(outer)[0])
    assert np.array_equal(_int_array(text, "TR_AFW_START"), start)
    assert np.array_equal(_int_array(text, "TR_AFW_ROW"), rows)


def test_the_terminal_rows_left_to_the_library_are_the_generated_ones_to_the_bit(
    design, plant, rng
):
    """``tr_outer_pre`` without its terminal rows keeps every other output, and the rows the
    library computes instead (``terminal_rows`` in ``tiltrotor.c``: F Gam_Np and f_o - F PhiX_Np,
    each sum over the state index in ascending order) are the generated ones exactly."""
    from tiltrotor.native.sources import _without_terminal_rows

    outer = OuterController(plant.params, design.outer)
    pre, dims = pre_function(outer)
    cut = _without_terminal_rows(pre, dims)
    assert cut.name_out() == pre.name_out() and cut.n_instructions() < pre.n_instructions()
    F, n_f, n_con = dims["F"], dims["nF"], dims["ncon"]
    head, last = n_con - n_f, outer.mpc.Np * 10
    names = pre.name_out()
    x0 = design.trim.x
    for _ in range(10):
        x = x0 + np.concatenate([rng.uniform(-0.3, 0.3, 10), rng.uniform(-0.5, 0.5, 10)])
        planar, mem = rng.uniform(-1.0, 1.0, 6), rng.uniform(-0.1, 0.1, pre.size_in(2)[0])
        full = dict(zip(names, (np.array(v) for v in pre(x, planar, mem)), strict=True))
        part = dict(zip(names, (np.array(v) for v in cut(x, planar, mem)), strict=True))
        for name in names:
            rows = head if name in ("C", "upper") else None
            assert np.array_equal(part[name], full[name][:rows]), name
        columns = np.column_stack([full["Gam"][last:], full["PhiX"][last:]])
        sums = np.zeros((n_f, columns.shape[1]))
        for i in range(10):  # the C loop's order, one IEEE operation at a time
            sums = sums + F[:, i : i + 1] * columns[i]
        assert np.array_equal(sums[:, :-1], full["C"][head:])
        assert np.array_equal(outer.mpc.fo - sums[:, -1], full["upper"][head:, 0])
