"""The compiled closed loop (:mod:`tiltrotor.native.loop`) fed by the simulator: the built-in
cascade and the plant, noise, forces, wind drag and safety envelope of
:func:`~tiltrotor.sim.closed_loop.run_closed_loop`, flown in chunks of a few simulated seconds
(between chunks: Ctrl-C, the wall-clock budget, progress).

:func:`lower_run` decides whether a run can use it, through the lowering seam
(:mod:`tiltrotor.native.lowering`, exact types): the controller must have a registered compiled
form (the built-in cascade and baselines do), and so must every disturbance (the built-in
forces and noise register below, as a user's would; at most one wind), and an estimator must
be the built-in EKF on the scenario's sensors (:func:`estimator_lowering`: its buffer and gate
in ``tr_ekf.c``, the readings' draws handed in as tables). Anything else flies the Python
loop, which stays the reference: the two agree on every logged state to 1e-9
(``tests/test_compiled_loop.py``, ``tests/test_estimation_c.py``), and
``results.meta["loop"]`` says why one was chosen.
"""

from __future__ import annotations

import time

import numpy as np

from ..control.outer_log import allocate
from ..interfaces import PluginFault, first_bad_reference, reference_value
from ..model.actuators import pack_actuators
from ..model.estimation import MEASUREMENTS
from ..model.layout import (
    D_LOAD,
    D_VEHICLE,
    ND,
    NX,
    REF_IN_Q,
    REF_INNER,
    REF_PLANAR,
    REF_SHAPE,
    ROLL_PITCH,
)
from ..native import abi, lowering
from ..native.ekf import KINDS, CompiledEstimator
from ..native.loop import CompiledLoop, closed_loop_library
from ..scenario.references import ReferenceBase
from ..scenario.scenario import Noise, Pulse, Sine, Step
from ..scenario.wind import WindDrag
from .estimator import ExtendedKalmanFilter, resettable
from .status import FlightRecord, RunStatus

__all__ = ["lower_run", "estimator_lowering", "NativeFlight", "fly_compiled", "CHUNK_SECONDS"]

#: Simulated seconds per C call (between them: Ctrl-C, the wall-clock budget, the progress bar).
CHUNK_SECONDS = 2.4


def _force(d):
    """A state-independent force on the vehicle with ``force_series(ts)`` (n, 3)."""
    return "force"


def _wind(d):
    """Wind drag: ``velocity(t)``, ``k_body``, ``k_load``, ``packed_parameters``."""
    return "wind"


for _cls in (Pulse, Step, Sine, Noise):
    lowering.register(_cls, _force)
lowering.register(WindDrag, _wind)


def estimator_lowering(estimator, instruments) -> str:
    """Why ``estimator`` reading ``instruments`` cannot fly the compiled loop ("" if it can:
    the built-in EKF, exact type, on the scenario's sensors)."""
    if type(estimator) is not ExtendedKalmanFilter:
        return f"the estimator {type(estimator).__qualname__} has no compiled form"
    if instruments is None:
        return "the estimator reads no [[sensor]] (the compiled filter fuses only those)"
    if estimator.actuated != (instruments.actuators is not None):  # one IMU model in its C
        return "the filter's vehicle and the flown one differ in actuator dynamics"
    return ""


def lower_run(controller, disturbances, estimator=None) -> lowering.Lowered:
    """The compiled closed loop of ``controller`` for these (prepared) disturbances, with the
    built-in EKF ``estimator`` if given (:func:`estimator_lowering`), or None and the reason (a
    component without a compiled form, more than one wind, no C compiler)."""
    kinds = []
    for d in disturbances:
        fn = lowering.registered(type(d))
        if fn is None:
            return lowering.Lowered(
                None, f"the disturbance {type(d).__qualname__} has no compiled form"
            )
        kinds.append(fn(d))
    if kinds.count("wind") > 1:
        return lowering.Lowered(None, "more than one wind (the compiled loop drags one)")
    if estimator is None:
        return closed_loop_library(controller)
    return closed_loop_library(controller, estimator.config.substeps, estimator.actuated)


