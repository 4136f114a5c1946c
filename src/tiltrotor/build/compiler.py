"""Compile CasADi functions to C shared libraries, cached on disk by a hash of the generated source.

Hot loops call one fused function per step; generating C and compiling it with the system C compiler
removes the CasADi virtual-machine overhead. When no compiler is available the CasADi function is used
as it is (same results, slower), and :func:`compile_native` says so once through ``warnings``.
Libraries live in the verified cache of :mod:`tiltrotor.build.cache`: a damaged one, or one whose
record was not written with the cache's secret (planted there), is recompiled, never loaded.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from .cache import (
    cache_dir,
    discard,
    exclusive,
    read_verified,
    temporary_directory,
    verified_path,
    write_verified,
)
from .progress import check, stage, subprocess_timeout

__all__ = [
    "cache_dir",
    "compile_native",
    "compile_repeated",
    "compile_sources",
    "load_library",
    "open_library",
    "LibraryLoadError",
    "CompileError",
    "NativeFunction",
    "loaded_artifacts",
    "install_artifacts",
    "generate_group",
    "compiler_available",
    "compile_functions",
    "dense_function",
    "quiet_unused",
]

_BASE_CFLAGS = ("-O3", "-fPIC", "-shared", "-fno-math-errno")
_LEVELS = ("", "-O0", "-O1", "-O2", "-O3")  # TILTROTOR_OPTIMIZE (empty: -O3)
#: Per-source levels (``name.c=-O0,other.c=-O1``) over every other choice of that source's.
_FILE_LEVELS = "TILTROTOR_OPTIMIZE_FILES"
_WARNED = False
#: Libraries this process has compiled or loaded, by file name (what a campaign ships to workers).
_LOADED: dict[str, Path] = {}


class CompileError(RuntimeError):
    """The C compiler failed on generated code."""


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def compiler_available() -> bool:
    """Whether a C compiler exists (``CC``, ``cc`` or ``gcc``)."""
    return _compiler() is not None


@functools.cache
def _cpu_identity() -> str:
    """What ``-march=native`` compiles for: the CPU model and its feature flags (Linux), else
    the processor string. Part of every cache key and artifact tag, so a library built for one
    CPU is never loaded on another (a shared cache, a cluster's workers)."""
    import platform

    try:
        info = Path("/proc/cpuinfo").read_text()
        wanted = [ln for ln in info.splitlines() if ln.startswith(("model name", "flags"))]
        text = "\n".join(sorted(set(wanted)))
    except OSError:
        text = f"{platform.machine()} {platform.processor()}"
    return hashlib.sha256(text.encode()).hexdigest()[:12]


@functools.cache
def _cflags() -> tuple[str, ...]:
    """The flags of every compiled library: ``-O3`` and, where the compiler accepts it,
    ``-march=native`` (the CPU's vector and FMA instructions: the plant evaluation 1.5 x
    faster on the 2-core sandbox, ``benchmarks/plant.py``). ``TILTROTOR_PORTABLE=1`` leaves it
    out (libraries for a cluster of mixed CPUs). ``TILTROTOR_OPTIMIZE`` (``-O0`` .. ``-O3``)
    replaces ``-O3`` (the test suite sets ``-O1``: the generated plant compiles in a quarter
    less time, with the same numbers: no fast-math and no FMA contraction, so every operation
    rounds as IEEE 754 says at any level); it is in every cache key. ``TILTROTOR_OPTIMIZE_FILES``
    sets the level of named sources (:func:`_file_levels`)."""
    cc = _compiler()
    level = os.environ.get("TILTROTOR_OPTIMIZE", "")
    if level not in _LEVELS:
        raise CompileError(f"TILTROTOR_OPTIMIZE: expected one of {', '.join(_LEVELS[1:])}")
    base = tuple(level if f == "-O3" and level else f for f in _BASE_CFLAGS)
    if cc is None or os.environ.get("TILTROTOR_PORTABLE", "") not in ("", "0"):
        return base
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "probe.c")
        src.write_text("int tiltrotor_probe(void) { return 0; }\n")
        probe = subprocess.run(
            [cc, "-march=native", "-c", str(src), "-o", str(Path(tmp, "probe.o"))],
            capture_output=True,
        )
    if probe.returncode != 0:
        return base
    # no FMA contraction: every sum and product rounds as numpy and the Python oracles round
    # (contracted, near-threshold decisions such as the inner loop's singular-Delta test flip)
    return (
        *base,
        "-march=native",
        "-ffp-contract=off",
        f"-DTILTROTOR_CPU={_cpu_identity()}",
    )


