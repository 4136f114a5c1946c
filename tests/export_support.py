"""Shared by the export-c tests: ``make check`` reusing the object files an earlier export of
the session compiled from the same text.

Each export's ``make check`` compiles the generated C again at ``-O2`` (the inner loop's
``tr_gen_inner.c`` alone is about 1 MB), and the exports of the paper vehicle share most of it.
An object file is reused only for the same source, the same local headers it includes
(recursively), the same Makefile, ``CC``, ``CFLAGS`` and compiler version; the Makefile builds
with ``-Werror``, so a stored object was compiled warning-free from exactly that text, and the
build that reuses it is the one a fresh compile would give (as ccache gives it).
"""

import hashlib
import os
import re
import shutil
import subprocess
from pathlib import Path

from tiltrotor.native.export import run_check

_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.MULTILINE)


def _headers(out: Path, name: str, seen: set) -> list[str]:
    """The local headers ``name`` includes, recursively (each once, sorted)."""
    for inc in _INCLUDE.findall((out / name).read_text()):
        if (out / inc).is_file() and inc not in seen:
            seen.add(inc)
            _headers(out, inc, seen)
    return sorted(seen)


def _toolchain() -> bytes:
    cc = os.environ.get("CC", "cc")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    return "\0".join([cc, os.environ.get("CFLAGS", ""), version]).encode()


def _object_key(out: Path, source: str, toolchain: bytes) -> str:
    digest = hashlib.sha256(toolchain + b"\0" + (out / "Makefile").read_bytes())
    for name in [source, *_headers(out, source, set())]:
        digest.update(name.encode() + b"\0" + (out / name).read_bytes() + b"\0")
    return digest.hexdigest()[:20]


def run_check_reusing(out: Path, store: Path) -> tuple[dict, str]:
    """:func:`~tiltrotor.native.export.run_check` on the export in ``out``, with the library's
    object files taken from ``store`` where it holds them for the same text, and the ones
    compiled here added to it.

    Returns
    -------
    (dict, str)
        The check's JSON line and everything the build printed.
    """
    store.mkdir(parents=True, exist_ok=True)
    toolchain = _toolchain()
    sources = sorted(p.name for p in out.glob("*.c") if p.name != "harness.c")
    stored = {s: store / f"{s[:-2]}-{_object_key(out, s, toolchain)}.o" for s in sources}
    for source, obj in stored.items():
        if obj.is_file():  # copied now: newer than the sources and headers, make keeps it
            shutil.copyfile(obj, out / f"{source[:-2]}.o")
    report, log = run_check(out)
    for source, obj in stored.items():
        if not obj.is_file():
            tmp = obj.with_name(f"{obj.name}.{os.getpid()}.tmp")  # the xdist workers share it
            shutil.copyfile(out / f"{source[:-2]}.o", tmp)
            tmp.replace(obj)
    return report, log