class NativeFlight:
    """State of one compiled flight: the logs it writes into and the C loop's struct."""

    def __init__(
        self,
        native,
        sim,
        plant,
        log,
        outer_arrays,
        disturbances,
        sensor,
        monitor,
        x0,
        chain=None,
        estimator=None,
    ):
        self.n = log["ref_in"].shape[0]
        self.log = log
        winds = [d for d in disturbances if lowering.registered(type(d)) is _wind]
        self.wind = winds[0] if winds else None
        self.forces = [d for d in disturbances if d is not self.wind]
        self.sensor = sensor
        #: the first reference sample a plug-in got wrong: (step, PluginFault), or None
        self.fault = None
        n_sub = sim.substeps(log["Ts"])
        # with a wind, its packed parameters are the flown vehicle's (the same as the plant's)
        packed = self.wind.packed_parameters if self.wind is not None else plant.p
        drag = (self.wind.k_body, self.wind.k_load) if self.wind is not None else None
        self.loop = CompiledLoop(
            native,
            packed,
            plant.params.actuator_limits(),
            n_sub,
            log["Ts"] / n_sub,
            int(sensor.delay),
            (monitor.tilt_max, monitor.load_max, monitor.pos_max),
            drag,
            x0,
            {**log, **outer_arrays},
            _actuators(plant.params, log),
            None if chain is None else (chain.coeffs, *chain.at_rest(x0)),
            estimator,
        )
        self.chain = chain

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
            bad = first_bad_reference(ref, ts)
            if bad is not None:
                self.fault = (b1 + bad[0], bad[1])
        else:  # a user's reference: called (and checked) as the Python loop calls it
            rows = []
            for j, t in enumerate(ts):
                try:
                    rows.append(reference_value(reference, float(t)))
                except PluginFault as exc:
                    self.fault = (b1 + j, exc)
                    break
            ref = np.array(rows, dtype=float).reshape(-1, *REF_SHAPE)
        if self.fault is not None:  # the inputs end where the reference failed
            end = self.fault[0]
            ts, ref = ts[: end - b1], ref[: end - b1]
        dext = np.zeros((ts.size, ND))
        for dist in self.forces:  # built-ins, state-independent (lower() checked)
            dext[:, D_VEHICLE] += dist.force_series(ts)
        keep = slice(k0 - b0, None)  # computed before, still ahead
        self._ref = _joined(getattr(self, "_ref", None), keep, ref)
        self._dext = _joined(getattr(self, "_dext", None), keep, dext)
        if self.wind is not None:
            wind = self.wind.velocity_series(ts).reshape(-1, 3)
            self._wind = _joined(getattr(self, "_wind", None), keep, wind)
        noises = self.sensor.noises
        if noises:
            noise = sum(std * rng.standard_normal((ts.size, NX)) for std, rng in noises)
            self._noise = _joined(getattr(self, "_noise", None), keep, noise)
        self.log["ref_in"][b1:end] = ref
        self._block = (k0, end)

    def flyable(self, k0: int, m: int, reference, Ts: float) -> int:
        """Make the inputs of steps k0 .. k0 + m - 1 available; returns how many of them can
        be flown (fewer than ``m`` when the reference fails before; :attr:`fault` says why)."""
        self._inputs(k0, m, reference, Ts)
        return m if self.fault is None else max(0, min(m, self.fault[0] - k0))

    def run(self, k0: int, m: int, reference, Ts: float):
        """Fly steps k0 .. k0 + m - 1 (their inputs made available by :meth:`flyable`);
        returns the :class:`~tiltrotor.native.loop.Stop`."""
        self._inputs(k0, m, reference, Ts)
        i = k0 - self._block[0]
        wind = self._wind[i:] if self.wind is not None else None
        noise = self._noise[i:] if self.sensor.noises else None
        readings = self.chain.readings(k0) if self.chain is not None else None
        return self.loop.run(k0, m, self._ref[i:], self._dext[i:], wind, noise, readings)


class _Estimation:
    """The built-in EKF of a run in the compiled loop: the filter's start, the readings'
    tables (their draws, from the run's :class:`~tiltrotor.sim.instruments.SensorSuite`) and
    the logs it writes (those of :meth:`ExtendedKalmanFilter.logs`, the innovations and NIS of
    every kind first in one array each)."""

    def __init__(self, setup):
        ekf, suite, log, n = setup.estimator, setup.instruments, setup.log, setup.n
        self.kinds = ekf.kinds
        readings = suite.schedule(n)
        readings["hist_depth"] = readings["history"] + 1
        readings["x0"] = np.asarray(setup.x0, dtype=float)[:NX]
        self.suite = suite
        self.logs = {
            "x_estimate": log["x_estimate"],
            "estimate_variance": log["estimate_variance"],
            "estimate_extra": log["estimate_extra"],
            "innovations": np.full((n + 1, abi.CONSTANTS["TR_EKF_NNU"]), np.nan),
            "nis": np.full((n + 1, len(KINDS)), np.nan),
            "nees_state": log["nees_state"],
        }
        self.compiled = CompiledEstimator(ekf.compiled_form(setup.design.trim), readings, self.logs)

    def finish(self, log: dict) -> dict:
        """Each kind's innovations and NIS into the run's ``log``; the counters of the Python
        filter and sensors (:meth:`ExtendedKalmanFilter.counters`,
        :meth:`~tiltrotor.sim.instruments.SensorSuite.counters`), in their order."""
        at = 0
        for i, (kind, m) in enumerate(MEASUREMENTS.items()):
            if kind in self.kinds:
                log[f"innovation_{kind}"][:] = self.logs["innovations"][:, at : at + m.size]
                log[f"nis_{kind}"][:] = self.logs["nis"][:, i]
            at += m.size
        accepted, rejected, too_old, saturated = self.compiled.counters()
        out = {}
        for kind in self.kinds:
            out[f"estimator_accepted_{kind}"] = accepted[kind]
            out[f"estimator_rejected_{kind}"] = rejected[kind]
        resets = self.compiled.resets()
        out.update({f"estimator_reset_{k}": resets[k] for k in self.kinds if resettable(k)})
        out["estimator_too_old"] = too_old
        sensors = self.suite.counters()
        sensors["imu_saturated_readings"] = saturated
        return {**out, **sensors}


