"""The verified cache: records, damaged entries, the codec's allow-list, stale temporaries."""

import dataclasses
import os
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tiltrotor._codec import CodecError, dumps, loads
from tiltrotor.build import cache as _cache
from tiltrotor.build.cache import CacheWarning, read_verified, write_verified
from tiltrotor.build.compiler import compile_native


def test_record_detects_any_change(tmp_path):
    f = write_verified(tmp_path / "a.bin", b"0123456789")
    assert read_verified(f, "test") == b"0123456789"
    f.write_bytes(b"0123456788")  # same size, one byte changed
    with pytest.warns(CacheWarning, match=str(f)):
        assert read_verified(f, "test") is None
    f.with_name("a.bin.sha256").unlink()
    with pytest.warns(CacheWarning):
        assert read_verified(f, "test") is None
    assert read_verified(tmp_path / "missing", "test") is None  # absent: silently None


def test_truncated_library_is_recompiled_not_loaded(tmp_path, monkeypatch):
    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    fun = ca.Function("cache_probe", [x], [ca.sin(x) * 3])
    f1 = compile_native(fun)
    (lib,) = tmp_path.glob("cache_probe_*.so")
    # a killed copy: loading it would crash (SIGBUS). Written to a new inode, as a killed writer
    # would have, since this process has the original mapped.
    part = tmp_path / "partial"
    part.write_bytes(lib.read_bytes()[:200])
    os.replace(part, lib)
    with pytest.warns(CacheWarning, match="compiled cache_probe"):
        f2 = compile_native(fun)
    np.testing.assert_array_equal(f2([0.5, 1.0]), f1([0.5, 1.0]))
    assert read_verified(lib, "lib") is not None


@dataclasses.dataclass(frozen=True)
class _Leaf:
    a: np.ndarray
    t: tuple
    v: float


@dataclasses.dataclass(frozen=True)
class _Node:
    leaf: _Leaf
    d: dict
    none: object = None


def test_codec_round_trip_and_allow_list():
    obj = _Node(
        _Leaf(np.arange(6.0).reshape(2, 3), (1, "s", (True,)), float("nan")),
        {"x": [1.5, -np.inf], "c": np.array([1 + 2j])},
    )
    back = loads(dumps(obj, [_Node, _Leaf]), [_Node, _Leaf])
    assert type(back.leaf.t[2]) is tuple and back.leaf.t == (1, "s", (True,))
    np.testing.assert_array_equal(back.leaf.a, obj.leaf.a)
    assert np.isnan(back.leaf.v) and back.d["x"] == [1.5, -np.inf]
    assert back.d["c"].dtype == complex and not back.leaf.a.flags.writeable
    with pytest.raises(CodecError, match="not allowed"):
        loads(dumps(obj, [_Node, _Leaf]), [_Node])
    with pytest.raises(CodecError, match="not in the allowed"):
        dumps(obj, [_Leaf])
    with pytest.raises(CodecError):
        dumps(_Leaf(np.array([object()]), (), 0.0), [_Leaf])
    with pytest.raises(CodecError, match="not a stored design"):
        loads(b"garbage", [_Node])


def test_stale_temporaries_are_removed(tmp_path, monkeypatch):
    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path))
    stale = tmp_path / ".tmp-123-abc"
    fresh = tmp_path / ".tmp-456-def"
    stale.mkdir()
    fresh.mkdir()
    old = time.time() - 2 * _cache._STALE_SECONDS
    os.utime(stale, (old, old))
    _cache._remove_stale_temporaries.cache_clear()
    _cache.cache_dir()
    assert not stale.exists() and fresh.exists()


