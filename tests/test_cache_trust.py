"""A cache that trusts only what it should (issue 35): every damaged or untrusted entry is rebuilt
with its own warning, records are HMACs keyed by a per-directory secret (a planted library with a
plain SHA-256 is refused, never loaded), a directory owned by another user or writable by others
is not used, and an unusable TILTROTOR_CACHE falls back to a temporary cache with one warning that
names the setting.

Root ignores permission bits (the CI and the sandbox run as root), so "cannot write" is a path
below a regular file or below /proc, "writable by others" is chmod o+w and "owned by another user"
is os.chown to uid 65534 (skipped with a reason where this process cannot chown).
"""

import hashlib
import json
import os
import re
import stat
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from tiltrotor.build import cache as _cache
from tiltrotor.build.cache import CacheError, CacheWarning, cache_dir, read_verified, write_verified

NOBODY = 65534


def _can_chown(path: Path) -> bool:
    try:
        os.chown(path, NOBODY, -1)
    except (PermissionError, AttributeError):
        return False
    os.chown(path, os.geteuid(), -1)
    return True


def _plain_record(path: Path, data: bytes, field: str = "sha256") -> None:
    """What someone who can write the directory but not read its key can forge: a record with
    the size and the plain SHA-256 of the bytes (``field``: under which name)."""
    record = {"size": len(data), field: hashlib.sha256(data).hexdigest()}
    path.with_name(path.name + ".sha256").write_text(json.dumps(record))