def _actuators(params, log: dict):
    """What the C loop needs of the vehicle's actuator dynamics: (packed vector, rotor thrusts
    at the start or None), or None for the paper's ideal actuators."""
    if params.ideal_actuators:
        return None
    thrust = log["rotor_thrust"][0] if "rotor_thrust" in log else None
    return pack_actuators(params), thrust


def _sampled(reference, k0: int, k1: int, Ts: float) -> np.ndarray:
    """The reference at steps k0 .. k1 - 1, shape (k1 - k0, 4, 5), by its vectorised
    ``sample`` (every built-in reference has one)."""
    ts = np.arange(k0, k1) * Ts
    return np.ascontiguousarray(reference.sample(ts), dtype=float).reshape(-1, *REF_SHAPE)


def _joined(old, keep: slice, new: np.ndarray) -> np.ndarray:
    """The rows of ``old`` still ahead followed by ``new`` (contiguous, for C)."""
    if old is None:
        return np.ascontiguousarray(new, dtype=float)
    return np.ascontiguousarray(np.concatenate([old[keep], new]), dtype=float)


def fly_compiled(native, setup, bar=None) -> FlightRecord:
    """Fly the run of ``setup`` (:class:`~tiltrotor.sim.closed_loop.RunSetup`) with the compiled
    loop ``native`` (from :func:`lower_run`), writing into ``setup.log``."""
    log, n, ratio, Ts = setup.log, setup.n, setup.ratio, setup.Ts
    reference, monitor, timeout = setup.reference, setup.monitor, setup.timeout
    native.reset()
    n_out = (n + ratio - 1) // ratio
    outer = allocate(n_out, native.Np)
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
    for key in ("effort", "rotor_thrust"):  # actuator dynamics: written by the C loop
        if key in log:
            clog[key] = log[key]
    estimation = _Estimation(setup) if setup.estimator is not None else None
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
        setup.chain,
        None if estimation is None else estimation.compiled,
    )
    chunk = ratio * max(1, int(round(CHUNK_SECONDS / (Ts * ratio))))
    status, message, n_done, k = RunStatus.COMPLETED, "", n, 0
    wall0 = time.perf_counter()
    deadline = wall0 + timeout if timeout is not None else float("inf")
    try:
        while k < n:
            m = flight.flyable(k, min(chunk, n - k), reference, Ts)
            if not m:  # the reference returned what its protocol forbids
                status, message, n_done = RunStatus.PLUGIN_FAULT, str(flight.fault[1]), k
                break
            stop = flight.run(k, m, reference, Ts)
            ks = stop.k
            if stop.kind == "unsafe":  # the safety envelope: the Python monitor words it
                r = clog["ref_in"][ks]
                why = monitor(log["x"][ks + 1], r[REF_INNER], r[REF_PLANAR])
                why = why or "left the safety envelope"
                status, n_done = RunStatus.DIVERGED, ks + 1
                message = f"lost control at t = {(ks + 1) * Ts:.3f} s: {why}"
                break
            if stop.kind != "flown":
                why = "non-finite state" if stop.kind == "nonfinite" else stop.fault
                status, n_done = RunStatus.DIVERGED, ks
                message = f"lost control at t = {ks * Ts:.3f} s: {why}"
                break
            k += m
            if bar is not None:
                bar.update(m)
            if k < n and time.perf_counter() > deadline:
                status, n_done = RunStatus.TIMEOUT, k
                message = f"timeout: {timeout:g} s of wall time spent at t = {k * Ts:.3f} s"
                break
    except KeyboardInterrupt:
        status, message, n_done = RunStatus.INTERRUPTED, f"interrupted at t = {k * Ts:.3f} s", k
    wall = time.perf_counter() - wall0
    nd = n_done
    log["d"][:nd] = clog["d6"][:nd, D_VEHICLE]
    log["d_load"][:nd] = clog["d6"][:nd, D_LOAD]
    log["ref"][:nd, REF_IN_Q] = clog["ref_in"][:nd, :, 0]
    log["ref"][:nd, ROLL_PITCH] = clog["att"][:nd]
    log["saturated"][:nd] = clog["sat"][:nd] != 0
    log["t_outer"][:] = outer.pop("seconds")
    for key, arr in outer.items():
        log[f"outer_{key}"] = arr
    counters = flight.loop.counters()
    counters["plant_saturated_steps"] = int(np.count_nonzero(clog["sat"][:nd] & 2))
    if estimation is not None:
        counters.update(estimation.finish(log))
    u_last = log["u"][nd - 1].copy() if nd > 0 else setup.design.trim.u.copy()
    return FlightRecord(status, message, nd, u_last, counters, wall, "compiled")
