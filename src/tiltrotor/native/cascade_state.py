"""What the compiled cascade keeps between steps, read out of its context (issue 33).

An analysis that flies the compiled loop to a steady state and then takes the Python cascade's
maps there (:mod:`tiltrotor.analysis.margins` linearises the inner step and the outer step
from the state they hold) needs the state the C context holds at the end of the flight:
:func:`read_state` copies it out. The head of ``tiltrotor_ctx`` (``csrc/tiltrotor.h``: the
outer loop's memory, its plan, the attitude command, the shaper and the inner state, in that
order) is
mirrored here as a ctypes structure for the library's dimensions; the tests check the copy
against the Python cascade flown on the same flight.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from ..control.outer import OuterMemory
from ..model.layout import NS

__all__ = ["CascadeState", "read_state"]

_D = ctypes.c_double


@dataclass(frozen=True)
class CascadeState:
    """The cascade's state between two steps.

    Attributes
    ----------
    inner : ndarray (12,)
        The inner loop's state (the Python loop's ``InnerController.state``): thrust states,
        their rates, the four integrals, the input held.
    shaped_attitude : ndarray (2, 5)
        The shaper's phi and theta references and four derivatives [rad, rad/s^k].
    outer : OuterMemory
        The outer loop's memory.
    """

    inner: np.ndarray
    shaped_attitude: np.ndarray
    outer: OuterMemory


def _head(dims: dict) -> type[ctypes.Structure]:
    """The first fields of ``tiltrotor_ctx`` for one library's dimensions (``tr_config.h``)."""
    n, cap = int(dims["TR_N"]), int(dims["TR_SH_CAP"])

    class Shaper(ctypes.Structure):  # tiltrotor_shaper
        _fields_ = [
            ("base", _D * 2),
            ("target", _D * 2),
            ("t", _D),
            ("n", ctypes.c_int),
            ("t0", _D * cap),
            ("d", (_D * 2) * cap),
            ("state", (_D * 5) * 2),
        ]

    class Head(ctypes.Structure):
        _fields_ = [
            ("integral", _D * 2),
            ("ups_prev", _D * 2),
            ("have_ups_prev", ctypes.c_int),
            ("dups_prev", _D * 2),
            ("pred_prev", _D * n),
            ("dhat", _D * 2),
            ("nominal", _D * n),
            ("hist", _D * (2 * int(dims["TR_NHIST"]))),
            ("rate_ref", _D * 2),
            ("have_plan", ctypes.c_int),
            ("g_prev", _D * (int(dims["TR_NV"]) + 1)),
            ("xnom_prev", _D * int(dims["TR_NXINOM"])),
            ("cmd", _D * 2),
            ("sh", Shaper),
            ("s", _D * NS),
        ]

    return Head


def read_state(native) -> CascadeState:
    """A copy of the state ``native`` (a :class:`~tiltrotor.native.library.NativeCascade`, or
    the cascade of a compiled closed loop after its flight) holds now."""
    head = _head(native.dims)
    if ctypes.sizeof(head) > native.lib.tiltrotor_ctx_size():
        raise RuntimeError("internal: tiltrotor_ctx is smaller than the head mirrored here")
    h = head.from_buffer_copy(native.context, 0)

    def arr(field) -> np.ndarray:
        return np.array(np.ctypeslib.as_array(field), dtype=float)

    memory = OuterMemory(
        integral=arr(h.integral),
        ups=arr(h.ups_prev) if h.have_ups_prev else None,
        delta_ups=arr(h.dups_prev),
        prediction=arr(h.pred_prev),
        dhat=arr(h.dhat),
        nominal=arr(h.nominal),
        history=arr(h.hist).reshape(-1, 2),
    )
    return CascadeState(arr(h.s), arr(h.sh.state), memory)