def test_native_flags_carry_the_cpu_and_portable_mode_drops_them(monkeypatch):
    """-march=native libraries are keyed by the CPU (a shared cache or a worker on another CPU
    never loads them); TILTROTOR_PORTABLE=1 compiles without it."""
    from tiltrotor.build import compiler as compiled

    flags = compiled._cflags.__wrapped__()
    if "-march=native" in flags:
        assert any(compiled._cpu_identity() in f for f in flags)
        assert compiled._cpu_identity() in compiled._platform_tag()
    monkeypatch.setenv("TILTROTOR_PORTABLE", "1")
    monkeypatch.delenv("TILTROTOR_OPTIMIZE")  # the default level (the tests compile at -O1)
    assert "-march=native" not in compiled._cflags.__wrapped__()
    assert compiled._cflags.__wrapped__() == compiled._BASE_CFLAGS


def test_objects_are_shared_between_libraries_and_keyed_by_their_headers(tmp_path, monkeypatch):
    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path))
    from tiltrotor.build.compiler import compile_sources

    a = {"one.c": '#include "h.h"\nint one(void) { return K; }\n', "h.h": "#define K 1\n"}
    lib1 = compile_sources("probe", {**a, "two.c": "int two(void) { return 2; }\n"})
    objects = sorted(p.name for p in tmp_path.glob("*.o"))
    lib2 = compile_sources("probe", {**a, "two.c": "int two(void) { return 3; }\n"})
    assert lib1 != lib2
    new = sorted(p.name for p in tmp_path.glob("*.o"))
    assert len(new) == 3 and set(objects) <= set(new)  # one.o reused, two.o recompiled
    lib3 = compile_sources("probe", {**a, "h.h": "#define K 2\n", "two.c": "int two(void);\n"})
    assert lib3 not in (lib1, lib2) and len(list(tmp_path.glob("one_*.o"))) == 2


def test_the_optimization_level_changes_no_number_of_the_plant(monkeypatch):
    """TILTROTOR_OPTIMIZE (the tests compile at -O1): the plant's forward dynamics compiled at
    -O1 and at -O3 give the same bits on random states, inputs and forces (no fast-math, no FMA
    contraction); a level that is not one is refused, naming the variable."""
    from tiltrotor.build import compiler as compiled
    from tiltrotor.model import load_parameters
    from tiltrotor.model.dynamics import pack_parameters
    from tiltrotor.model.simulate import _xdot_function

    fun = _xdot_function()
    fast, slow = (compile_native(fun, optimize=level) for level in ("-O1", "-O3"))
    rng = np.random.default_rng(33)
    p = pack_parameters(load_parameters())
    for _ in range(50):
        x = rng.uniform(-0.5, 0.5, 20)
        u = np.concatenate([rng.uniform(5, 15, 2), rng.uniform(-0.05, 0.05, 2)])
        d = rng.uniform(-3, 3, 6)
        np.testing.assert_array_equal(fast(x, u, d, p), slow(x, u, d, p))
    monkeypatch.setenv("TILTROTOR_OPTIMIZE", "-Ofast")
    with pytest.raises(compiled.CompileError, match="TILTROTOR_OPTIMIZE"):
        compiled._cflags.__wrapped__()


def test_a_named_source_compiles_at_its_own_level(tmp_path, monkeypatch):
    """TILTROTOR_OPTIMIZE_FILES (the tests compile their largest generated files at -O0): the
    named source's level replaces the one its caller asks for, in its object's key; the other
    sources keep theirs; an item that is not name.c=level is refused, naming the variable."""
    from tiltrotor.build import compiler as compiled

    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path))
    files = {"one.c": "int one(void) { return 1; }\n", "two.c": "int two(void) { return 2; }\n"}
    monkeypatch.setenv("TILTROTOR_OPTIMIZE_FILES", "")
    compiled.compile_sources("probe", files, {"one.c": "-O2"})
    before = {p.name for p in tmp_path.glob("*.o")}
    monkeypatch.setenv("TILTROTOR_OPTIMIZE_FILES", "one.c=-O0")
    compiled.compile_sources("probe", files, {"one.c": "-O2"})
    new = {p.name for p in tmp_path.glob("*.o")} - before
    assert [n.split("_")[0] for n in new] == ["one"]  # two.o reused, one.o at its own level
    assert compiled._file_levels() == {"one.c": "-O0"}
    for bad in ("one.c", "one.c=-Ofast", "one=-O0"):
        monkeypatch.setenv("TILTROTOR_OPTIMIZE_FILES", bad)
        with pytest.raises(compiled.CompileError, match="TILTROTOR_OPTIMIZE_FILES"):
            compiled.compile_sources("probe", files)


