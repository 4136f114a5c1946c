"""What a command may write: never one of its inputs, never one output over another.

Every command of the CLI lists the files it reads (by the argument that names them) and the files
it will write (by the argument that decides them) and calls :func:`refuse_overwrite` before it
writes anything. Two paths are the same file when they resolve to the same path (``./x/../R.nc``,
symbolic links) or are the same file on disk (hard links). The error is one line naming both
arguments and the path.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

__all__ = [
    "PathError",
    "refuse_overwrite",
    "check_writable_dir",
    "check_writable_file",
    "check_export_dir",
    "EXPORT_MARKER",
]

#: The file an export of ``tiltrotor export-c`` leaves in its directory (what marks it as one).
EXPORT_MARKER = Path("check") / "export.json"


class PathError(ValueError):
    """An output path that is an input, another output, or not writable (exit code 2)."""


def _key(path: Path) -> str:
    return os.path.normcase(str(Path(path).expanduser().resolve()))


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file (by any spelling, symlink or hard link)."""
    a, b = Path(a), Path(b)
    if _key(a) == _key(b):
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _entries(paths: Mapping[str, str | Path | Iterable | None]) -> list[tuple[str, Path]]:
    out = []
    for label, value in paths.items():
        if value is None or value == "":
            continue
        values = [value] if isinstance(value, str | os.PathLike) else list(value)
        out += [(label, Path(v)) for v in values if v is not None and v != ""]
    return out


def refuse_overwrite(
    inputs: Mapping[str, str | Path | Iterable | None],
    outputs: Mapping[str, str | Path | Iterable | None],
) -> None:
    """Raise :class:`PathError` if an output is an input or two outputs are one file.

    Parameters
    ----------
    inputs, outputs : mapping of argument -> path (or several paths, or None)
        The files the command reads and the files it writes, keyed by the argument that names
        them (``"SCENARIO"``, ``"--metrics-json"``, ``"--out (results.nc)"``).
    """
    ins, outs = _entries(inputs), _entries(outputs)
    for olabel, opath in outs:
        for ilabel, ipath in ins:
            if same_file(opath, ipath):
                raise PathError(
                    f"{olabel}: {opath} is the input {ilabel} ({ipath}); refusing to overwrite "
                    "it (choose another output path)"
                )
    for j, (alabel, apath) in enumerate(outs):
        for blabel, bpath in outs[j + 1 :]:
            if same_file(apath, bpath):
                raise PathError(
                    f"{blabel}: {bpath} is also written as {alabel}; choose another path"
                )


def check_writable_dir(path: Path, option: str) -> None:
    """Create ``path`` (a directory) if needed and check that a file can be written in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PathError(f"{option}: {path} is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise PathError(f"{option}: cannot write to {path} ({exc.strerror or exc})") from None


def check_writable_file(path: Path, option: str) -> None:
    """``path`` is to be written as a file: not a directory, in a writable directory."""
    path = Path(path)
    if path.is_dir():
        raise PathError(f"{option}: {path} is a directory, not a file")
    check_writable_dir(path.parent, option)


def check_export_dir(path: Path, option: str, force: bool) -> None:
    """An export goes into a new or empty directory, or into an earlier export (recognised by
    its ``check/export.json``); any other non-empty directory only with ``force``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PathError(f"{option}: {path} is a file, not a directory")
    if force or not path.is_dir() or (path / EXPORT_MARKER).is_file():
        return
    try:
        entries = sorted(p.name for p in path.iterdir())
    except OSError as exc:
        raise PathError(f"{option}: cannot read {path} ({exc.strerror or exc})") from None
    if entries:
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise PathError(
            f"{option}: {path} is not empty ({shown}) and not an earlier export (no "
            f"{EXPORT_MARKER}); use a new or empty directory, or --force to write into it"
        )
