"""What the C library's sources take from the design: the structural nonzeros of the terminal
rows' generators (``TR_AFW_START``, ``TR_AFW_ROW``), which the outer step's support sum walks
instead of every entry; and the sources stored in the cache for the next process."""

import json
import re
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest

from tiltrotor.build.cache import CacheWarning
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


def test_the_support_bound_decides_the_qp_as_the_support_itself_does(design, plant, rng):
    """The outer step with the first QP decided on a bound of the terminal support where that
    can decide it (``TR_SUPPORT_BOUND``) against the same library always with the support:
    every output of every step the same to the bit, over states and references that leave the
    QP unconstrained, make rows active, or make it infeasible (the rate rows dropped, the soft
    problem), in a sequence that carries plans and the rate rows' reference."""
    import ctypes

    from tiltrotor.build.compiler import load_library
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.native import abi
    from tiltrotor.native.library import EVENTS, NativeCascade

    native = NativeCascade(plant.params, design, load_controller_config())
    files = dict(native.sources.files)
    line = "#define TR_SUPPORT_BOUND 1"
    assert line in files["tiltrotor.c"]
    files["tiltrotor.c"] = files["tiltrotor.c"].replace(line, "#define TR_SUPPORT_BOUND 0")
    exact = load_library("tiltrotor_cascade", files, {"tr_gen_outer.c": "-O2"}, ())
    d = ctypes.POINTER(ctypes.c_double)
    libs = [native.lib, exact]
    for lib in libs:
        lib.tiltrotor_init.argtypes = [ctypes.c_void_p]
        lib.tiltrotor_outer_step.argtypes = [ctypes.c_void_p, d, d, ctypes.c_void_p]
    ctx = [ctypes.create_string_buffer(native.lib.tiltrotor_ctx_size()) for _ in libs]
    for lib, c in zip(libs, ctx, strict=True):
        lib.tiltrotor_init(c)
    out_t = abi.OUTER_OUT.ctypes_class(native.dims)
    amax = design.outer.config.accel_max
    x, r = np.zeros(20), np.zeros(20)
    events, actives = 0, set()
    for k in range(300):
        far = k % 25 in (10, 11, 12)  # infeasible steps in a row: the fallbacks
        x[:] = design.trim.x
        x[0:2] += rng.uniform(-2.0, 2.0, 2) if far else rng.uniform(-0.4, 0.4, 2)
        x[5] += rng.uniform(-np.pi, np.pi)
        x[8:10] += rng.uniform(-0.08, 0.08, 2)
        x[10:12] += rng.uniform(-0.6, 0.6, 2)
        ref = np.zeros((4, 5))
        ref[0:2, 2] = 0.0 if k % 4 == 0 else rng.uniform(-amax, amax, 2)
        ref[0:2, 1] = rng.uniform(-0.5, 0.5, 2)
        r[:] = ref.ravel()
        results = []
        for lib, c in zip(libs, ctx, strict=True):
            out = out_t()
            ev = lib.tiltrotor_outer_step(
                c, x.ctypes.data_as(d), r.ctypes.data_as(d), ctypes.byref(out)
            )
            results.append((ev, bytes(out)))
            events |= ev
            actives.add(int(out.n_active))
        assert results[0] == results[1], k
    # unconstrained QPs (decided on the bound), active rows, dropped rate rows, soft problems
    assert (
        {0, 1, 2} <= actives and events & EVENTS[0]["rate_dropped"] and events & EVENTS[0]["soft"]
    )


def _fresh_cascade(params, design, config, **kw):
    """A NativeCascade built as a new process builds it (this process's libraries forgotten)."""
    from tiltrotor.native import library

    saved = dict(library._BUILT)
    library._BUILT.clear()
    try:
        return library.NativeCascade(params, design, config, **kw)
    finally:
        library._BUILT.clear()
        library._BUILT.update(saved)


def _payload(entry: Path) -> bytes | None:
    """A stored cascade entry's JSON text, None where it does not decompress (a kept test
    cache keeps entries the damage test below left under keys no later run rewrote)."""
    try:
        return zlib.decompress(entry.read_bytes())
    except zlib.error:
        return None


def _entries_holding(cache, files: dict) -> set:
    """The names of the stored cascade entries whose files are ``files`` (a kept test cache
    holds those of earlier runs too)."""
    return {
        p.name
        for p in (Path(cache) / "cascades").glob("*.json.z")
        if (text := _payload(p)) is not None and json.loads(text)["files"] == files
    }


def test_stored_sources_are_the_generated_ones_and_a_bad_entry_is_generated_again(
    design, plant, test_cache_dir
):
    """A cascade's C files are stored once (``cascades/``) and read back by the next process
    text for text; an entry that fails its HMAC, or that is verified but does not decode, is
    warned about and generated again, equal to the first."""
    from tiltrotor.build.cache import write_verified
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.native.sources import cascade_sources

    config = load_controller_config()
    ref = CascadeController(plant.params, design, config)
    generated = cascade_sources(
        ref.outer.controller, ref.inner, ref.shaper, plant.params, config, design.trim
    )
    first = _fresh_cascade(plant.params, design, config).sources
    assert first.files == generated.files and first.dims == generated.dims
    text = json.dumps({"files": generated.files, "dims": generated.dims}).encode()
    # this cascade's entry (with a kept test cache, those of earlier sources too: all damaged)
    entries = [
        p for p in (Path(test_cache_dir) / "cascades").glob("*.json.z") if _payload(p) == text
    ]
    assert entries
    again = _fresh_cascade(plant.params, design, config).sources
    assert again.files == generated.files and again.dims == generated.dims
    for damage, warning in (
        (lambda e: e.write_bytes(e.read_bytes()[:-10]), "size or HMAC"),
        (lambda e: write_verified(e, zlib.compress(b'{"files": 1}')), "unusable cascade"),
        (lambda e: write_verified(e, b"not zlib"), "unusable cascade"),
    ):
        for entry in entries:
            damage(entry)
        with pytest.warns(CacheWarning, match=warning):
            rebuilt = _fresh_cascade(plant.params, design, config).sources
        assert rebuilt.files == generated.files and rebuilt.dims == generated.dims
        # stored again, readable without a warning
        with warnings.catch_warnings():
            warnings.simplefilter("error", CacheWarning)
            assert _fresh_cascade(plant.params, design, config).sources.files == generated.files


def test_a_part_edited_in_memory_gets_sources_of_its_own(design, plant, test_cache_dir):
    """The stored sources are keyed by the numbers the controller's parts carry: a controller
    whose inner gain was edited after its construction is not given the stored files of the
    unedited one, and its library carries the edited gain."""
    from tiltrotor.control.cascade import CascadeController
    from tiltrotor.control.config import load_controller_config

    config = load_controller_config()
    plain = _fresh_cascade(plant.params, design, config).sources
    edited = CascadeController(plant.params, design, config)
    edited.inner.gain = edited.inner.gain * 1.01
    got = _fresh_cascade(plant.params, design, config, reference=edited).sources
    assert got.files["tr_config.h"] != plain.files["tr_config.h"]
    # stored under a key of its own, beside the unedited one's
    assert _entries_holding(test_cache_dir, got.files)
    assert _entries_holding(test_cache_dir, plain.files)
    text = got.files["tr_config.h"]
    assert repr(float(edited.inner.gain.ravel(order="F")[0])) in text
