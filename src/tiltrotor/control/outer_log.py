"""The outer-step log, declared once: what the built-in cascade reports in ``info["outer"]``
every outer step (:class:`~tiltrotor.control.cascade.TubeMPCOuterLoop` and the cascade's
``cmd`` and ``seconds``), with each entry's axes, type, units and meaning, and where the
compiled code holds it.

:data:`OUTER_LOG` drives the compiled loop's log pointers (``o_<c_log>`` of
``tiltrotor.native.abi.SIM``, doubles then integers in this order), the reading of
``tiltrotor_outer_out`` (``c_out``), the compiled loop's log arrays (:func:`allocate`), the
results file's ``outer_<name>`` variables, and :class:`OuterLog`, the one log both Python
loops (``run_closed_loop`` and a user's own, :mod:`tiltrotor.sim.harness`) gather it with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["OuterField", "OUTER_LOG", "OUTER_FIELDS", "AXIS_SIZES", "allocate", "OuterLog"]


@dataclass(frozen=True)
class OuterField:
    """One entry of the outer-step log.

    Attributes
    ----------
    name : str
        Key in ``info["outer"]``; the results store it as ``outer_<name>``.
    axes : tuple of str
        Its axes at one outer step (keys of :data:`AXIS_SIZES`, or ``horizon`` (Np + 1) and
        ``input_step`` (Np)); () for a scalar.
    dtype : type
        ``float`` or ``numpy.int32``.
    units, doc : str
        Its units (``see <axis>_units``: per label of an axis of the results) and meaning.
    c_log : str
        The compiled loop's log pointer ``o_<c_log>`` (``tr_sim``).
    c_out : str
        The field of ``tiltrotor_outer_out`` that holds it ("" for none: measured in Python).
    """

    name: str
    axes: tuple[str, ...]
    dtype: type
    units: str
    doc: str
    c_log: str
    c_out: str

    def shape(self, Np: int) -> tuple[int, ...]:
        """Its shape at one outer step for a horizon of Np steps."""
        sizes = {**AXIS_SIZES, "horizon": Np + 1, "input_step": Np}
        return tuple(sizes[a] for a in self.axes)


#: Sizes of the fixed axes: the heading-frame error state (position, load angles, their rates,
#: the two integrals), the axes of the error bound E, the planar force (V) and the attitude.
AXIS_SIZES = {"error_state": 10, "E_axis": 4, "V_axis": 2, "attitude": 2}

_E, _X = "see error_state_units", ("error_state",)
#: In the order of the compiled loop's log pointers (the C side's struct layout).
OUTER_LOG = (
    OuterField(
        "error",
        _X,
        float,
        _E,
        "heading-frame error state the plan starts from (delay-predicted; with the response "
        "model the error measured now, the past commands it also starts from left out)",
        "err",
        "error",
    ),
    OuterField(
        "x_nom",
        ("horizon", *_X),
        float,
        _E,
        "nominal prediction of the MPC (its error states)",
        "xnom",
        "x_nom",
    ),
    OuterField(
        "tight_E",
        ("horizon", "E_axis"),
        float,
        "see E_axis_units",
        "half-widths of E minus the reachable sets, per prediction step",
        "tE",
        "tight_E",
    ),
    OuterField(
        "tight_V",
        ("input_step", "V_axis"),
        float,
        "N",
        "half-widths of V minus K R_i, per prediction step",
        "tV",
        "tight_V",
    ),
    OuterField("upsilon", ("V_axis",), float, "N", "Upsilon, inertial frame", "ups", "upsilon"),
    OuterField(
        "delta_upsilon",
        ("V_axis",),
        float,
        "N",
        "K e_hat + g_0 (heading frame, constrained to V)",
        "dups",
        "delta_upsilon",
    ),
    OuterField(
        "cmd", ("attitude",), float, "rad", "attitude command of the outer loop", "cmd", "attitude"
    ),
    OuterField("seconds", (), float, "s", "outer-loop compute time", "sec", ""),
    OuterField(
        "error_measured",
        _X,
        float,
        _E,
        "heading-frame error state measured at the outer step (E is judged on it)",
        "emeas",
        "error_measured",
    ),
    OuterField(
        "prediction",
        _X,
        float,
        _E,
        "the outer model's prediction of the next step's measured error",
        "pred",
        "prediction",
    ),
    OuterField(
        "demand",
        ("V_axis",),
        float,
        "N",
        "K e_hat + g_0 before the V clip (V is judged on it)",
        "dem",
        "demand",
    ),
    OuterField(
        "disturbance",
        ("V_axis",),
        float,
        "N",
        "the disturbance estimate d_hat, inertial (offset-free MPC; 0 without it)",
        "dist",
        "disturbance",
    ),
    OuterField(
        "slack",
        (),
        float,
        "1",
        "slack sigma of the soft problem, relative to each row's scale (0: the hard QP)",
        "slack",
        "slack",
    ),
    OuterField("status", (), np.int32, "1", "DAQP exit flag (1 = optimal)", "status", "qp_status"),
    OuterField(
        "fallback", (), np.int32, "1", "0 none, 1 shifted plan, 2 K e only", "fallback", "fallback"
    ),
    OuterField(
        "active", (), np.int32, "1", "QP constraints active at the optimum", "active", "n_active"
    ),
    OuterField(
        "recovery",
        (),
        np.int32,
        "1",
        "stochastic tube: 1 when the QP from the measured error was infeasible and the plan "
        "started from the nominal state z (the recovery initialisation's fallback)",
        "recov",
        "recovery",
    ),
)
#: The entries by name.
OUTER_FIELDS = {f.name: f for f in OUTER_LOG}


def allocate(n_out: int, Np: int) -> dict[str, np.ndarray]:
    """Zeroed arrays for ``n_out`` outer steps of every entry, {name: (n_out, *shape)}
    (contiguous, of the entry's type: what the compiled loop writes into)."""
    return {f.name: np.zeros((n_out, *f.shape(Np)), dtype=f.dtype) for f in OUTER_LOG}


class OuterLog:
    """The controller's ``info["outer"]`` of every outer step, one array per key.

    Parameters
    ----------
    n_out : int, optional
        The number of outer steps, when known (``run_closed_loop``): the arrays have that
        many rows. Without it they grow and end at the last step recorded.

    ``record(info)`` after each controller step (steps without ``info["outer"]`` are skipped)
    logs it as outer step ``j`` (by default the one after the last); a key is allocated when it
    first appears, with the type of :data:`OUTER_FIELDS` (a plug-in's own keys: int32 for
    integers and booleans, float otherwise). ``arrays(prefix)`` returns {prefix + key:
    (m, ...)} without ``seconds``, which :attr:`seconds` holds [s] (m,).
    """

    def __init__(self, n_out: int | None = None) -> None:
        self.n_out = n_out
        self._arrays: dict[str, np.ndarray] = {}
        self._m = 0  # rows recorded (one past the last)

    def record(self, info: dict, j: int | None = None) -> None:
        outer = info.get("outer")
        if outer is None:
            return
        j = self._m if j is None else j
        self._m = max(self._m, j + 1)
        for key, value in {"seconds": 0.0, **outer}.items():
            arr = self._arrays.get(key)
            if arr is None or j >= len(arr):
                arr = self._arrays[key] = self._grown(arr, key, value)
            arr[j] = value

    def _grown(self, arr, key: str, value) -> np.ndarray:
        """``arr`` (or a new array for ``key`` shaped as ``value``) with room for ``self._m``
        rows (``n_out`` when known, else doubled)."""
        if arr is None:
            v = np.asarray(value)
            field = OUTER_FIELDS.get(key)
            dtype = field.dtype if field else np.int32 if v.dtype.kind in "iub" else float
            arr = np.zeros((0, *v.shape), dtype=dtype)
        rows = self.n_out if self.n_out is not None else max(self._m, 2 * len(arr))
        if self._m > rows:
            raise IndexError(f"outer step {self._m - 1} of a log of {rows}")
        return np.concatenate([arr, np.zeros((rows - len(arr), *arr.shape[1:]), arr.dtype)])

    @property
    def seconds(self) -> np.ndarray:
        return self._rows(self._arrays.get("seconds", np.zeros(0)))

    def _rows(self, arr: np.ndarray) -> np.ndarray:
        m = self.n_out if self.n_out is not None else self._m
        return arr[:m]

    def arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        return {prefix + k: self._rows(v) for k, v in self._arrays.items() if k != "seconds"}
