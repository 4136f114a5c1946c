"""The lowering seam: which components have a compiled form.

A component type registers its lowering with :func:`register` (a function of the component
that returns its compiled form, or a :class:`NotLowerable` reason). :func:`lower` dispatches on
the *exact* type: a subclass may change anything, so it flies the Python loop until it
registers a lowering of its own, and the run says why (``results.meta["loop"]``). The built-in
cascade registers itself in :mod:`tiltrotor.native.library` exactly as a user's component
would.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass

from ..build.compiler import compiler_available

__all__ = ["register", "lower", "Lowered", "NotLowerable", "registered"]

_LOWERINGS: dict[type, Callable] = {}
#: Compiled forms already built, per component and the extras they were built with.
_BUILT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class NotLowerable(Exception):
    """Raised by a lowering when this component (or one of its parts) has no compiled form;
    the message says which and why."""


@dataclass(frozen=True)
class Lowered:
    """The result of :func:`lower`: the compiled form, or None and the reason."""

    native: object | None
    reason: str


def register(cls: type, lowering: Callable | None = None):
    """Register ``lowering(component, **extras) -> compiled form`` for the exact type ``cls``
    (usable as a decorator: ``@register(MyController)``)."""

    def deco(fn):
        _LOWERINGS[cls] = fn
        return fn

    return deco if lowering is None else deco(lowering)


def registered(cls: type) -> Callable | None:
    """The lowering registered for exactly ``cls``, if any."""
    return _LOWERINGS.get(cls)


def require(component, what: str) -> Callable:
    """The lowering of a part (``what`` names it in the reason), or :class:`NotLowerable`."""
    fn = _LOWERINGS.get(type(component))
    if fn is None:
        raise NotLowerable(f"{what} {type(component).__qualname__} has no compiled form")
    return fn


def lower(component, **extras) -> Lowered:
    """The compiled form of ``component`` (built once per component object and extras), or
    None with the reason it has none."""
    if not compiler_available():
        return Lowered(None, "no C compiler (set CC)")
    key = tuple(sorted((k, _freeze(v)) for k, v in extras.items()))
    try:
        built = _BUILT.get(component, {})
    except TypeError:  # not weakly referenceable: built every time
        built = {}
    if key in built:
        return built[key]
    try:
        fn = require(component, "the controller")
        result = Lowered(fn(component, **extras), "")
    except NotLowerable as exc:
        result = Lowered(None, str(exc))
    try:
        _BUILT.setdefault(component, {})[key] = result
    except TypeError:
        pass
    return result


def _freeze(v):
    if isinstance(v, dict):
        return tuple(sorted((k, _freeze(x)) for k, x in v.items()))
    if isinstance(v, list | tuple):
        return tuple(_freeze(x) for x in v)
    return v if isinstance(v, str | int | float) else id(v)