class NativeFunction:
    """Call a compiled CasADi function through ctypes with preallocated buffers.

    CasADi's own Python call converts every argument and costs tens of microseconds; this wrapper
    costs a few. Inputs must be dense; outputs are densified. Arguments are copied into internal
    buffers (any array-like of the right size, column-major for matrices), and outputs are returned
    as new numpy arrays of the function's output shapes (vectors as 1-D arrays).

    Parameters
    ----------
    fun : casadi.Function
        The symbolic function (for names and shapes).
    lib : Path
        Shared library generated from ``fun`` by :func:`compile_native`.
    """

    def __init__(self, fun: ca.Function, lib: Path):
        self.name = fun.name()
        self._lib = open_library(lib, (self.name, f"{self.name}_work"))
        self._fn = getattr(self._lib, self.name)
        self._fn.restype = ctypes.c_int
        n_in, n_out = fun.n_in(), fun.n_out()
        self.in_shapes = [fun.size_in(i) for i in range(n_in)]
        self.out_shapes = [fun.size_out(i) for i in range(n_out)]
        for i in range(n_in):
            if not fun.sparsity_in(i).is_dense():
                raise ValueError(f"{self.name}: input {i} must be dense")
        self._in = [np.zeros(r * c) for r, c in self.in_shapes]
        self._out = [np.zeros(r * c) for r, c in self.out_shapes]
        sz_arg, sz_res, sz_iw, sz_w = (ctypes.c_longlong() for _ in range(4))
        work = getattr(self._lib, f"{self.name}_work")
        work(*(ctypes.byref(v) for v in (sz_arg, sz_res, sz_iw, sz_w)))
        dp = ctypes.POINTER(ctypes.c_double)
        self._argv = (dp * max(sz_arg.value, n_in))()
        self._resv = (dp * max(sz_res.value, n_out))()
        for i, buf in enumerate(self._in):
            self._argv[i] = buf.ctypes.data_as(dp)
        for i, buf in enumerate(self._out):
            self._resv[i] = buf.ctypes.data_as(dp)
        self._iw = np.zeros(max(sz_iw.value, 1), dtype=np.int64)
        self._w = np.zeros(max(sz_w.value, 1))
        self._args = (
            self._argv,
            self._resv,
            self._iw.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong)),
            self._w.ctypes.data_as(dp),
            ctypes.c_int(0),
        )
        self._vector_out = [c == 1 for _, c in self.out_shapes]

    def __call__(self, *args):
        if len(args) != len(self._in):
            raise TypeError(f"{self.name}: expected {len(self._in)} arguments, got {len(args)}")
        for buf, a in zip(self._in, args, strict=True):
            if np.ndim(a) > 1:
                a = np.ravel(a, order="F")
            buf[:] = a
        if self._fn(*self._args) != 0:
            raise RuntimeError(f"{self.name}: evaluation failed")
        outs = [
            o.copy() if vec else o.reshape(shape, order="F").copy()
            for o, vec, shape in zip(self._out, self._vector_out, self.out_shapes, strict=True)
        ]
        return outs[0] if len(outs) == 1 else tuple(outs)


def compile_native(fun: ca.Function, optimize: str | None = None):
    """Compile ``fun`` and return a fast callable (``NativeFunction``, or a numpy-returning
    wrapper of the CasADi function when no compiler exists). Outputs are densified.
    ``optimize`` replaces ``-O3`` (``"-O1"`` for large analysis-only functions: compiled in a
    fraction of the time)."""
    dense = _densified(fun)
    lib = _compile_library(dense, optimize=optimize)
    if lib is None:
        return VMFunction(dense)
    return _loaded(
        dense, lib, lambda: _compile_library(dense, allow_fallback=False, optimize=optimize)
    )


