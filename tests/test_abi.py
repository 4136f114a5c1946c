"""The C ABI is declared once (tiltrotor.native.abi): the header, the layout functions and the
ctypes side come from that declaration, and a library built from another declaration is
refused when it loads."""

import ctypes
import dataclasses
import re

import pytest

from tiltrotor.build.compiler import compile_sources, compiler_available, open_library
from tiltrotor.native import abi

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler")

DIMS = {"TR_N": 10, "TR_NXNOM": 110, "TR_NTE": 44, "TR_NTV": 20}


def _library(structs, name):
    config = "".join(f"#define {k} {v}\n" for k, v in DIMS.items())
    files = {"tr_config.h": config, **abi.abi_files(structs)}
    lib = open_library(
        compile_sources(name, files),
        ("tr_abi_sizeof", "tr_abi_offsetof", "tr_abi_fieldsize", "tr_abi_fieldname"),
    )
    return lib


def _swapped(struct, i, j):
    fields = list(struct.fields)
    fields[i], fields[j] = fields[j], fields[i]
    return dataclasses.replace(struct, fields=tuple(fields))


def test_the_declaration_and_the_library_agree():
    lib = _library(abi.STRUCTS, "tr_abi_test")
    abi.check_layout(lib, DIMS)
    for i, s in enumerate(abi.STRUCTS):
        cls = s.ctypes_class(DIMS)
        assert lib.tr_abi_sizeof(i) == ctypes.sizeof(cls)
        assert [lib.tr_abi_offsetof(i, j) for j in range(len(s.fields))] == [
            getattr(cls, f.name).offset for f in s.fields
        ]


def test_the_header_declares_every_code_and_field_once():
    text = abi.header()
    for group in (abi.OUTER_EVENTS, abi.INNER_EVENTS, abi.FAULTS, abi.STOPS, abi.SAFETY):
        for c in group:
            assert len(re.findall(rf"#define {c.macro}\b", text)) == 1
    for s in abi.STRUCTS:
        body = text.split(f"}} {s.name};")[0].rsplit("typedef struct {", 1)[1]
        names = re.findall(r"(\w+)(?:\[\w+\])?;", body)
        assert names == [f.name for f in s.fields]


def test_one_changed_field_changes_both_sides_and_a_mismatch_is_refused():
    """Reorder two fields of the outer output (the same size: only their names tell them
    apart), then two of different sizes, and retype one counter: the header and the ctypes
    classes change together; a library built from one declaration and checked against the
    other is refused, naming the struct."""
    changed = (abi.COUNTERS, _swapped(abi.OUTER_OUT, 3, 7), abi.SIM)
    assert abi.header(changed) != abi.header()
    old, new = abi.OUTER_OUT.ctypes_class(DIMS), changed[1].ctypes_class(DIMS)
    assert old.error.offset != new.error.offset
    lib_new = _library(changed, "tr_abi_test_changed")
    abi.check_layout(lib_new, DIMS, changed)  # consistent with its own declaration
    with pytest.raises(abi.AbiError, match="tiltrotor_outer_out"):
        abi.check_layout(lib_new, DIMS)  # but not with the shipped one
    lib = _library(abi.STRUCTS, "tr_abi_test")
    with pytest.raises(abi.AbiError, match="tiltrotor_outer_out"):
        abi.check_layout(lib, DIMS, changed)
    sizes = (abi.COUNTERS, _swapped(abi.OUTER_OUT, 0, 4), abi.SIM)  # attitude[2], x_nom[..]
    with pytest.raises(abi.AbiError, match="tiltrotor_outer_out"):
        abi.check_layout(lib, DIMS, sizes)
    # a field of another size at the end, which padding hides from sizeof
    retyped = list(abi.COUNTERS.fields)
    retyped[-1] = dataclasses.replace(retyped[-1], ctype="int")
    counters = dataclasses.replace(abi.COUNTERS, fields=tuple(retyped))
    with pytest.raises(abi.AbiError, match="tiltrotor_counters"):
        abi.check_layout(lib, DIMS, (counters, abi.OUTER_OUT, abi.SIM))


def test_a_struct_the_declaration_lacks_is_refused():
    extra = abi.Struct("tr_extra", (abi.Field("a", "double"),), "an extra struct")
    lib = _library((*abi.STRUCTS, extra), "tr_abi_test_extra")
    with pytest.raises(abi.AbiError, match="more structs"):
        abi.check_layout(lib, DIMS)


def test_the_cascade_library_is_checked_when_it_loads(design, monkeypatch):
    """The real library: NativeCascade's load runs the check (a mismatch would raise)."""
    from tiltrotor.control.baselines import cascade as default_cascade
    from tiltrotor.native import library as cascade
    from tiltrotor.native.loop import closed_loop_library

    # the library of the compiled loop (every test that flies builds it: loaded from the cache)
    nat = closed_loop_library(default_cascade(design.params, design, design.config)).native
    calls = []
    real = abi.check_layout
    monkeypatch.setattr(abi, "check_layout", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    cascade.native_library(nat.sources)  # loaded again (from the cache): checked again
    assert calls and calls[0]["TR_NXNOM"] == nat.dims["TR_NXNOM"]
