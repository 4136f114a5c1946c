"""The closed loop in C (``csrc/tr_sim.c``): the cascade of :mod:`.library` every inner step,
measurement noise and delay, the extended Kalman filter if the run has one (:mod:`.ekf`), the
flown plant's actuator limits, state-independent forces plus wind drag, the RK4 plant and the
safety envelope, flown in chunks by ``tr_sim_run``.

:func:`closed_loop_library` lowers a controller together with the plant into one library;
:class:`CompiledLoop` owns the ``tr_sim`` struct (:data:`~.abi.SIM`) of one flight and flies
chunks of it. What to feed it (references, forces, noise) is the simulator's business
(:mod:`tiltrotor.sim.compiled_loop`).
"""

from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass

import numpy as np

from ..control.outer_log import OUTER_LOG
from ..model.actuators import actuated_step_function
from ..model.sensing import sensor_filter_function
from ..model.simulate import plant_step_functions
from . import abi, lowering
from .ekf import EKF_STEM, KINDS, NEES_STEM, NO_EKF, ekf_files, ekf_functions, nees_functions
from .library import FAULTS, counters_dict
from .sources import read_glue

__all__ = ["closed_loop_library", "CompiledLoop", "Stop", "safety_code"]

_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)
_STOPS = {c.value: c.key for c in abi.STOPS}


def closed_loop_library(
    controller, ekf_substeps: int | None = None, ekf_actuated: bool = False
) -> lowering.Lowered:
    """``controller`` lowered with the plant and ``tr_sim.c`` into one library (built once per
    controller object), or None with the reason. With ``ekf_substeps`` the library has the
    extended Kalman filter (:mod:`.ekf`) predicting with that many RK4 steps (``ekf_actuated``:
    the filter of a vehicle with actuator dynamics)."""
    functions, files = _loop_extras(ekf_substeps, ekf_actuated)
    lowered = lowering.lower(controller, extra_functions=functions, extra_files=files)
    if lowered.native is not None:
        lib = lowered.native.lib
        lib.tr_sim_run.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.tr_sim_unsafe.argtypes = [ctypes.c_void_p, _D, _D]
    return lowered


@functools.cache
def _loop_extras(ekf_substeps: int | None, ekf_actuated: bool) -> tuple[dict, dict]:
    """The functions and files :func:`closed_loop_library` lowers with a controller, built
    once per process (read only by :func:`~.lowering.lower`): every flight asks for its
    library, and reading the glue from disk each time was 0.1 ms of a flight's setup."""
    functions = {
        "tr_gen_plant": list(plant_step_functions()),
        "tr_gen_actuated": [actuated_step_function()],
        "tr_gen_sensor": [sensor_filter_function()],
    }
    files = {"tr_sim.c": read_glue("tr_sim.c"), **NO_EKF}
    if ekf_substeps is not None:
        functions[EKF_STEM] = ekf_functions(ekf_substeps, KINDS, ekf_actuated)
        functions[NEES_STEM] = nees_functions(ekf_actuated)
        files.update({name: read_glue(name) for name in ("tr_ekf.h", "tr_ekf.c")})
        files.update(ekf_files(ekf_substeps, KINDS, ekf_actuated))
    return functions, files


@dataclass(frozen=True)
class Stop:
    """Why a chunk stopped: ``kind`` (a key of :data:`~.abi.STOPS`), at step ``k``, and for a
    controller fault its message."""

    kind: str
    k: int
    fault: str = ""


def _ptr(a: np.ndarray):
    if not (a.flags.c_contiguous and a.dtype == np.float64):
        raise ValueError("internal: arrays handed to C must be contiguous float64")
    return a.ctypes.data_as(_D)


