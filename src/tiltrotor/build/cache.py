"""The on-disk cache: compiled libraries, object files and designs, each verified before it is used.

Trust comes from two checks. The directory: the cache directory (and each of its
subdirectories) must be owned by this user and writable by nobody else, as ``ssh`` demands of
its keys, since whoever can write it could swap a library between its check and its loading. A
configured directory that cannot be created or written, or that fails this check, is replaced
for the process by a fresh temporary cache (mode 0700, removed at exit) with one
:class:`CacheWarning` naming ``TILTROTOR_CACHE`` and the reason: the run works, only slower.
The entry: every artifact ``F`` is written beside a record ``F.sha256`` (JSON: its size in bytes
and an HMAC-SHA256 of its name and bytes, keyed by the directory's secret ``.hmac-key``, 32
random bytes created with mode 0600). :func:`read_verified` refuses a file whose record is
missing, of another shape or does not match, or that is a symbolic link, owned by another user
or writable by others; so a truncated library, a tampered design, or a library planted with a
plain SHA-256 by someone who cannot read the key is rebuilt, with a one-line warning for every
such entry, instead of crashing the process or being trusted. Bytes are checked before anything
loads them. Writers use unique temporary names in the directory and an atomic rename, so
concurrent processes never see a partial file. The cache directory is ``$TILTROTOR_CACHE``, or
``~/.cache/tiltrotor`` when it is unset or empty.

:func:`source_hash` fingerprints the package's own source and data files: cache keys include it,
so editing the code (even in an editable install at the same version) never reuses stale results.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import hmac
import json
import os
import secrets
import shutil
import stat
import sys
import tempfile
import time
import warnings
from functools import cache
from pathlib import Path

__all__ = [
    "CacheError",
    "CacheWarning",
    "cache_dir",
    "read_verified",
    "write_verified",
    "verified_path",
    "discard",
    "temporary_directory",
    "source_hash",
]

#: Temporary directories older than this are left-overs of killed processes [s].
_STALE_SECONDS = 3600.0
_TMP_PREFIX = ".tmp-"
_RECORD_SUFFIX = ".sha256"
#: The directory's HMAC secret (never an entry: its name has no record).
_KEY_NAME = ".hmac-key"
_KEY_BYTES = 32
_ENV = "TILTROTOR_CACHE"
#: Where the package's own frames are (a warning names the first caller outside them).
_PACKAGE_DIRS = tuple(  # the package's root (this module lives in its build/ leaf)
    {
        str(Path(__file__).parent.parent) + os.sep,
        str(Path(__file__).resolve().parent.parent) + os.sep,
    }
)
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
#: Reading: never follow a link, never block on a FIFO planted as an entry.
_READ = os.O_RDONLY | _NOFOLLOW | getattr(os, "O_NONBLOCK", 0)
_EUID = os.geteuid() if hasattr(os, "geteuid") else None  # None: no owners (Windows)


class CacheWarning(UserWarning):
    """A cache entry was damaged, untrusted or unreadable and is being rebuilt, or the
    configured cache directory is unusable and a temporary one is used instead."""


class CacheError(OSError):
    """The cache cannot be used at all (the message names ``TILTROTOR_CACHE`` and why)."""


def _warn(message: str) -> None:
    """Emit a :class:`CacheWarning` every time, attributed to the first caller outside the
    package. ``warnings.warn`` shows a message only once per location and text under Python's
    default filter, which hid the second damaged entry of a process; ``warn_explicit`` without a
    registry keeps the user's filters (``-W error``, ``ignore``) and drops only that memory.
    No ``module_globals``: for a caller in ``python -c`` code its ``__loader__`` (the built-in
    importer) raises ImportError when asked for the source line."""
    frame = sys._getframe(1)
    while frame.f_back is not None and frame.f_code.co_filename.startswith(_PACKAGE_DIRS):
        frame = frame.f_back
    warnings.warn_explicit(
        message,
        CacheWarning,
        frame.f_code.co_filename,
        frame.f_lineno,
        module=frame.f_globals.get("__name__", "tiltrotor"),
        registry=None,
    )


def _configured() -> tuple[Path | None, str]:
    """The configured cache directory (absolute; ``None``: no home directory to put the default
    in) and how to name the setting in a message."""
    value = os.environ.get(_ENV, "")
    if value:  # an empty value is unset, as XDG treats XDG_CACHE_HOME
        # a relative path is taken from the working directory of its first use, once
        return _ABSOLUTE.setdefault(value, Path(value).absolute()), f"{_ENV}={value}"
    try:
        home = Path.home()
    except (KeyError, RuntimeError):  # no HOME and no password entry
        return None, f"the default cache ~/.cache/tiltrotor ({_ENV} unset)"
    root = home / ".cache" / "tiltrotor"
    return root, f"the default cache {root} ({_ENV} unset)"


#: TILTROTOR_CACHE values -> the absolute directory they named at their first use.
_ABSOLUTE: dict[str, Path] = {}
#: Configured setting -> the directory this process uses for it (itself or a fallback).
_ACTIVE: dict[str, Path] = {}


def cache_dir() -> Path:
    """Directory of compiled functions and cached designs (created on first use, mode 0700).

    When the configured directory cannot be created or written, or is not trusted (owned by
    another user, writable by its group or others, its key file unsafe), a per-process
    temporary directory is used instead, with one :class:`CacheWarning` naming
    ``TILTROTOR_CACHE`` and the reason.

    Raises
    ------
    CacheError
        If not even a temporary directory can be created.
    """
    root, setting = _configured()
    active = _ACTIVE.get(setting)
    if active is not None and _directory_problem(active) is None:
        return active
    if root is None:
        problem = "has no home directory to go in"
    else:
        why = _prepare(root)
        if why is None:
            _ACTIVE[setting] = root
            _remove_stale_temporaries(root)
            return root
        problem = f"{root} {why}"
    try:
        fallback = Path(tempfile.mkdtemp(prefix="tiltrotor-cache-"))  # mode 0700
        _key(fallback)
    except (OSError, _Untrusted) as exc:
        raise CacheError(
            f"{setting}: {problem}, and no temporary cache can be created "
            f"({getattr(exc, 'strerror', None) or exc}); set {_ENV} to a directory of yours"
        ) from None
    atexit.register(shutil.rmtree, fallback, ignore_errors=True)
    _ACTIVE[setting] = fallback
    _warn(
        f"{setting}: {problem}; using the temporary cache {fallback} for this process "
        f"(everything is rebuilt; set {_ENV} to a directory of yours)"
    )
    return fallback


def _prepare(root: Path) -> str | None:
    """Create ``root`` if needed; what makes it unusable as the cache, or ``None``."""
    try:
        if root.exists() and not root.is_dir():
            return "is a file, not a directory"
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        blocking = next((p for p in root.parents if p.exists() and not p.is_dir()), None)
        why = f"{blocking} is a file" if blocking is not None else exc.strerror or str(exc)
        return f"cannot be created ({why})"
    problem = _directory_problem(root)
    if problem is not None:
        return problem
    try:
        with os.scandir(root) as it:
            subdirs = [Path(e.path) for e in it if e.is_dir() and not e.name.startswith(".")]
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    for sub in subdirs:
        problem = _directory_problem(sub)
        if problem is not None:
            return f"holds {sub.name}/ which {problem}"
    try:  # a real write: root passes every permission check (os.access) yet not a read-only mount
        fd, probe = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=root)
        os.close(fd)
        os.unlink(probe)
        _key(root)
    except OSError as exc:
        return f"cannot be written ({exc.strerror or exc})"
    except _Untrusted as exc:
        return str(exc)
    return None


class _Untrusted(Exception):
    """A file or directory that someone else could have written."""


def _ownership_problem(st: os.stat_result) -> str | None:
    if _EUID is not None and st.st_uid != _EUID:
        return f"is owned by uid {st.st_uid}, not by this user (uid {_EUID})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is writable by other users (mode {stat.S_IMODE(st.st_mode):04o}; chmod go-w)"
    return None


def _directory_problem(path: Path) -> str | None:
    """Why ``path`` (followed if a link) is not a trusted directory, or ``None``."""
    try:
        st = path.stat()
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    return _ownership_problem(st)


def _open_trusted(path: Path) -> int:
    """A read descriptor of ``path``: a regular file (not a link) of this user, writable by no one
    else. Raises :class:`_Untrusted` (or ``OSError``, ``FileNotFoundError`` when absent)."""
    try:
        fd = os.open(path, _READ)
    except OSError as exc:
        if path.is_symlink():
            raise _Untrusted("is a symbolic link") from None
        raise exc
    st = os.fstat(fd)
    problem = "is not a regular file" if not stat.S_ISREG(st.st_mode) else _ownership_problem(st)
    if problem is not None:
        os.close(fd)
        raise _Untrusted(problem)
    return fd


def _read_fd(fd: int) -> bytes:
    with os.fdopen(fd, "rb") as fh:
        return fh.read()


def _key(directory: Path) -> bytes:
    """The directory's HMAC secret, created (mode 0600, atomically) on first use."""
    path = directory / _KEY_NAME
    if not os.path.lexists(path):
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=directory)  # mode 0600
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(secrets.token_bytes(_KEY_BYTES))
            try:
                os.link(tmp, path)  # never replaces: every process uses the first key
            except FileExistsError:
                pass  # another process created it first
            except OSError:  # a file system without hard links: exclusive creation instead
                with contextlib.suppress(FileExistsError):
                    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o600)
                    with os.fdopen(fd, "wb") as fh:
                        fh.write(Path(tmp).read_bytes())
        finally:
            os.unlink(tmp)
    try:
        fd = _open_trusted(path)
    except _Untrusted as exc:
        raise _Untrusted(f"has a key file {path} that {exc}") from None
    if stat.S_IMODE(os.fstat(fd).st_mode) & 0o077:
        os.close(fd)
        raise _Untrusted(f"has a key file {path} readable by other users (chmod 600)")
    key = _read_fd(fd)
    if len(key) != _KEY_BYTES:
        raise _Untrusted(f"has a key file {path} that is not {_KEY_BYTES} bytes (remove it)")
    return key


