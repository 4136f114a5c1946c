"""Validation of TOML tables into frozen dataclasses (shared by controller and scenario configs).

A field's constraints live in its ``metadata``: ``gt``/``ge``/``lt``/``le`` bounds (for numbers and
every entry of a sequence), ``int_range = (low, high, text)`` for integers in [low, high) compared exactly,
``len`` or ``min_len`` for sequences (``item_len`` for the entries of a
list of lists), ``choices`` for strings, ``doc`` with the unit.
A table that can take several forms (e.g. ``[trajectory] type = "hover"``) is a field with
``variants`` (tag -> dataclass) and ``default_variant`` (the form of a table without ``type``);
each variant has a ``type`` field of its own tag. Errors are :class:`ConfigError` naming the
field as ``section.key``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import typing
from pathlib import Path
from typing import Any

__all__ = [
    "ConfigError",
    "spec",
    "from_table",
    "read_toml",
    "to_table",
    "set_path",
    "get_path",
    "merged_over",
    "defaults_in_code",
]


class ConfigError(ValueError):
    """A configuration file is malformed; the message names the field."""


def spec(default: Any = dataclasses.MISSING, **meta: Any) -> Any:
    """A dataclass field with validation metadata (see module docstring)."""
    if isinstance(default, list):
        default = tuple(default)
    return dataclasses.field(default=default, metadata=meta)


def read_toml(path: str | Path) -> dict:
    """Read a TOML file, turning parse errors into :class:`ConfigError`."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{p}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
            "save it as UTF-8"
        ) from None
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a TOML file") from None


