"""Input guards shared by the controllers: NaN or Inf never passes silently."""

from __future__ import annotations

import numpy as np

__all__ = ["ControllerInputError", "require_finite"]


class ControllerInputError(ValueError):
    """A controller got (or would produce) NaN or Inf; it raises rather than return numbers."""


def require_finite(where: str, **arrays) -> None:
    """Raise :class:`ControllerInputError` naming the first non-finite keyword argument."""
    for name, a in arrays.items():
        if not np.isfinite(a).all():
            raise ControllerInputError(f"{where}: non-finite {name} = {np.asarray(a).tolist()}")