class CompiledLoop:
    """One compiled flight: the ``tr_sim`` struct, pointing into the caller's logs.

    Parameters
    ----------
    native : NativeCascade
        From :func:`closed_loop_library`.
    packed : ndarray
        The flown vehicle's packed parameters.
    limits : (ndarray (4,), ndarray (4,))
        Its actuator limits (:meth:`~tiltrotor.model.params.PlantParameters.actuator_limits`).
    n_sub, h : int, float
        Plant substeps per inner step and their length [s].
    delay : int
        Measurement delay [inner steps] (at most :data:`~.abi.MAX_DELAY_STEPS`).
    safety : (float, float, sequence of 3 floats)
        tilt_max [rad], load_max [rad], |x|, |y|, |z| error bounds [m].
    drag : (float, float) or None
        Wind drag coefficients of the body and the load [N s^2/m^2], with a wind.
    x0 : ndarray (20,)
    actuators : (ndarray (NA,), ndarray (2,) or None), optional
        The flown vehicle's packed actuator vector (:func:`~tiltrotor.model.actuators.pack_actuators`)
        and its rotor thrusts at the start (None without a rotor lag); None for ideal
        actuators (the model of Sec. 2). The logs then hold ``effort`` (n+1, 4) and, with a
        lag, ``rotor_thrust`` (n+1, 2).
    chain : (ndarray (20, 5), ndarray (2, 20), ndarray (depth, 20)), optional
        A sensor chain's coefficients, filter state and history at the start
        (:class:`~tiltrotor.sim.sensor_chain.SensorChain`); its readings come with :meth:`run`.
    estimator : CompiledEstimator, optional
        The extended Kalman filter between the measurement and the controller
        (:class:`~.ekf.CompiledEstimator`; the library from ``closed_loop_library(...,
        ekf_substeps)``).
    logs : dict
        ``x`` (n+1, 20), ``u`` (n+1, 4), ``d6`` (n+1, 6), ``att`` (n+1, 2), ``t_inner``,
        ``t_plant`` (n,), ``sat`` (n+1,) int32; and every entry of the outer-step log
        (:func:`tiltrotor.control.outer_log.allocate`).
    """

    def __init__(
        self,
        native,
        packed,
        limits,
        n_sub,
        h,
        delay,
        safety,
        drag,
        x0,
        logs,
        actuators=None,
        chain=None,
        estimator=None,
    ):
        if not 0 <= delay <= abi.MAX_DELAY_STEPS:
            raise ValueError(f"delay: at most {abi.MAX_DELAY_STEPS} inner steps, got {delay}")
        self.native = native
        self.s = s = abi.SIM.ctypes_class(native.dims)()
        self._keep = [np.ascontiguousarray(a, dtype=float) for a in (packed, *limits)]
        s.p, s.u_lo, s.u_hi = (_ptr(a) for a in self._keep)
        s.n_sub, s.h, s.delay = int(n_sub), float(h), int(delay)
        s.tilt_max, s.load_max = safety[0], safety[1]
        s.pos_max[:] = safety[2]
        if drag is not None:
            s.k_body, s.k_load = drag
        s.x[:] = x0
        if actuators is not None:  # (packed actuator vector, rotor thrusts at k0 or None)
            a, thrust = actuators
            self._keep.append(np.ascontiguousarray(a, dtype=float))
            s.actuated, s.a = 1, _ptr(self._keep[-1])
            s.log_eff = _ptr(logs["effort"])
            if thrust is not None:
                s.lagged = 1
                s.xa[:] = thrust
                s.log_act = _ptr(logs["rotor_thrust"])
        if chain is not None:  # (coefficients (20, 5), filter state (2, 20), history (depth, 20))
            coeffs, z0, hist = chain
            self._keep += [np.ascontiguousarray(coeffs, dtype=float)]
            self._hist = np.ascontiguousarray(hist, dtype=float)
            s.chain, s.depth, s.head = 1, self._hist.shape[0], self._hist.shape[0] - 1
            s.fz[:] = np.asarray(z0, dtype=float).T.ravel()  # CasADi's column-major (2, 20)
            s.fcoef, s.hist = _ptr(self._keep[-1]), _ptr(self._hist)
        if estimator is not None:  # a CompiledEstimator (its library has the filter)
            self.estimator = estimator
            s.ekf = ctypes.addressof(estimator.struct)
        s.log_x, s.log_u, s.log_d = _ptr(logs["x"]), _ptr(logs["u"]), _ptr(logs["d6"])
        s.log_att, s.log_ti, s.log_tp = (
            _ptr(logs["att"]),
            _ptr(logs["t_inner"]),
            _ptr(logs["t_plant"]),
        )
        s.log_sat = logs["sat"].ctypes.data_as(_I)
        for f in OUTER_LOG:
            arr = logs[f.name]
            if f.dtype is np.int32:
                if arr.dtype != np.int32 or not arr.flags.c_contiguous:
                    raise ValueError("internal: integer logs handed to C must be contiguous int32")
                setattr(s, f"o_{f.c_log}", arr.ctypes.data_as(_I))
            else:
                setattr(s, f"o_{f.c_log}", _ptr(arr))

    def run(self, k0: int, m: int, ref, dext, wind=None, noise=None, readings=None) -> Stop:
        """Fly steps k0 .. k0 + m - 1 with the inputs of those steps (rows from k0 on);
        ``readings`` = (back int32, frac) (·, 20) of a sensor chain from k0 on."""
        s = self.s
        s.ref, s.dext = _ptr(ref), _ptr(dext)
        if readings is not None:
            back, frac = readings
            if back.dtype != np.int32 or not back.flags.c_contiguous:
                raise ValueError("internal: integer arrays handed to C must be contiguous int32")
            s.back, s.frac = back.ctypes.data_as(_I), _ptr(frac)
        s.wind = _ptr(wind) if wind is not None else None
        s.noise = _ptr(noise) if noise is not None else None
        s.k0, s.n_steps = k0, m
        self.native.lib.tr_sim_run(self.native.context, ctypes.addressof(s))
        kind = _STOPS[int(s.stop_code)]
        fault = FAULTS.get(int(s.stop_fault), f"fault {s.stop_fault}") if s.stop_fault else ""
        return Stop(kind, int(s.stop_k), fault)

    def counters(self) -> dict:
        return counters_dict(self.native.lib.tiltrotor_get_counters(self.native.context).contents)


def safety_code(native, safety, x, r) -> str:
    """The key of :data:`~.abi.SAFETY` that ``tr_sim_unsafe`` gives for the state x (20) at the
    reference r (4, 5) with the envelope ``safety`` = (tilt_max, load_max, pos_max (3))."""
    s = abi.SIM.ctypes_class(native.dims)()
    s.tilt_max, s.load_max = safety[0], safety[1]
    s.pos_max[:] = safety[2]
    xs = np.ascontiguousarray(x, dtype=float)
    rs = np.ascontiguousarray(r, dtype=float).ravel()
    code = native.lib.tr_sim_unsafe(ctypes.addressof(s), _ptr(xs), _ptr(rs))
    return {c.value: c.key for c in abi.SAFETY}[code]