@cache
def _remove_stale_temporaries(path: Path) -> None:
    """Once per process and directory: delete what killed processes left behind."""
    now = time.time()
    for entry in path.rglob(_TMP_PREFIX + "*"):
        try:
            if now - entry.lstat().st_mtime > _STALE_SECONDS:
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink(missing_ok=True)
        except OSError:
            pass  # another process removed it first


def _cache_error(exc: OSError, doing: str, path: Path | None = None) -> CacheError:
    """``exc`` as a one-line error naming the setting (unless ``path`` lies outside the cache:
    a directory the caller chose, e.g. ``get_design(directory=...)``)."""
    root, setting = _configured()
    where = _ACTIVE.get(setting, root)
    if path is not None and where is not None and where not in path.parents:
        return CacheError(f"{doing}: {exc.strerror or exc}")
    used = "" if where == root else f" (using {where})"
    return CacheError(f"{setting}{used}: {doing}: {exc.strerror or exc}")


def temporary_directory() -> tempfile.TemporaryDirectory:
    """A uniquely named scratch directory inside the cache (same file system: atomic renames)."""
    try:
        return tempfile.TemporaryDirectory(prefix=f"{_TMP_PREFIX}{os.getpid()}-", dir=cache_dir())
    except OSError as exc:
        raise _cache_error(exc, "cannot create a scratch directory") from None