_REPEATED_C = """/* Generated by tiltrotor (build.compiler.compile_repeated): {name} applies {step} {n} times,
   its first output fed back as its first input, the other inputs held, the other outputs those
   of the first application. The step's own file is compiled once for every count. The step's
   arguments sit past this function's own in the caller's arg and res arrays, which {name}_work
   sizes for both (CasADi's convention: a function may use the rest of them for its calls). */
int {step}(const double** arg, double** res, long long int* iw, double* w, int mem);
int {step}_work(long long int* sz_arg, long long int* sz_res, long long int* sz_iw,
                long long int* sz_w);

int {name}(const double** arg, double** res, long long int* iw, double* w, int mem) {{
  double x[2][{nx}];
  const double** a = arg + {n_in};
  double** r = res + {n_out};
  int i, k;
  for (i = 0; i < {n_in}; ++i) a[i] = arg[i];
  for (i = 1; i < {n_out}; ++i) r[i] = res[i];
  for (k = 0; k < {n}; ++k) {{
    r[0] = k == {n} - 1 ? res[0] : x[k % 2];
    if ({step}(a, r, iw, w, mem)) return 1;
    a[0] = r[0];
    for (i = 1; i < {n_out}; ++i) r[i] = 0; /* later steps' other outputs: not wanted */
  }}
  return 0;
}}

int {name}_work(long long int* sz_arg, long long int* sz_res, long long int* sz_iw,
                long long int* sz_w) {{
  long long int arg = 0, res = 0;
  {step}_work(&arg, &res, sz_iw, sz_w);
  if (sz_arg) *sz_arg = {n_in} + (arg > {n_in} ? arg : {n_in});
  if (sz_res) *sz_res = {n_out} + (res > {n_out} ? res : {n_out});
  return 0;
}}
"""


def compile_repeated(fun: ca.Function, step: ca.Function, n: int):
    """``fun`` (``step`` applied ``n`` >= 1 times: its first output fed back as its first
    input, the other inputs held, the other outputs the first application's), compiled as a
    loop of ``n`` calls of ``step`` in a file of its own: the step's object, the same text for
    every ``n``, is compiled once and shared (a plant integrated over another count of
    substeps compiled in seconds each, the step again every time). The same callable as
    :func:`compile_native` (a ``VMFunction`` of ``fun`` without a compiler)."""
    if _compiler() is None or n < 1:
        return compile_native(fun)
    step = _densified(step)
    name = fun.name()
    if step.sparsity_out(0) != step.sparsity_in(0) or not step.sparsity_in(0).is_dense():
        raise ValueError(f"{step.name()}: its first output must be its first input, dense")
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{step.name()}.c", {"with_header": False})
        cg.add(step)
        cg.generate(tmp + os.sep)
        body = Path(tmp, f"{step.name()}.c").read_text()
    loop = _REPEATED_C.format(
        name=name,
        step=step.name(),
        n=int(n),
        nx=step.nnz_in(0),
        n_in=step.n_in(),
        n_out=step.n_out(),
    )
    files = {f"{step.name()}.c": body, f"{name}.c": loop}
    dense = _densified(fun)
    return _loaded(dense, compile_sources(name, files), lambda: compile_sources(name, files))


def _loaded(dense: ca.Function, lib: Path, rebuild) -> NativeFunction:
    """``dense`` from the library ``lib``; a cached library with a valid record that is yet
    not the library (it does not load, or lacks a symbol) is discarded and ``rebuild()`` once."""
    try:
        return NativeFunction(dense, lib)
    except LibraryLoadError as exc:
        _discard(lib, exc)
        return NativeFunction(dense, rebuild())


def _densified(fun: ca.Function) -> ca.Function:
    """``fun`` with dense outputs (what :func:`compile_native` compiles)."""
    ins = [ca.MX.sym(fun.name_in(i), fun.sparsity_in(i)) for i in range(fun.n_in())]
    return ca.Function(
        fun.name(),
        ins,
        [ca.densify(o) for o in fun.call(ins)],
        fun.name_in(),
        fun.name_out(),
    )


class VMFunction:
    """Fallback with the NativeFunction calling convention on CasADi's virtual machine."""

    def __init__(self, fun: ca.Function):
        self._f = fun
        self._vector_out = [fun.size_out(i)[1] == 1 for i in range(fun.n_out())]

    @property
    def function(self) -> ca.Function:
        """The CasADi function it evaluates (e.g. to ``map`` it over many points)."""
        return self._f

    def __call__(self, *args):
        res = self._f(*args)
        res = res if isinstance(res, tuple) else (res,)
        outs = [
            np.array(r).ravel() if v else np.array(r)
            for r, v in zip(res, self._vector_out, strict=True)
        ]
        return outs[0] if len(outs) == 1 else tuple(outs)