# -- concurrent processes (pytest -n, a campaign's local workers) share one cache ---------------

#: Processes that build the same entry at once.
_RACERS = 3
#: How long each build holds its step [s]: the other processes arrive while it runs.
_HOLD_SECONDS = 0.5


def _in_forked_processes(build, n=_RACERS):
    """``build()`` in ``n`` forked processes released at the same moment. Returns, per process,
    (its value, the warnings it emitted); a process that raised fails the test with its error."""
    import multiprocessing
    import warnings

    ctx = multiprocessing.get_context("fork")  # no re-import: the processes start at once
    barrier, results = ctx.Barrier(n), ctx.Queue()

    def child():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                barrier.wait(60)
                value, error = build(), None
            except BaseException as exc:  # noqa: BLE001 - reported to the parent
                value, error = None, f"{type(exc).__name__}: {exc}"
        results.put((value, error, [str(w.message) for w in caught]))

    procs = [ctx.Process(target=child) for _ in range(n)]
    for p in procs:
        p.start()
    out = [results.get(timeout=300) for _ in procs]
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert [e for _, e, _ in out] == [None] * n, out
    return [(v, w) for v, _, w in out]


def _logging(fun, log):
    """``fun`` that first appends this process's id to ``log``, then holds for a while."""

    def logged(*args, **kw):
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        time.sleep(_HOLD_SECONDS)
        return fun(*args, **kw)

    return logged


def test_concurrent_processes_compile_a_library_once_into_verified_entries(tmp_path, monkeypatch):
    """Processes that build the same two-object library at once in a new cache directory (its
    secret key created by whichever comes first): each object and the link run once, every
    process gets the same verified library, nobody warns, no temporary file is left."""
    from tiltrotor.build import compiler

    root = tmp_path / "cache"
    monkeypatch.setenv("TILTROTOR_CACHE", str(root))
    log = tmp_path / "compiler-runs"
    monkeypatch.setattr(compiler, "_run", _logging(compiler._run, log))
    files = {"a.c": "int a(void) { return 1; }\n", "b.c": "int b(void) { return 2; }\n"}

    out = _in_forked_processes(lambda: str(compiler.compile_sources("race_probe", files)))
    assert {w for _, ws in out for w in ws} == set()
    (lib,) = {Path(v) for v, _ in out}
    assert len(log.read_text().splitlines()) == 3  # two objects and one link
    for entry in [lib, *root.glob("*.o")]:
        assert read_verified(entry, "entry") is not None, entry
    assert len(list(root.glob("*.o"))) == 2
    assert not list(root.rglob(".tmp-*"))


def test_concurrent_processes_compute_a_design_once(tmp_path, monkeypatch, design):
    """Processes that need the same design at once: one computes it (the session's design
    stands in for the LMIs), the others wait and read it from the cache, verified."""
    from tiltrotor.control import design as design_mod
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.model import load_parameters

    log = tmp_path / "computations"
    monkeypatch.setattr(design_mod, "_compute_design", _logging(lambda p, c, k: design, log))
    p, c = load_parameters(), load_controller_config()
    where = tmp_path / "designs"

    out = _in_forked_processes(lambda: design_mod.get_design(p, c, directory=where)[1])
    assert {w for _, ws in out for w in ws} == set()
    assert sorted(cached for cached, _ in out) == [False] + [True] * (_RACERS - 1)
    assert len(log.read_text().splitlines()) == 1
    (stored,) = where.glob("*.npz")
    assert read_verified(stored, "design") is not None
    assert not list(where.glob(".tmp-*"))