@contextlib.contextmanager
def exclusive(path: Path):
    """Hold an exclusive lock on ``path`` (a ``.lock`` file beside it) across processes: a
    design or a library that several processes need at once (test workers, a campaign's local
    workers) is built by one while the others wait, then read. Where the platform has no
    ``fcntl`` the block runs unlocked (built twice at worst, written atomically either way)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on Linux or macOS
        yield
        return
    lock = path.with_name(path.name + ".lock")
    try:
        lock.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o600)
    except OSError as exc:
        raise _cache_error(exc, f"cannot create the lock {lock}", lock) from None
    with os.fdopen(fd, "r+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _record_path(path: Path) -> Path:
    return path.with_name(path.name + _RECORD_SUFFIX)


def _record(path: Path, data: bytes, key: bytes) -> dict:
    """Size and HMAC-SHA256 of the entry's name and bytes (the name: no entry passes as another)."""
    mac = hmac.new(key, path.name.encode() + b"\0" + data, hashlib.sha256)
    return {"size": len(data), "hmac_sha256": mac.hexdigest()}


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f"{_TMP_PREFIX}{os.getpid()}-", dir=path.parent)  # 0600
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)  # replaces a link itself, never its target
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_verified(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` and its size/HMAC record, both atomically (mode 0600).

    Raises
    ------
    CacheError
        If the directory cannot be written, or is not trusted (another owner, writable by
        others): nothing stored there could be believed later.
    """
    path = Path(path)
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        problem = _directory_problem(path.parent)
        if problem is not None:
            raise CacheError(f"cache directory {path.parent} {problem}: {path.name} not stored")
        record = _record(path, data, _key(path.parent))
        _atomic_write(path, data)
        _atomic_write(_record_path(path), json.dumps(record).encode())
    except _Untrusted as exc:
        raise CacheError(f"cache directory {path.parent}: {exc}: {path.name} not stored") from None
    except CacheError:
        raise
    except OSError as exc:
        raise _cache_error(exc, f"cannot write {path}", path) from None
    return path


def _check(path: Path) -> tuple[bytes | None, str | None]:
    """(the verified bytes, None), (None, None) when absent, or (None, why it is refused)."""
    if not os.path.lexists(path):
        return None, None
    problem = _directory_problem(path.parent)
    if problem is not None:
        return None, f"its directory {path.parent} {problem}"
    try:
        data = _read_fd(_open_trusted(path))
    except FileNotFoundError:
        return None, None
    except _Untrusted as exc:
        return None, str(exc)
    except OSError as exc:
        return None, f"unreadable: {exc.strerror or exc}"
    try:
        record = json.loads(_read_fd(_open_trusted(_record_path(path))))
    except FileNotFoundError:
        return None, "no record"
    except _Untrusted as exc:
        return None, f"its record {exc}"
    except (OSError, ValueError) as exc:
        return None, f"unreadable record: {exc}"
    if not isinstance(record, dict) or set(record) != {"size", "hmac_sha256"}:
        return None, "record of an old or foreign format"
    try:
        expected = _record(path, data, _key(path.parent))
    except (OSError, _Untrusted) as exc:
        return None, f"no key to check it: its directory {exc}"
    if record["size"] != expected["size"] or not hmac.compare_digest(
        str(record["hmac_sha256"]).encode(), expected["hmac_sha256"].encode()
    ):
        return None, "size or HMAC does not match its record"
    return data, None


def read_verified(path: Path, what: str) -> bytes | None:
    """The bytes of ``path`` if it exists, is trusted and matches its record; ``None`` otherwise.

    A file that exists but fails the check (no record, a record of another shape, wrong size
    or HMAC, a symbolic link, another owner, writable by others, unreadable) gives a
    :class:`CacheWarning` naming it and ``what`` it is, every time; the caller then rebuilds it.
    """
    path = Path(path)
    data, problem = _check(path)
    if problem is not None:
        _warn(f"damaged cache entry {path} ({what}: {problem}): rebuilding it")
    return data


def verified_path(path: Path, what: str) -> Path | None:
    """``path`` if it passes :func:`read_verified` (for files opened by name, e.g. libraries)."""
    return Path(path) if read_verified(path, what) is not None else None


def discard(path: Path, why: str) -> None:
    """Warn that the verified entry ``path`` is not what it should be (``why``: what is wrong)
    and delete it and its record, so that it is rebuilt."""
    path = Path(path)
    _warn(f"damaged cache entry {path} ({why}): rebuilding it")
    for p in (path, _record_path(path)):
        p.unlink(missing_ok=True)


@cache
def source_hash() -> str:
    """SHA-256 (hex, 16 characters) of every ``.py`` and ``.toml`` file of the package."""
    root = Path(__file__).resolve().parent.parent  # the package, not just its build/ leaf
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.suffix in (".py", ".toml") and f.is_file():
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]