def _compile_library(
    fun: ca.Function, allow_fallback: bool = True, optimize: str | None = None
) -> Path | None:
    global _WARNED
    cc = _compiler()
    if cc is None:
        if not allow_fallback:
            raise CompileError("no C compiler found (set CC)")
        if not _WARNED:
            warnings.warn(
                "no C compiler found: using CasADi's virtual machine (slower)", stacklevel=3
            )
            _WARNED = True
        return None
    name = fun.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(fun)
        cg.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_text()
    return compile_sources(
        name, {f"{name}.c": source}, {f"{name}.c": optimize} if optimize else None
    )


class LibraryLoadError(CompileError):
    """A compiled library does not load or lacks an expected symbol."""


def open_library(path: Path, symbols=()) -> ctypes.CDLL:
    """``ctypes.CDLL(path)`` with each of ``symbols`` checked; a library that does not load or
    lacks one is unloaded again and a :class:`LibraryLoadError` names what is missing."""
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise LibraryLoadError(f"{path}: does not load ({exc})") from None
    missing = [s for s in symbols if not hasattr(lib, s)]
    if missing:
        import _ctypes

        _ctypes.dlclose(lib._handle)  # so that the rebuilt file is loaded, not this one again
        raise LibraryLoadError(f"{path}: no symbol {missing[0]}")
    return lib


def _discard(path: Path, why: Exception) -> None:
    """Warn about and delete a cached library (and its record) that is not what it should be."""
    discard(path, str(why).removeprefix(f"{path}: "))
    _LOADED.pop(path.name, None)


def load_library(
    name: str, files: dict[str, str], optimize: dict | None = None, symbols=()
) -> ctypes.CDLL:
    """:func:`compile_sources`, then the library loaded with ``symbols`` checked. A cached
    library that passes its size/HMAC record but does not load or lacks a symbol (written by
    another build, or tampered with together with its record) gets a :class:`CacheWarning` and
    is rebuilt, as a truncated one is."""
    path = compile_sources(name, files, optimize)
    try:
        return open_library(path, symbols)
    except LibraryLoadError as exc:
        _discard(path, exc)
    return open_library(compile_sources(name, files, optimize), symbols)


def compile_sources(name: str, files: dict[str, str], optimize: dict | None = None) -> Path:
    """Compile C sources (``{file name: text}``; the ``.c`` files are compiled, the others are
    headers they include) into one shared library in the verified cache. Returns its path.

    Every ``.c`` file becomes an object file cached under a hash of its text, the headers it
    includes (``#include "..."``, recursively), the flags and the CasADi version, so a library
    that shares a large generated file with an earlier one (the plant, the inner loop) only
    compiles what changed. The library is cached under the hash of those keys: a library in
    the cache (or installed by :func:`install_artifacts`) loads without its objects.
    ``optimize`` maps a source to another optimization flag than ``-O3`` (``"-O1"`` for the
    generated outer-loop file: straight-line code that gcc compiles 10 x faster at ``-O1`` and
    runs as fast, while the plant and the inner loop gain from ``-O3``).

    Raises
    ------
    CompileError
        If no C compiler exists or it fails.
    """
    cc = _compiler()
    if cc is None:
        raise CompileError("no C compiler found (set CC)")
    sources = sorted(f for f in files if f.endswith(".c"))
    optimize = {**(optimize or {}), **_file_levels()}
    keys = {fname: _object_key(fname, files, optimize.get(fname)) for fname in sources}
    digest = hashlib.sha256(" ".join(_cflags()).encode() + ca.__version__.encode())
    for fname in sources:
        digest.update(fname.encode() + b"\0" + keys[fname].encode())
    lib = cache_dir() / f"{name}_{digest.hexdigest()[:16]}.so"
    with exclusive(lib):  # one process compiles, the others wait and load it
        if verified_path(lib, f"compiled {name}") is None:
            with stage(f"compiling {name}"):
                _link(cc, lib, name, sources, files, keys, optimize)
    _LOADED[lib.name] = lib
    return lib


