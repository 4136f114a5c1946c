"""The closed loop in one compiled library: the built-in cascade (:mod:`tiltrotor.native.cascade`)
and the plant, noise, forces, wind drag and safety envelope of :func:`run_closed_loop
<tiltrotor.sim.closed_loop.run_closed_loop>`, flown by ``tr_sim_run`` (``native/csrc/tr_sim.c``) in
chunks of a few simulated seconds (between chunks: Ctrl-C, the wall-clock budget, progress).

:func:`lower` decides whether a run can use it: the controller must be the built-in cascade
(:class:`~tiltrotor.control.cascade.CascadeController` with the tube MPC or a built-in baseline
planner, and a built-in shaper) and every disturbance a built-in one (at most one wind). Anything
else, any user plug-in, flies the Python loop, which stays the reference: the two agree on every
logged state to 1e-9 (``tests/test_compiled_loop.py``).
"""

from __future__ import annotations

import ctypes
from collections import OrderedDict
from functools import cache
from importlib import resources

import numpy as np

from ..control.baselines import GainOnlyOuterController, NominalOuterController
from ..control.cascade import CascadeController, TubeMPCOuterLoop
from ..control.outer import OuterController
from ..control.shaping import ReferenceFilter, SmoothStepShaper
from ..model.simulate import rk4_interval_function
from ..native.build import _compiler
from ..native.cascade import FAULTS, NativeCascade, counters_dict
from .references import ReferenceBase
from .scenario import MAX_DELAY_STEPS, Noise, Pulse, Sine, Step
from .wind import WindDrag, _load_velocity_function

__all__ = ["lower", "NativeFlight", "fly_native"]

_PLANNERS = (OuterController, GainOnlyOuterController, NominalOuterController)
#: Simulated seconds per C call (between them: Ctrl-C, the wall-clock budget, the progress bar).
CHUNK_SECONDS = 2.4
_FORCES = (Pulse, Step, Sine, Noise)
_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


class _Sim(ctypes.Structure):
    _fields_ = [
        ("n_steps", ctypes.c_int),
        ("k0", ctypes.c_int),
        ("n_sub", ctypes.c_int),
        ("delay", ctypes.c_int),
        ("n_held", ctypes.c_int),
        ("h", ctypes.c_double),
        ("k_body", ctypes.c_double),
        ("k_load", ctypes.c_double),
        ("p", _D),
        ("ref", _D),
        ("dext", _D),
        ("wind", _D),
        ("noise", _D),
        ("u_lo", _D),
        ("u_hi", _D),
        ("tilt_max", ctypes.c_double),
        ("load_max", ctypes.c_double),
        ("pos_max", ctypes.c_double * 3),
        ("held", ctypes.c_double * (20 * (MAX_DELAY_STEPS + 1))),
        ("x", ctypes.c_double * 20),
        *[(name, _D) for name in ("log_x", "log_u", "log_d", "log_att", "log_ti", "log_tp")],
        ("log_sat", _I),
        *[
            (name, _D)
            for name in ("o_err", "o_xnom", "o_tE", "o_tV", "o_ups", "o_dups", "o_cmd", "o_sec")
        ],
        ("o_status", _I),
        ("o_fallback", _I),
        ("o_active", _I),
        ("t_outer", ctypes.c_double),
        ("t_inner", ctypes.c_double),
        ("t_plant", ctypes.c_double),
        ("stop_k", ctypes.c_int),
        ("stop_code", ctypes.c_int),
    ]


@cache
def _plant_functions():
    step = rk4_interval_function(1)
    import casadi as ca

    ins = [ca.MX.sym(step.name_in(i), *step.size_in(i)) for i in range(step.n_in())]
    rk4 = ca.Function("tr_plant_rk4", ins, step.call(ins), step.name_in(), step.name_out())
    lv = _load_velocity_function()
    ins = [ca.MX.sym(lv.name_in(i), *lv.size_in(i)) for i in range(lv.n_in())]
    vel = ca.Function("tr_load_velocity", ins, lv.call(ins))
    return rk4, vel


def _sim_source() -> str:
    return (resources.files("tiltrotor") / "native" / "csrc" / "tr_sim.c").read_text()


