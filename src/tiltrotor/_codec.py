"""Trees of frozen dataclasses stored as data: one ``.npz`` holding JSON and numeric arrays.

Loading never executes code: arrays are read with ``allow_pickle=False``, the structure is plain
JSON, and a dataclass is rebuilt only when its name is in the caller's allow-list (``types``). This
replaces pickles for cached designs, which anyone able to write the cache could have used to run
code as the user.

Supported values: ``None``, ``bool``, ``int``, ``float`` (NaN and infinities included), ``str``,
lists, tuples, dicts with string keys, numpy arrays of numbers or booleans, numpy scalars, and
instances of the allowed dataclasses (fields with ``init=True``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
from collections.abc import Iterable

import numpy as np

__all__ = ["CodecError", "dumps", "loads"]

_TREE = "__tree__"


class CodecError(ValueError):
    """A value cannot be encoded, or stored data does not decode into the allowed types."""


def _type_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


# the values stored in the JSON tree itself (numpy scalars become Python ones)
_SCALARS = (type(None), bool, str, np.bool_, int, np.integer, float, np.floating)


def _encode_scalar(obj):
    """A scalar (one of ``_SCALARS``) as JSON: a non-finite float as ``{"__float__": repr}``,
    since JSON has no NaN or infinities."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    v = float(obj)
    return v if math.isfinite(v) else {"__float__": repr(v)}


def _encode_array(obj: np.ndarray, arrays: dict) -> dict:
    """A numeric array stored beside the tree in ``arrays`` (under a fresh key) and referred
    to by ``{"__array__": key}``; object or string arrays are refused (they would need pickle)."""
    if obj.dtype.kind not in "biufc":
        raise CodecError(f"array of dtype {obj.dtype} cannot be stored as data")
    key = f"a{len(arrays)}"
    arrays[key] = obj
    return {"__array__": key}


def _encode_container(obj: tuple | list | dict, arrays: dict, allowed: dict):
    """A tuple (tagged ``__tuple__``, so that it decodes as a tuple), a list, or a dict whose
    keys are strings that cannot be mistaken for the ``__tag__`` keys."""
    if isinstance(obj, tuple):
        return {"__tuple__": [_encode(v, arrays, allowed) for v in obj]}
    if isinstance(obj, list):
        return [_encode(v, arrays, allowed) for v in obj]
    if not all(isinstance(k, str) and not k.startswith("__") for k in obj):
        raise CodecError("dict keys must be strings not starting with '__'")
    return {k: _encode(v, arrays, allowed) for k, v in obj.items()}


def _encode_dataclass(obj, arrays: dict, allowed: dict) -> dict:
    """A dataclass instance of an allowed type, as its type name and its ``init`` fields."""
    name = _type_name(type(obj))
    if name not in allowed:
        raise CodecError(f"{name} is not in the allowed types")
    fields = {
        f.name: _encode(getattr(obj, f.name), arrays, allowed)
        for f in dataclasses.fields(obj)
        if f.init
    }
    return {"__dataclass__": name, "fields": fields}


def _encode(obj, arrays: dict, allowed: dict):
    """``obj`` as a JSON tree, its arrays moved into ``arrays``; dispatches on the kind of value.

    Raises
    ------
    CodecError
        For a value outside the supported ones (see module docstring).
    """
    if isinstance(obj, _SCALARS):
        return _encode_scalar(obj)
    if isinstance(obj, np.ndarray):
        return _encode_array(obj, arrays)
    if isinstance(obj, tuple | list | dict):
        return _encode_container(obj, arrays, allowed)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _encode_dataclass(obj, arrays, allowed)
    raise CodecError(f"cannot store a {type(obj).__name__} as data")


def _decode(node, arrays, allowed: dict):
    if isinstance(node, list):
        return [_decode(v, arrays, allowed) for v in node]
    if not isinstance(node, dict):
        return node
    if "__array__" in node:
        a = np.array(arrays[node["__array__"]])
        a.setflags(write=False)
        return a
    if "__float__" in node:
        return float(node["__float__"])
    if "__tuple__" in node:
        return tuple(_decode(v, arrays, allowed) for v in node["__tuple__"])
    if "__dataclass__" in node:
        cls = allowed.get(node["__dataclass__"])
        if cls is None:
            raise CodecError(f"stored type {node['__dataclass__']!r} is not allowed")
        return cls(**{k: _decode(v, arrays, allowed) for k, v in node["fields"].items()})
    return {k: _decode(v, arrays, allowed) for k, v in node.items()}


def dumps(obj, types: Iterable[type]) -> bytes:
    """Encode ``obj`` (see module docstring) as the bytes of an ``.npz`` file."""
    allowed = {_type_name(t): t for t in types}
    arrays: dict[str, np.ndarray] = {}
    tree = _encode(obj, arrays, allowed)
    arrays[_TREE] = np.frombuffer(json.dumps(tree).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def loads(data: bytes, types: Iterable[type]):
    """Decode bytes written by :func:`dumps`; only dataclasses in ``types`` are rebuilt.

    Raises
    ------
    CodecError
        If the bytes are not such a file or name a type outside ``types``.
    """
    allowed = {_type_name(t): t for t in types}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        tree = json.loads(arrays.pop(_TREE).tobytes().decode())
        return _decode(tree, arrays, allowed)
    except CodecError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CodecError(f"not a stored design ({exc})") from None