def _file_levels() -> dict[str, str]:
    """``TILTROTOR_OPTIMIZE_FILES`` as ``{source: level}``: a level for a named source that
    replaces both the default and the one its caller asks for (the test suite compiles its
    largest generated files at ``-O0``: a fraction of the compiler time, and the same numbers,
    no fast-math and no FMA contraction at any level). Part of every key it changes."""
    value = os.environ.get(_FILE_LEVELS, "")
    levels = {}
    for item in filter(None, (v.strip() for v in value.split(","))):
        fname, _, level = item.partition("=")
        if not fname.endswith(".c") or level not in _LEVELS[1:]:
            raise CompileError(
                f"{_FILE_LEVELS}: expected name.c=level items (level one of "
                f"{', '.join(_LEVELS[1:])}) separated by commas, got {item!r}"
            )
        levels[fname] = level
    return levels


def _link(cc, lib: Path, name: str, sources, files, keys, optimize) -> None:
    """Compile the objects (cached) and link them into ``lib`` (written verified)."""
    with temporary_directory() as tmp:
        paths = []
        for fname in sources:
            path = Path(tmp, fname[:-2] + ".o")
            path.write_bytes(_compile_object(cc, fname, files, keys[fname], optimize.get(fname)))
            paths.append(str(path))
        out = Path(tmp, lib.name)
        _run([cc, *_cflags(), *paths, "-o", str(out), "-lm"], name)
        write_verified(lib, out.read_bytes())  # atomic, with its size/HMAC record


def _includes(fname: str, files: dict[str, str], seen: set) -> list[str]:
    """The local headers ``fname`` includes, recursively (each once, sorted)."""
    for line in files[fname].splitlines():
        line = line.strip()
        if line.startswith("#include") and '"' in line:
            inc = line.split('"')[1]
            if inc in files and inc not in seen:
                seen.add(inc)
                _includes(inc, files, seen)
    return sorted(seen)


def _object_flags(opt: str | None) -> list[str]:
    flags = [f for f in _cflags() if f != "-shared"]
    return flags if opt is None else [opt if f.startswith("-O") else f for f in flags]


def _object_key(fname: str, files: dict[str, str], opt: str | None = None) -> str:
    """Hash of one source, the local headers it includes, the flags and the CasADi version."""
    digest = hashlib.sha256(" ".join(_object_flags(opt)).encode() + ca.__version__.encode())
    for part in [fname, *_includes(fname, files, set())]:
        digest.update(part.encode() + b"\0" + files[part].encode() + b"\0")
    return digest.hexdigest()[:16]


def _compile_object(
    cc: str, fname: str, files: dict[str, str], key: str, opt: str | None = None
) -> bytes:
    """The object file of one source, from the cache or compiled."""
    obj = cache_dir() / f"{fname[:-2]}_{key}.o"
    with exclusive(obj):  # a large generated file is compiled by one process only
        return _cached_object(cc, fname, files, obj, opt)


def _cached_object(cc: str, fname: str, files: dict[str, str], obj: Path, opt) -> bytes:
    data = read_verified(obj, f"object {fname}")
    if data is None:
        with temporary_directory() as tmp:
            for part, text in files.items():
                Path(tmp, part).write_text(text)
            out = Path(tmp, obj.name)
            _run([cc, *_object_flags(opt), "-c", str(Path(tmp, fname)), "-o", str(out)], fname)
            data = out.read_bytes()
            write_verified(obj, data)
    return data


def _run(cmd: list[str], what: str) -> None:
    try:  # inside a wall-clock budget (design --timeout) the compiler gets what is left
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=subprocess_timeout())
    except subprocess.TimeoutExpired:
        check(f"compiling {what}")  # the budget is spent: say so
        raise
    if proc.returncode != 0:
        raise CompileError(f"compiling {what} failed:\n{proc.stderr[-2000:]}")


def _platform_tag() -> str:
    import platform
    import sys

    native = "-native-" + _cpu_identity() if "-march=native" in _cflags() else ""
    return f"{sys.platform}-{platform.machine()}-casadi{ca.__version__}{native}"