def lower(controller, disturbances) -> NativeCascade | None:
    """The compiled form of ``controller`` for these (prepared) disturbances, or None when a
    component has none (then the Python loop flies). Built once per controller object."""
    if _compiler() is None or type(controller) is not CascadeController:
        return None
    outer = controller.outer
    if type(outer) is not TubeMPCOuterLoop or type(outer.controller) not in _PLANNERS:
        return None
    if type(controller.shaper) not in (SmoothStepShaper, ReferenceFilter):
        return None
    winds = [d for d in disturbances if type(d) is WindDrag]
    if len(winds) > 1 or any(type(d) not in (*_FORCES, WindDrag) for d in disturbances):
        return None
    native = getattr(controller, "_native", None)
    if native is None:
        native = NativeCascade(
            controller.params,
            controller.design,
            controller.config,
            type(outer.controller),
            extra_functions={"tr_gen_plant": list(_plant_functions())},
            extra_files={"tr_sim.c": _sim_source()},
        )
        native.lib.tr_sim_run.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Sim)]
        native.lib.tr_sim_struct_size.restype = ctypes.c_int
        if native.lib.tr_sim_struct_size() != ctypes.sizeof(_Sim):
            raise RuntimeError(
                f"tr_sim.c and sim/compiled_loop.py disagree on the loop struct: "
                f"{native.lib.tr_sim_struct_size()} != {ctypes.sizeof(_Sim)} bytes"
            )
        controller._native = native
    return native


class NativeFlight:
    """State of one compiled flight: the logs it writes into and the C loop's struct."""

    def __init__(self, native, sim, plant, log, outer_arrays, disturbances, sensor, monitor, x0):
        self.native = native
        self.n = log["ref_in"].shape[0]
        self.log = log
        self.outer = outer_arrays
        s = self.s = _Sim()
        n_sub = sim.substeps(log["Ts"])
        s.n_sub, s.h = n_sub, log["Ts"] / n_sub
        self._p = np.ascontiguousarray(plant.p, dtype=float)
        p = plant.params
        self._lo = np.array([p.thrust_min, p.thrust_min, -p.tilt_torque_max, -p.tilt_torque_max])
        self._hi = np.array([p.thrust_max, p.thrust_max, p.tilt_torque_max, p.tilt_torque_max])
        s.p, s.u_lo, s.u_hi = (_ptr(a) for a in (self._p, self._lo, self._hi))
        winds = [d for d in disturbances if type(d) is WindDrag]
        self.wind = winds[0] if winds else None
        if self.wind is not None:
            s.k_body, s.k_load = self.wind._k_body, self.wind._k_load
            self._p = np.ascontiguousarray(self.wind._p, dtype=float)  # the flown vehicle
            s.p = _ptr(self._p)
        self.forces = [d for d in disturbances if type(d) is not WindDrag]
        self.sensor = sensor
        s.delay = int(sensor.delay)  # inner steps
        s.tilt_max, s.load_max = monitor.tilt_max, monitor.load_max
        s.pos_max[:] = monitor.pos_max
        s.x[:] = x0
        s.log_x, s.log_u = _ptr(log["x"]), _ptr(log["u"])
        s.log_d, s.log_att = _ptr(log["d6"]), _ptr(log["att"])
        s.log_ti, s.log_tp = _ptr(log["t_inner"]), _ptr(log["t_plant"])
        s.log_sat = log["sat"].ctypes.data_as(_I)
        o = outer_arrays
        for field, key in (
            ("o_err", "error"),
            ("o_xnom", "x_nom"),
            ("o_tE", "tight_E"),
            ("o_tV", "tight_V"),
            ("o_ups", "upsilon"),
            ("o_dups", "delta_upsilon"),
            ("o_cmd", "cmd"),
            ("o_sec", "seconds"),
        ):
            setattr(s, field, _ptr(o[key]))
        for field, key in (
            ("o_status", "status"),
            ("o_fallback", "fallback"),
            ("o_active", "active"),
        ):
            setattr(s, field, o[key].ctypes.data_as(_I))

    #: Steps whose inputs (reference, forces, wind, noise) are computed at once.
    BLOCK = 2048

    def _inputs(self, k0: int, m: int, reference, Ts: float) -> None:
        """Make the inputs of steps k0 .. k0 + m - 1 available, computing up to BLOCK steps
        ahead at once (one vectorised evaluation per block instead of one per chunk). Steps
        already computed are kept, never computed again: the measurement noise is drawn once
        per step, in order, as the Python loop draws it."""
        b0, b1 = getattr(self, "_block", (0, 0))
        if b0 <= k0 and k0 + m <= b1:
            return
        if not b0 <= k0 <= b1:
            raise ValueError(f"internal: chunks must be flown in order (step {k0}, block {b1})")
        end = min(max(k0 + m, k0 + self.BLOCK), self.n)
        ts = np.arange(b1, end) * Ts  # the steps not computed yet
        if isinstance(reference, ReferenceBase):
            ref = _sampled(reference, b1, end, Ts)
        else:  # a user's reference: called as the Python loop calls it
            ref = np.array([reference(float(t)) for t in ts], dtype=float).reshape(-1, 4, 5)
        dext = np.zeros((ts.size, 6))
        for dist in self.forces:  # built-ins, state-independent (lower() checked)
            dext[:, :3] += dist.force_series(ts)
        keep = slice(k0 - b0, None)  # computed before, still ahead
        self._ref = _joined(getattr(self, "_ref", None), keep, ref)
        self._dext = _joined(getattr(self, "_dext", None), keep, dext)
        if self.wind is not None:
            wind = np.array([self.wind.velocity(float(t)) for t in ts]).reshape(-1, 3)
            self._wind = _joined(getattr(self, "_wind", None), keep, wind)
        noises = self.sensor.noises
        if noises:
            noise = sum(std * rng.standard_normal((ts.size, 20)) for std, rng in noises)
            self._noise = _joined(getattr(self, "_noise", None), keep, noise)
        self.log["ref_in"][b1:end] = ref
        self._block = (k0, end)

    def run(self, k0: int, m: int, reference, Ts: float) -> tuple[int, int]:
        """Fly steps k0 .. k0 + m - 1; returns (stop_code, stop_k) (0 when all were flown)."""
        self._inputs(k0, m, reference, Ts)
        s, i = self.s, k0 - self._block[0]
        s.ref, s.dext = _ptr(self._ref[i:]), _ptr(self._dext[i:])
        if self.wind is not None:
            s.wind = _ptr(self._wind[i:])
        if self.sensor.noises:
            s.noise = _ptr(self._noise[i:])
        s.k0, s.n_steps = k0, m
        self.native.lib.tr_sim_run(self.native.context, ctypes.byref(s))
        return int(s.stop_code), int(s.stop_k)

    def counters(self) -> dict:
        return counters_dict(self.native.lib.tiltrotor_get_counters(self.native.context).contents)

    @staticmethod
    def fault_message(code: int) -> str:
        return FAULTS.get(-(code - 200), f"fault {code}")