def _number(name: str, v: Any, meta: dict, integer: bool = False) -> float | int:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{name}: expected a number, got {type(v).__name__} ({v!r})")
    if integer and not (isinstance(v, int) or float(v).is_integer()):
        raise ConfigError(f"{name}: expected an integer, got {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"{name}: must be finite, got {v}")
    if integer and "int_range" in meta:  # exact integer bounds (no rounding through float)
        lo, hi, text = meta["int_range"]
        if not lo <= int(v) < hi:
            raise ConfigError(f"{name}: must be an integer in {text}, got {v}")
    for key, op, word in (
        ("gt", float.__gt__, ">"),
        ("ge", float.__ge__, ">="),
        ("lt", float.__lt__, "<"),
        ("le", float.__le__, "<="),
    ):
        if key in meta and not op(float(v), float(meta[key])):
            raise ConfigError(f"{name}: must be {word} {meta[key]}, got {v}")
    return int(v) if integer else float(v)


def _variant(name: str, v: Any, meta: dict) -> Any:
    if not isinstance(v, dict):
        raise ConfigError(f"{name}: expected a table")
    variants = meta["variants"]
    tag = v.get("type", meta.get("default_variant"))
    if tag not in variants:
        raise ConfigError(f"{name}.type: expected one of {sorted(variants)}, got {tag!r}")
    return from_table(variants[tag], {**v, "type": tag}, name)


def _table_value(name: str, tp: type, v: Any) -> Any:
    """A nested table validated into the dataclass ``tp``.

    Parameters
    ----------
    name : str
        The dotted field name, for messages.
    tp : type
        The dataclass of the sub-table.
    v : Any
        The TOML value (must be a table).
    """
    if not isinstance(v, dict):
        raise ConfigError(f"{name}: expected a table")
    return from_table(tp, v, name)


def _tuple_value(name: str, tp: Any, v: Any, meta: dict) -> tuple:
    """A list validated into a tuple: its length (``len``/``min_len``), then every entry.

    Parameters
    ----------
    name : str
        The dotted field name; entries are named ``name[i]``.
    tp : Any
        The annotation, ``tuple[T, ...]``.
    v : Any
        The TOML value (must be a list).
    meta : dict
        The field's metadata; ``item_len`` moves to the entries (a list of lists).
    """
    if not isinstance(v, list | tuple):
        raise ConfigError(f"{name}: expected a list, got {type(v).__name__}")
    if "len" in meta and len(v) != meta["len"]:
        raise ConfigError(f"{name}: expected {meta['len']} entries, got {len(v)}")
    if "min_len" in meta and len(v) < meta["min_len"]:
        raise ConfigError(f"{name}: expected at least {meta['min_len']} entries, got {len(v)}")
    inner = _args(tp)[0]
    if "item_len" in meta:  # a list of lists: the entries have a length of their own
        drop = ("len", "min_len", "item_len")
        meta = {k: x for k, x in meta.items() if k not in drop} | {"len": meta["item_len"]}
    if "variants" in meta:
        return tuple(_variant(f"{name}[{i}]", e, meta) for i, e in enumerate(v))
    if _kind(inner) == "table":
        return tuple(from_table(inner, e, f"{name}[{i}]") for i, e in enumerate(v))
    return tuple(_value(f"{name}[{i}]", inner, e, meta) for i, e in enumerate(v))


def _dict_value(name: str, tp: Any, v: Any, meta: dict) -> dict:
    """A table of free keys (``dict[str, T]``), every value validated as a ``T``.

    Parameters
    ----------
    name : str
        The dotted field name; values are named ``name.key``.
    tp : Any
        The annotation, ``dict[str, T]``.
    v : Any
        The TOML value (must be a table).
    meta : dict
        The field's metadata, applied to every value.
    """
    if not isinstance(v, dict):
        raise ConfigError(f"{name}: expected a table")
    value_type = _args(tp)[1]
    return {str(k): _value(f"{name}.{k}", value_type, x, meta) for k, x in v.items()}


def _scalar_value(name: str, tp: Any, v: Any, meta: dict) -> Any:
    """A single value: a number (with its bounds), a boolean, a string (with its ``choices``),
    or ``Any`` passed through.

    Raises
    ------
    TypeError
        If ``tp`` is none of these (a field type this module does not support).
    """
    if tp is Any:  # validated where it is applied (e.g. by set_path and from_table)
        return v
    if tp is float:
        return _number(name, v, meta)
    if tp is int:
        return _number(name, v, meta, integer=True)
    if tp is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{name}: expected true or false, got {v!r}")
        return v
    if tp is str:
        if not isinstance(v, str):
            raise ConfigError(f"{name}: expected a string, got {v!r}")
        if "choices" in meta and v not in meta["choices"]:
            raise ConfigError(f"{name}: expected one of {list(meta['choices'])}, got {v!r}")
        return v
    raise TypeError(f"{name}: unsupported field type {tp}")


def _value(name: str, tp: Any, v: Any, meta: dict) -> Any:
    """The TOML value ``v`` of the field ``name`` validated against its annotation ``tp``
    and its metadata ``meta``: dispatches on the kind of field."""
    kind = _kind(tp)
    if "variants" in meta and kind != "tuple":
        return _variant(name, v, meta)
    if kind == "table":
        return _table_value(name, tp, v)
    if kind == "tuple":
        return _tuple_value(name, tp, v, meta)
    if kind == "dict":
        return _dict_value(name, tp, v, meta)
    return _scalar_value(name, tp, v, meta)


@functools.cache
def _kind(tp: Any) -> str:
    """What kind of field the annotation ``tp`` is: ``"table"`` (a dataclass), ``"tuple"``,
    ``"dict"`` or ``"scalar"``, once per annotation (a campaign's worker reads two tables a
    flight, each hundreds of values)."""
    if dataclasses.is_dataclass(tp):
        return "table"
    origin = typing.get_origin(tp)
    return "tuple" if origin is tuple else "dict" if origin is dict else "scalar"


@functools.cache
def _args(tp: Any) -> tuple:
    """``typing.get_args(tp)``, once per annotation."""
    return typing.get_args(tp)


@functools.cache
def _fields(cls: type) -> tuple[dict, dict, dict]:
    """The resolved annotations, the init fields (by name) and their metadata (as dicts) of the
    dataclass ``cls``, once per class: ``typing.get_type_hints`` evaluates every annotation
    string on each call (most of the time of reading a table)."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    return typing.get_type_hints(cls), fields, {k: dict(f.metadata) for k, f in fields.items()}


def from_table(cls: type, table: dict, prefix: str = "") -> Any:
    """Validate ``table`` into the frozen dataclass ``cls``.

    Raises
    ------
    ConfigError
        On unknown or missing keys, wrong types, non-finite numbers or violated bounds.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix or '<root>'}: expected a table")
    hints, fields, metas = _fields(cls)
    for key in table:
        if key not in fields:
            raise ConfigError(f"{prefix + '.' if prefix else ''}{key}: unknown key")
    values = {}
    for fname, f in fields.items():
        name = f"{prefix}.{fname}" if prefix else fname
        if fname not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{name}: missing key")
            continue
        values[fname] = _value(name, hints[fname], table[fname], metas[fname])
    obj = cls(**values)
    check = getattr(obj, "validate", None)
    if check is not None:
        check(prefix)
    return obj