def loaded_artifacts() -> dict:
    """The compiled libraries of this process as ``{"platform": tag, "files": {name: bytes}}``,
    verified against their cache records (to prepare workers without compiling there)."""
    files = {}
    for name, path in _LOADED.items():
        data = read_verified(path, f"compiled {name}")
        if data is not None:
            files[name] = data
    return {"platform": _platform_tag(), "files": files}


def install_artifacts(bundle: dict) -> int:
    """Write the libraries of :func:`loaded_artifacts` into this machine's cache, where missing
    or damaged; returns how many were written. A bundle from another platform is ignored (the
    libraries are then compiled here on first use)."""
    if bundle.get("platform") != _platform_tag():
        return 0
    written = 0
    for name, data in bundle["files"].items():
        path = cache_dir() / name
        if Path(name).name != name or not name.endswith(".so"):
            raise ValueError(f"artifact {name!r}: not a library file name")
        if read_verified(path, f"compiled {name}") != data:
            write_verified(path, data)
            written += 1
    return written


def dense_function(fun: ca.Function, name: str, expand: bool = True) -> ca.Function:
    """``fun`` renamed, as one SX function (MX expanded) with dense inputs and outputs: C glue
    reads plain arrays, and SX code keeps its intermediates in registers and locals rather than
    in the work vector (a C library's static RAM). With ``expand=False`` an MX function stays
    MX (its maps and loops stay loops in the generated code instead of being unrolled)."""
    if fun.is_a("MXFunction") and expand:
        fun = fun.expand()
    sym = ca.SX.sym if fun.is_a("SXFunction") else ca.MX.sym
    ins = [sym(fun.name_in(i), *fun.size_in(i)) for i in range(fun.n_in())]
    outs = [ca.densify(o) for o in fun.call(ins)]
    return ca.Function(name, ins, outs, fun.name_in(), fun.name_out())


_DEFINITION = re.compile(r"^(?:[A-Za-z_][A-Za-z0-9_]*[ *]+)+[A-Za-z_][A-Za-z0-9_]*\((.*)\)\s*\{$")


def quiet_unused(source: str) -> str:
    """Generated C with ``(void)p;`` for every parameter at the top of every function: CasADi's
    code leaves some unused, which ``-Wall -Wextra -Werror`` refuses."""
    out = []
    for line in source.splitlines():
        out.append(line)
        m = _DEFINITION.match(line)
        if m and not line.lstrip().startswith(("if", "for", "while", "switch", "else")):
            params = [p.strip() for p in m.group(1).split(",")]
            names = [
                re.findall(r"[A-Za-z_][A-Za-z0-9_]*", p)[-1] for p in params if p and p != "void"
            ]
            if names:
                out.append("  " + " ".join(f"(void){n};" for n in names))
    return "\n".join(out) + "\n"


def generate_group(stem: str, funs) -> dict[str, str]:
    """``{stem}.c`` and ``{stem}.h`` of the functions ``funs`` (already dense, see
    :func:`dense_function`), generated as every library of the package generates them: the
    Python runtime and the C libraries compile the same text, so they share the object file."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{stem}.c", {"with_header": True, "casadi_int": "long long int"})
        for f in funs:
            cg.add(f)
        cg.generate(tmp + os.sep)
        return {
            f"{stem}.c": quiet_unused(Path(tmp, f"{stem}.c").read_text()),
            f"{stem}.h": Path(tmp, f"{stem}.h").read_text(),
        }


def compile_functions(stem: str, funs, optimize: str | None = None, expand: bool = True) -> list:
    """The dense forms of ``funs`` (renamed as they are; see :func:`dense_function` for
    ``expand``) generated into one file, compiled (with ``optimize`` instead of ``-O3`` when
    given) and loaded: a fast callable per function (:class:`NativeFunction`), or CasADi's
    virtual machine without a C compiler."""
    dense = [dense_function(f, f.name(), expand) for f in funs]
    if _compiler() is None:
        _compile_library(dense[0])  # warns once
        return [VMFunction(f) for f in dense]
    files = generate_group(stem, dense)
    opt = {f"{stem}.c": optimize} if optimize else None
    path = compile_sources(stem, files, opt)
    try:
        return [NativeFunction(f, path) for f in dense]
    except LibraryLoadError as exc:
        _discard(path, exc)
        path = compile_sources(stem, files, opt)
        return [NativeFunction(f, path) for f in dense]