#: Sampled references by (trajectory table, inner period): a campaign flies the same path in
#: every run, and the path references have no vectorised form (about 130 us per sample).
_TABLES: OrderedDict = OrderedDict()
_MAX_TABLES = 4
_MAX_TABLE_STEPS = 400_000  # 64 MB


def _sampled(reference, k0: int, k1: int, Ts: float) -> np.ndarray:
    """The reference at steps k0 .. k1 - 1, shape (k1 - k0, 4, 5): from the table of its
    ``cache_key`` when it has one and no vectorised ``sample`` (extended as needed)."""
    key = getattr(reference, "cache_key", None)
    vectorised = type(reference).sample is not ReferenceBase.sample
    if key is None or vectorised or k1 > _MAX_TABLE_STEPS:
        ts = np.arange(k0, k1) * Ts
        return np.ascontiguousarray(reference.sample(ts), dtype=float).reshape(-1, 4, 5)
    table = _TABLES.pop((key, Ts), np.zeros((0, 4, 5)))
    if table.shape[0] < k1:
        more = reference.sample(np.arange(table.shape[0], k1) * Ts)
        table = np.concatenate([table, np.asarray(more, dtype=float).reshape(-1, 4, 5)])
    _TABLES[(key, Ts)] = table  # most recent last
    while len(_TABLES) > _MAX_TABLES:
        _TABLES.popitem(last=False)
    return table[k0:k1].copy()


