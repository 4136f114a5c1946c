"""The on-disk cache: compiled libraries and designs, each verified before it is used.

Every artifact ``F`` is written beside a record ``F.sha256`` (JSON: its size in bytes and its
SHA-256). :func:`read_verified` refuses a file whose record is missing or does not match, so a
truncated library or a tampered design is rebuilt (with a one-line warning) instead of crashing
the process or being trusted. Writers use unique temporary names in the cache directory and an
atomic rename, so concurrent processes never see a partial file. The cache directory is
``$TILTROTOR_CACHE`` or ``~/.cache/tiltrotor``.

:func:`source_hash` fingerprints the package's own source and data files: cache keys include it,
so editing the code (even in an editable install at the same version) never reuses stale results.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import time
import warnings
from functools import cache
from pathlib import Path

__all__ = [
    "CacheWarning",
    "cache_dir",
    "read_verified",
    "write_verified",
    "verified_path",
    "temporary_directory",
    "source_hash",
]

#: Temporary directories older than this are left-overs of killed processes [s].
_STALE_SECONDS = 3600.0
_TMP_PREFIX = ".tmp-"


class CacheWarning(UserWarning):
    """A cache entry was damaged or unreadable and is being rebuilt."""


def cache_dir() -> Path:
    """Directory of compiled functions and cached designs (created on first use)."""
    root = os.environ.get("TILTROTOR_CACHE") or str(Path.home() / ".cache" / "tiltrotor")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    return path


@cache
def _remove_stale_temporaries(path: Path) -> None:
    """Once per process and directory: delete what killed processes left behind."""
    now = time.time()
    for entry in path.rglob(_TMP_PREFIX + "*"):
        try:
            if now - entry.stat().st_mtime > _STALE_SECONDS:
                if entry.is_dir():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink(missing_ok=True)
        except OSError:
            pass  # another process removed it first


def temporary_directory() -> tempfile.TemporaryDirectory:
    """A uniquely named scratch directory inside the cache (same file system: atomic renames)."""
    return tempfile.TemporaryDirectory(prefix=f"{_TMP_PREFIX}{os.getpid()}-", dir=cache_dir())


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
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _record_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _digest(data: bytes) -> dict:
    return {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f"{_TMP_PREFIX}{os.getpid()}-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_verified(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` and its size/hash record, both atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, data)
    _atomic_write(_record_path(path), json.dumps(_digest(data)).encode())
    return path


def read_verified(path: Path, what: str) -> bytes | None:
    """The bytes of ``path`` if it exists and matches its record; ``None`` otherwise.

    A file that exists but fails the check (no record, wrong size or hash, unreadable) gives one
    :class:`CacheWarning` naming it and ``what`` it is; the caller then rebuilds it.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        data = path.read_bytes()
        record = json.loads(_record_path(path).read_text())
        ok = record == _digest(data)
    except (OSError, ValueError):
        ok = False
    if not ok:
        warnings.warn(
            f"damaged cache entry {path} ({what}): rebuilding it", CacheWarning, stacklevel=3
        )
        return None
    return data


def verified_path(path: Path, what: str) -> Path | None:
    """``path`` if it passes :func:`read_verified` (for files opened by name, e.g. libraries)."""
    return Path(path) if read_verified(path, what) is not None else None


@cache
def source_hash() -> str:
    """SHA-256 (hex, 16 characters) of every ``.py`` and ``.toml`` file of the package."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.suffix in (".py", ".toml") and f.is_file():
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]