def _replace(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a new inode (as a writer that was killed, or someone
    planting a file, would; this process may have the old one mapped)."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _cache_warnings(fn, *args):
    """(fn's result, the CacheWarning messages it emitted) under Python's default filter."""
    with warnings.catch_warnings(record=True) as log:
        warnings.resetwarnings()
        warnings.simplefilter("default")
        out = fn(*args)
    return out, [str(w.message) for w in log if issubclass(w.category, CacheWarning)]


# -- every rebuilt entry warns ------------------------------------------------------------------


def test_every_damaged_entry_warns_under_the_default_filter(tmp_path):
    """Python shows a warning once per location and text by default: on main the second and
    third damage of the same entry in one process were rebuilt silently."""
    f = tmp_path / "entry.bin"

    def damaged_read():
        write_verified(f, b"0123456789")
        f.write_bytes(b"01234")  # truncated
        return read_verified(f, "probe")

    with warnings.catch_warnings(record=True) as log:
        warnings.resetwarnings()
        warnings.simplefilter("default")
        for _ in range(3):  # one location, one text, no filter change in between
            assert damaged_read() is None
    messages = [str(w.message) for w in log if issubclass(w.category, CacheWarning)]
    assert len(messages) == 3, messages
    assert all(m.startswith(f"damaged cache entry {f} (probe: ") for m in messages)
    # the user's own filters still hold: -W error raises, ignore silences
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        with pytest.raises(CacheWarning, match="damaged cache entry"):
            damaged_read()
    with warnings.catch_warnings(record=True) as log:
        warnings.simplefilter("ignore", CacheWarning)
        assert damaged_read() is None
    assert not log


def test_a_warning_names_the_callers_line_not_the_package(tmp_path):
    f = write_verified(tmp_path / "e.bin", b"abc")
    f.write_bytes(b"abd")
    with pytest.warns(CacheWarning) as rec:
        read_verified(f, "probe")
    assert rec[0].filename == __file__


# -- records: HMAC keyed by the directory's secret -----------------------------------------------


def test_the_key_is_private_and_the_record_an_hmac_of_name_and_bytes(tmp_path):
    import hmac

    data = os.urandom(1000)
    f = write_verified(tmp_path / "entry.bin", data)
    key_file = tmp_path / ".hmac-key"
    st = key_file.stat()
    assert stat.S_IMODE(st.st_mode) == 0o600 and st.st_size == 32
    for p in (f, f.with_name("entry.bin.sha256")):
        assert stat.S_IMODE(p.stat().st_mode) & 0o077 == 0
    record = json.loads(f.with_name("entry.bin.sha256").read_text())
    expected = hmac.new(key_file.read_bytes(), b"entry.bin\0" + data, hashlib.sha256)
    assert record == {"size": 1000, "hmac_sha256": expected.hexdigest()}
    assert read_verified(f, "probe") == data
    # later writers in the same directory use the same key (never replaced)
    key = key_file.read_bytes()
    write_verified(tmp_path / "other.bin", b"x")
    assert key_file.read_bytes() == key and key_file.stat().st_ino == st.st_ino


@pytest.mark.parametrize(
    "record",
    [
        "plain sha256",  # the old format, or a planted entry: size and SHA-256 of the bytes
        "sha256 in the hmac field",  # the new shape, but no key to compute it with
        "another entry's record",  # a valid record of other bytes under another name
        "[1, 2]",  # valid JSON of the wrong shape
        '{"size": "7", "hmac_sha256": "\\u00e9"}',  # the right keys, wrong types, not ASCII
        '{"size": 7, "hmac_sha256": "00", "extra": 1}',
        "not json {",
        "",
    ],
)
def test_a_forged_or_malformed_record_is_refused_with_a_warning(tmp_path, record):
    data = b"payload"
    f = write_verified(tmp_path / "entry.bin", b"original")
    _replace(f, data)
    rec = f.with_name("entry.bin.sha256")
    if record == "plain sha256":
        _plain_record(f, data)
    elif record == "sha256 in the hmac field":
        _plain_record(f, data, "hmac_sha256")
    elif record == "another entry's record":
        other = write_verified(tmp_path / "other.bin", data)
        rec.write_bytes(other.with_name("other.bin.sha256").read_bytes())
    else:
        rec.write_text(record)
    with pytest.warns(CacheWarning, match=f"damaged cache entry {f} \\(probe: .+\\): rebuilding"):
        assert read_verified(f, "probe") is None
    write_verified(f, data)  # the rebuild is trusted again
    assert read_verified(f, "probe") == data


def test_an_entry_of_another_directory_key_is_refused(tmp_path):
    """Copied with its record from another cache (another secret): not trusted here."""
    a, b = tmp_path / "a", tmp_path / "b"
    f = write_verified(a / "entry.bin", b"bytes")
    b.mkdir(mode=0o700)
    write_verified(b / "unrelated", b"")  # b's own key
    for p in (f, f.with_name("entry.bin.sha256")):
        (b / p.name).write_bytes(p.read_bytes())
    with pytest.warns(CacheWarning, match="does not match"):
        assert read_verified(b / "entry.bin", "probe") is None


# -- entries and directories someone else could have written --------------------------------------


def test_a_symbolic_link_in_the_cache_is_not_followed(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    target = write_verified(outside / "entry.bin", b"elsewhere")
    cache = tmp_path / "cache"
    write_verified(cache / "unrelated", b"")
    link = cache / "entry.bin"
    link.symlink_to(target)
    (cache / "entry.bin.sha256").write_bytes((outside / "entry.bin.sha256").read_bytes())
    with pytest.warns(CacheWarning, match="symbolic link"):
        assert read_verified(link, "probe") is None
    write_verified(link, b"rebuilt")  # replaces the link, not what it points to
    assert not link.is_symlink() and target.read_bytes() == b"elsewhere"
    assert read_verified(link, "probe") == b"rebuilt"
    # a record that is a link is refused as well
    rec = cache / "entry.bin.sha256"
    (outside / "rec").write_bytes(rec.read_bytes())
    rec.unlink()
    rec.symlink_to(outside / "rec")
    with pytest.warns(CacheWarning, match="record is a symbolic link"):
        assert read_verified(link, "probe") is None


def test_a_fifo_or_a_directory_as_entry_is_refused_without_blocking(tmp_path):
    write_verified(tmp_path / "unrelated", b"")
    os.mkfifo(tmp_path / "fifo")  # opening it for reading would wait for a writer
    (tmp_path / "dir").mkdir()
    for name in ("fifo", "dir"):
        with pytest.warns(CacheWarning, match="is not a regular file"):
            assert read_verified(tmp_path / name, "probe") is None


def test_a_write_that_fails_names_the_setting(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("TILTROTOR_CACHE", str(root))
    (cache_dir() / "sub").write_text("a file where a directory should be")
    with pytest.raises(CacheError, match=f"TILTROTOR_CACHE={root}: cannot write {root}/sub/x"):
        write_verified(root / "sub" / "x", b"data")
    elsewhere = tmp_path / "a-file"
    elsewhere.write_text("")
    with pytest.raises(CacheError, match=f"^cannot write {elsewhere}/x"):  # not in the cache
        write_verified(elsewhere / "x", b"data")


@pytest.mark.parametrize("what", ["entry", "record"])
@pytest.mark.parametrize("how", ["writable by others", "owned by another user"])
def test_an_entry_someone_else_could_write_is_refused(tmp_path, what, how):
    f = write_verified(tmp_path / "entry.bin", b"data")
    p = f if what == "entry" else f.with_name("entry.bin.sha256")
    if how == "writable by others":
        p.chmod(0o602)
        needle = "writable by other users"
    else:
        if not _can_chown(p):
            pytest.skip("not root: this process cannot give a file to another user")
        os.chown(p, NOBODY, -1)
        needle = f"owned by uid {NOBODY}"
    with pytest.warns(CacheWarning, match=needle):
        assert read_verified(f, "probe") is None
    write_verified(f, b"data")  # rebuilt by this user: a new file, mode 0600
    assert read_verified(f, "probe") == b"data"


def test_an_untrusted_directory_is_neither_read_nor_written(tmp_path):
    d = tmp_path / "designs"
    f = write_verified(d / "entry.bin", b"data")
    d.chmod(0o757)
    with pytest.warns(CacheWarning, match="its directory .* is writable by other users"):
        assert read_verified(f, "probe") is None
    with pytest.raises(CacheError, match=f"{d} is writable by other users"):
        write_verified(f, b"data")
    assert read_verified(tmp_path / "designs" / "absent", "probe") is None  # absent: silent


# -- the cache directory: fall back to a private temporary one, with one warning --------------------


def _configure(monkeypatch, tmp_path, case: str) -> tuple[str, str]:
    """Set TILTROTOR_CACHE for ``case``; returns (its value, what the warning must say)."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    if case == "below a regular file":
        value, reason = blocker / "cache", re.escape(f"({blocker} is a file)")
    elif case == "a regular file":
        value, reason = blocker, "is a file, not a directory"
    elif case == "below /proc":
        if not Path("/proc/self").exists():
            pytest.skip("no /proc here")
        value, reason = "/proc/tiltrotor-cache", "cannot be created"
    else:
        value = tmp_path / "cache"
        for f in (value / "entry.bin", value / "designs" / "entry.bin"):  # a working cache first
            write_verified(f, b"data")
        if case == "writable by others":
            value.chmod(0o703)
            reason = "is writable by other users"
        elif case == "a subdirectory writable by others":
            (value / "designs").chmod(0o777)
            reason = "holds designs/ which is writable by other users"
        elif case == "a key of the wrong size":
            (value / ".hmac-key").write_bytes(b"short")
            reason = "has a key file .*/.hmac-key that is not 32 bytes"
        elif case == "a key that is a symbolic link":
            (value / ".hmac-key").unlink()
            (value / ".hmac-key").symlink_to(value / "entry.bin")
            reason = "has a key file .*/.hmac-key that is a symbolic link"
        elif case == "a key readable by others":
            (value / ".hmac-key").chmod(0o644)
            reason = "has a key file .*/.hmac-key readable by other users"
        else:  # owned by another user
            if not _can_chown(value):
                pytest.skip("not root: this process cannot give a directory to another user")
            os.chown(value, NOBODY, -1)
            reason = f"is owned by uid {NOBODY}"
    monkeypatch.setenv("TILTROTOR_CACHE", str(value))
    return str(value), reason


@pytest.mark.parametrize(
    "case",
    [
        "below a regular file",
        "a regular file",
        "below /proc",
        "writable by others",
        "a subdirectory writable by others",
        "a key readable by others",
        "a key of the wrong size",
        "a key that is a symbolic link",
        "owned by another user",
    ],
)
def test_an_unusable_cache_falls_back_to_a_private_temporary_one(tmp_path, monkeypatch, case):
    value, reason = _configure(monkeypatch, tmp_path, case)
    used, messages = _cache_warnings(cache_dir)
    assert len(messages) == 1, messages
    assert messages[0].startswith(f"TILTROTOR_CACHE={value}: ")
    assert re.search(reason, messages[0]), messages[0]
    assert f"using the temporary cache {used}" in messages[0]
    assert used != Path(value) and Path(value) not in used.parents
    st = used.stat()
    assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.geteuid()
    # one warning per process: the next calls use the same directory silently
    again, messages = _cache_warnings(cache_dir)
    assert again == used and messages == []
    # and everything works there
    f = write_verified(used / "designs" / "entry.bin", b"data")
    assert read_verified(f, "probe") == b"data"


def test_a_usable_cache_is_created_private_and_used_silently(tmp_path, monkeypatch):
    root = tmp_path / "new" / "cache"
    monkeypatch.setenv("TILTROTOR_CACHE", str(root))
    used, messages = _cache_warnings(cache_dir)
    assert used == root and messages == []
    assert stat.S_IMODE(root.stat().st_mode) == 0o700


def test_an_empty_or_relative_setting(tmp_path, monkeypatch):
    """Empty is unset (as XDG treats XDG_CACHE_HOME): the default under HOME. A relative path
    is taken from the working directory at first use, and stays there after a chdir."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("TILTROTOR_CACHE", "")
    used, messages = _cache_warnings(cache_dir)
    assert used == tmp_path / "home" / ".cache" / "tiltrotor" and messages == []
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TILTROTOR_CACHE", "rel-cache-probe")
    monkeypatch.setattr(_cache, "_ABSOLUTE", {})
    assert cache_dir() == tmp_path / "rel-cache-probe"
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert cache_dir() == tmp_path / "rel-cache-probe"
    monkeypatch.delenv("TILTROTOR_CACHE")
    assert cache_dir() == tmp_path / "home" / ".cache" / "tiltrotor"


def test_a_directory_that_becomes_untrusted_during_the_run_is_left(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("TILTROTOR_CACHE", str(root))
    assert cache_dir() == root
    root.chmod(0o707)
    used, messages = _cache_warnings(cache_dir)
    assert used != root and len(messages) == 1 and "writable by other users" in messages[0]


def test_no_home_directory_falls_back(monkeypatch):
    monkeypatch.delenv("TILTROTOR_CACHE", raising=False)

    def no_home():
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(_cache.Path, "home", staticmethod(no_home))
    used, messages = _cache_warnings(cache_dir)
    assert len(messages) == 1 and "TILTROTOR_CACHE unset" in messages[0]
    assert "no home directory" in messages[0] and stat.S_IMODE(used.stat().st_mode) == 0o700


def test_no_usable_directory_at_all_is_one_error_naming_the_setting(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("TILTROTOR_CACHE", str(blocker / "cache"))
    monkeypatch.setattr(_cache.tempfile, "tempdir", str(blocker / "tmp"))  # no TMPDIR either
    with pytest.raises(CacheError, match=re.escape(f"TILTROTOR_CACHE={blocker}/cache: ")) as err:
        cache_dir()
    assert f"({blocker} is a file)" in str(err.value) and "no temporary cache" in str(err.value)
    with pytest.raises(OSError):  # what the command line reports as bad input (exit 2)
        cache_dir()


# -- libraries and designs ------------------------------------------------------------------------


def _constructor_library(tmp_path: Path, marker: Path) -> bytes:
    """A shared library that writes ``marker`` the moment it is loaded (its constructor) and
    exports what the real one does: if it were ever loaded, the marker would say so."""
    src = tmp_path / "planted.c"
    src.write_text(
        "#include <stdio.h>\n"
        "__attribute__((constructor)) static void run(void) {\n"
        f'  FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}\n'
        "}\n"
        "int tiltrotor_init(int x) { return -x; }\n"
    )
    out = tmp_path / "planted.so"
    subprocess.run(["cc", "-shared", "-fPIC", str(src), "-o", str(out)], check=True)
    return out.read_bytes()


def test_a_planted_library_with_a_plain_sha256_is_never_loaded(tmp_path, monkeypatch):
    from tiltrotor.build.compiler import compile_sources, compiler_available, load_library

    if not compiler_available():
        pytest.skip("no C compiler")
    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path / "cache"))
    name = "planted_probe"
    files = {f"{name}.c": "int tiltrotor_init(int x) { return 2 * x; }\n"}
    path = compile_sources(name, files)  # the exact name the build uses (compiled, not loaded)
    marker = tmp_path / "constructor-ran"
    evil = _constructor_library(tmp_path, marker)
    _replace(path, evil)
    _plain_record(path, evil)
    with pytest.warns(CacheWarning, match=f"damaged cache entry {path} \\(compiled {name}: "):
        lib = load_library(name, files, symbols=("tiltrotor_init",))
    assert not marker.exists()  # nothing of the planted file ever ran
    assert lib.tiltrotor_init(21) == 42  # the rebuilt library, not the planted one (-21)
    assert path.read_bytes() != evil and read_verified(path, "lib") is not None


def test_damaged_objects_and_libraries_each_warn(tmp_path, monkeypatch):
    from tiltrotor.build.compiler import compile_sources, compiler_available

    if not compiler_available():
        pytest.skip("no C compiler")
    root = tmp_path / "cache"
    monkeypatch.setenv("TILTROTOR_CACHE", str(root))
    files = {"a.c": "int a(void) { return 1; }\n", "b.c": "int b(void) { return 2; }\n"}
    lib = compile_sources("twoobj", files)
    objects = sorted(root.glob("*.o"))
    assert len(objects) == 2

    def damage_and_build():  # twice under one filter state: the second round must warn too
        for _ in range(2):
            for p in [lib, *objects]:
                p.write_bytes(p.read_bytes()[:100])
            assert compile_sources("twoobj", files) == lib

    _, messages = _cache_warnings(damage_and_build)
    assert len(messages) == 6, messages
    assert sorted(m.split()[3] for m in messages) == sorted(2 * [str(p) for p in [lib, *objects]])
    assert all(read_verified(p, "x") is not None for p in [lib, *objects])


@pytest.fixture
def computations(monkeypatch, design):
    """Count design computations; each returns the session's design (the cache logic is what
    is tested here)."""
    from tiltrotor.control import design as design_mod

    calls = []
    monkeypatch.setattr(design_mod, "_compute_design", lambda p, c, k: calls.append(k) or design)
    return calls


def test_a_design_that_does_not_decode_is_rebuilt_with_the_damaged_warning(tmp_path, computations):
    """Verified bytes that are no stored design (truncated before they were recorded): numpy
    raises BadZipFile/EOFError, which are no ValueError; rebuilt with the same warning."""
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.design import get_design
    from tiltrotor.model import load_parameters

    p, c = load_parameters(), load_controller_config()
    get_design(p, c, directory=tmp_path)
    (stored,) = tmp_path.glob("*.npz")
    good = stored.read_bytes()
    for cut in (1000, len(good) - 1, 0):
        write_verified(stored, good[:cut])
        (d, cached), messages = _cache_warnings(lambda: get_design(p, c, directory=tmp_path))
        assert not cached and len(messages) == 1, messages
        assert messages[0].startswith(f"damaged cache entry {stored} (unusable cached design: ")
    stored.write_bytes(good[:1000])  # truncated after it was recorded: the record check
    (d, cached), messages = _cache_warnings(lambda: get_design(p, c, directory=tmp_path))
    assert not cached and messages[0].startswith(f"damaged cache entry {stored} (design: ")
    assert get_design(p, c, directory=tmp_path)[1]
    assert len(computations) == 5


# -- through the command line ------------------------------------------------------------------


def _cli(*args, env: dict, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **env},
    )


def _openloop(tmp_path, env):
    """``tiltrotor openloop`` for 0.05 s: the cheapest command that builds through the cache
    (the plant's compiled step)."""
    return _cli("openloop", "--duration", "0.05", "--out", tmp_path / "out", env=env)


def test_cli_warns_for_every_rebuilt_entry(tmp_path):
    cache = tmp_path / "cache"
    env = {"TILTROTOR_CACHE": str(cache)}
    first = _openloop(tmp_path, env)
    assert first.returncode == 0 and "warning" not in first.stderr, first.stderr
    (lib,) = cache.glob("plant_*.so")
    # truncated, then planted with a plain SHA-256 (a record without the key, or the old
    # format): each run rebuilds the library (a link: its object is intact) with its own line
    for damage, why in (("truncated", "does not match"), ("planted", "old or foreign format")):
        if damage == "truncated":
            lib.write_bytes(lib.read_bytes()[:200])
        else:
            _replace(lib, b"\x7fELF" + os.urandom(4000))
            _plain_record(lib, lib.read_bytes())
        proc = _openloop(tmp_path, env)
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("tiltrotor: warning:")]
        assert len(lines) == 1, proc.stderr
        assert lines[0].startswith(f"tiltrotor: warning: damaged cache entry {lib} ("), lines
        assert why in lines[0] and lines[0].endswith("rebuilding it")
        assert read_verified(lib, "x") is not None


def test_cli_falls_back_to_a_temporary_cache_with_one_warning(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = _openloop(tmp_path, {"TILTROTOR_CACHE": str(blocker / "cache"), "TMPDIR": str(tmp)})
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "warning" in ln]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"tiltrotor: warning: TILTROTOR_CACHE={blocker}/cache: ")
    assert f"({blocker} is a file)" in lines[0] and f"temporary cache {tmp}" in lines[0]
    assert (tmp_path / "out" / "openloop.nc").exists()
    assert list(tmp.iterdir()) == []  # the temporary cache is removed at exit


def test_a_damaged_entry_warns_from_python_c_code(tmp_path, monkeypatch):
    """A damaged entry read by code run as ``python -c`` (whose ``__main__`` is loaded by the
    built-in importer, which has no source to show) warns like any other caller: the warning
    once asked that loader for its source line and raised ImportError instead."""
    import importlib.machinery

    monkeypatch.setenv("TILTROTOR_CACHE", str(tmp_path / "c"))
    entry = cache_dir() / "entry.bin"
    write_verified(entry, b"payload")
    entry.write_bytes(b"damaged")
    code = compile("read_verified(entry, 'an entry')", "<string>", "exec")
    main = {  # the globals `python -c` runs its code in
        "__name__": "__main__",
        "__loader__": importlib.machinery.BuiltinImporter,
        "read_verified": read_verified,
        "entry": entry,
    }
    with pytest.warns(CacheWarning, match="damaged cache entry"):
        exec(code, main)