def merged_over(shipped: dict, user: dict, prefix: str = "") -> tuple[dict, list[str]]:
    """``user``'s keys over the ``shipped`` table (sub-tables merged key by key, any other value
    replaced whole): a user file that omits a key gets the shipped value, so the shipped TOML
    is the one source of defaults. Returns the merged table and the dotted keys the user set
    (for the ``--debug`` view of where each value came from). A user table where the shipped
    file has a value, or a value where it has a table, is a :class:`ConfigError`."""
    out = dict(shipped)
    mine: list[str] = []
    for key, value in user.items():
        name = f"{prefix}.{key}" if prefix else key
        base = shipped.get(key)
        if isinstance(base, dict) and isinstance(value, dict):
            out[key], sub = merged_over(base, value, name)
            mine += sub
        elif isinstance(base, dict) != isinstance(value, dict) and key in shipped:
            kind = "a table" if isinstance(base, dict) else "a value"
            raise ConfigError(f"{name}: expected {kind}, as in the shipped file")
        else:
            out[key] = value
            mine.append(name)
    return out, mine


def defaults_in_code(cls: type, prefix: str = "") -> list[str]:
    """The dotted fields of ``cls`` (and its nested dataclasses) that have a default in code:
    none may, where the shipped TOML is the one source of defaults (a test holds this)."""
    hints = typing.get_type_hints(cls)
    found = []
    for f in dataclasses.fields(cls):
        name = f"{prefix}.{f.name}" if prefix else f.name
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
            found.append(name)
        if dataclasses.is_dataclass(hints[f.name]):
            found += defaults_in_code(hints[f.name], name)
    return found


def to_table(obj: Any) -> Any:
    """Inverse of :func:`from_table`: plain dicts/lists for TOML or JSON."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_table(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, tuple | list):
        return [to_table(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_table(v) for k, v in obj.items()}
    return obj


def _locate(table: dict, path: str, prefix: str) -> tuple[Any, Any]:
    """The container and key of the existing entry at the dotted ``path`` (list entries by
    index); a ConfigError names the first step that does not exist."""
    keys = path.split(".")
    node: Any = table
    for depth, key in enumerate(keys):
        here = ".".join(keys[: depth + 1])
        if isinstance(node, dict):
            if key not in node:
                raise ConfigError(f"{prefix}{here}: no such entry")
            slot: Any = key
        elif isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                raise ConfigError(f"{prefix}{here}: no such entry (a list of {len(node)})")
            slot = int(key)
        else:
            raise ConfigError(
                f"{prefix}{here}: no such entry ({'.'.join(keys[:depth])} is a value)"
            )
        if depth == len(keys) - 1:
            return node, slot
        node = node[slot]
    raise ConfigError(f"{prefix}{path}: empty path")


def set_path(table: dict, path: str, value: Any, prefix: str = "") -> None:
    """Set ``table[a][b][i]`` for the dotted ``path`` ``"a.b.i"`` (list entries by index).

    Only existing entries can be set, so that a typo is an error naming the path, not a new key
    that nothing reads (the table is validated again afterwards).

    Raises
    ------
    ConfigError
        If a step of ``path`` does not exist.
    """
    node, slot = _locate(table, path, prefix)
    node[slot] = value


def get_path(table: dict, path: str, prefix: str = "") -> Any:
    """The value at the dotted ``path`` (see :func:`set_path`)."""
    node, slot = _locate(table, path, prefix)
    return node[slot]