def _joined(old, keep: slice, new: np.ndarray) -> np.ndarray:
    """The rows of ``old`` still ahead followed by ``new`` (contiguous, for C)."""
    if old is None:
        return np.ascontiguousarray(new, dtype=float)
    return np.ascontiguousarray(np.concatenate([old[keep], new]), dtype=float)


def _ptr(a: np.ndarray):
    if not (a.flags.c_contiguous and a.dtype == np.float64):
        raise ValueError("internal: arrays handed to C must be contiguous float64")
    return a.ctypes.data_as(_D)


def fly_native(native, setup, deadline: float, bar) -> tuple:
    """Fly the run of ``setup`` (:class:`tiltrotor.sim.closed_loop.RunSetup`) compiled, writing
    into its ``log``; returns (status, message, n_done, counters, outer_arrays)."""
    import time

    log, n, ratio, Ts = setup.log, setup.n, setup.ratio, setup.Ts
    reference, monitor, timeout = setup.reference, setup.monitor, setup.timeout
    native.reset()
    n_out = (n + ratio - 1) // ratio
    Np = native.Np
    d = native.dims
    outer = {
        "error": np.zeros((n_out, 10)),
        "x_nom": np.zeros((n_out, Np + 1, 10)),
        "tight_E": np.zeros((n_out, Np + 1, d["TR_NTE"] // (Np + 1))),
        "tight_V": np.zeros((n_out, Np, 2)),
        "upsilon": np.zeros((n_out, 2)),
        "delta_upsilon": np.zeros((n_out, 2)),
        "status": np.zeros(n_out, dtype=np.int32),
        "fallback": np.zeros(n_out, dtype=np.int32),
        "active": np.zeros(n_out, dtype=np.int32),
        "cmd": np.zeros((n_out, 2)),
        "seconds": np.zeros(n_out),
    }
    clog = {
        "Ts": Ts,
        "x": log["x"],
        "u": log["u"],
        "d6": np.zeros((n + 1, 6)),
        "att": np.full((n + 1, 2), np.nan),
        "t_inner": log["t_inner"],
        "t_plant": log["t_plant"],
        "sat": np.zeros(n + 1, dtype=np.int32),
        "ref_in": np.zeros((n, 4, 5)),
    }
    flight = NativeFlight(
        native,
        setup.sim,
        setup.plant,
        clog,
        outer,
        setup.disturbances,
        setup.sensor,
        monitor,
        setup.x0,
    )
    chunk = ratio * max(1, int(round(CHUNK_SECONDS / (Ts * ratio))))
    status, message, n_done, k = "completed", "", n, 0
    try:
        while k < n:
            m = min(chunk, n - k)
            code, ks = flight.run(k, m, reference, Ts)
            if code == 1:  # the safety envelope: the Python monitor words it
                r = clog["ref_in"][ks]
                why = monitor(log["x"][ks + 1], r[2:4], r[0:2]) or "left the safety envelope"
                status, n_done = "diverged", ks + 1
                message = f"lost control at t = {(ks + 1) * Ts:.3f} s: {why}"
                break
            if code:
                why = "non-finite state" if code == 3 else flight.fault_message(code)
                status, n_done = "diverged", ks
                message = f"lost control at t = {ks * Ts:.3f} s: {why}"
                break
            k += m
            if bar is not None:
                bar.update(m)
            if k < n and time.perf_counter() > deadline:
                status, n_done = "timeout", k
                message = f"timeout: {timeout:g} s of wall time spent at t = {k * Ts:.3f} s"
                break
    except KeyboardInterrupt:
        status, message, n_done = "interrupted", f"interrupted at t = {k * Ts:.3f} s", k
    nd = n_done
    log["d"][:nd] = clog["d6"][:nd, :3]
    log["d_load"][:nd] = clog["d6"][:nd, 3:]
    log["ref"][:nd, [0, 1, 2, 5]] = clog["ref_in"][:nd, :, 0]
    log["ref"][:nd, 3:5] = clog["att"][:nd]
    log["saturated"][:nd] = clog["sat"][:nd] != 0
    counters = flight.counters()
    counters["plant_saturated_steps"] = int(np.count_nonzero(clog["sat"][:nd] & 2))
    return status, message, n_done, counters, outer
