"""The extended Kalman filter in flight: ``[estimator] type = "ekf"`` of a scenario.

It implements :class:`tiltrotor.interfaces.Estimator` on the readings of the run's sensors
(``y["readings"]``, :class:`~tiltrotor.sim.instruments.Reading`; it never reads
``y["state"]``), with the CasADi functions of :mod:`tiltrotor.model.estimation` compiled: the
plant's own model predicts, each reading updates.

**Delayed measurements** are fused against the buffered state of their own time: the filter
keeps, for the last inner steps, the state and covariance before that step's updates, the input
held over the period before it and the readings that belong to it (those sampled in
(t_j-1, t_j], fused at tau = t - t_j <= 0 with that input, the one held when they were sampled:
:func:`tiltrotor.native.ekf.fused_step`). A reading that arrives late joins its step's list, and
the filter runs again from there to now with the inputs it applied (PX4's EKF2 instead fuses on
a delayed time horizon and predicts the output forward; the re-run gives the estimate and
covariance of now exactly). A fix less than one inner step old (mocap-lab's, 5 ms late, mostly)
joins the newest step: nothing is run again.

**The covariance is predicted at a lower rate than the mean** (``covariance_steps``; PX4's EKF2
predicts its covariance at its filter rate, below the IMU's): the state every step, its
covariance (and the acceleration's Jacobian J the IMU and velocity updates linearise with) every
``covariance_steps`` steps, through the transition over all of them at once; on the steps
between, the covariance is carried by the kinematics alone (the positions' and angles'
uncertainty grows with their rates', the process noise is added) and the updates use it so. It stays symmetric positive
definite as before (each prediction F P F^T + Q T, each update Joseph's form, both on the lower
triangle mirrored).

**Gating**: each reading's normalised innovation squared is tested against the chi-square
quantile of ``gate_probability`` with as many degrees of freedom as it has components; a reading
outside is rejected and counted (``estimator_rejected_<kind>``). The decision is taken once,
when the reading is first fused, and kept in the re-runs.

**Reset on a rejection timeout** (PX4's EKF2: after ``reset_timeout_max`` of failed fusion it
resets the position and velocity to the measurement): a reading of a kind that measures state
entries directly (all but the IMU) that fails the gate when no reading of its kind has been
fused or reset for ``reset_timeout`` seconds (by sample time; from t = 0 at the start) resets
those entries instead: the state moves by the innovation onto what the reading says (the angles'
innovations wrapped, so an angle stays continuous), their covariance becomes the reading's
variance with no correlation to the rest. Each reset is counted (``estimator_reset_<kind>``);
without it a filter whose model is wrong (a body 20 % heavier than it thinks) trusted its own
prediction over every fix and drifted 2.8 m from a position measured to 1 mm.

**A vehicle with actuator dynamics** (the hardware vehicle: position servos, lagging rotors)
is predicted with its actuated plant model, and the filter estimates its rotor thrusts and an
offset of each tilt input too (:mod:`tiltrotor.model.estimation`: 33 entries; the logs keep the
29 of the paper's vehicle). Its input is the one the actuators take (the servos' commanded
angles); before t = 0 the servos hold the trim's angles (:func:`trim_input`). On the paper
square with ``mocap-lab`` (seeds 0-4, compiled, 50 s) it flies with rms_xy 0.042-0.044 m and
rms_psi 0.015-0.018 rad, as the state feedback on that vehicle (0.044, 0.018), every tilt
reading fused; the load angles' estimate error is 0.007-0.010 rad rms (the paper vehicle's
0.001) and the state's NEES is inside its 95 % bounds on 87 % of the samples (20 s, seed 0;
the paper vehicle 90 %, 84 % before its covariance was predicted every third step and the
readings fused at the step after them), its mean 24 for 20 degrees of freedom (the paper
vehicle 21, 14 before): what
is left is the pitch's, the servos' dead band (flown without it, the pitch's normalised
squared error has mean 1.0 instead of 2.4-3.1).

**Initialisation**: at the hover trim, at the launch point: the position and the yaw of the
first ``y["state"]`` (the vehicle at rest where it was put down, a surveyed pad or what the
fixes averaged before take-off give), with the uncertainties ``initial_position`` and
``initial_yaw``; the first fixes (the newest samples taken before t = 0) are fused at once.
Without this a plain GNSS fix 2 m off at t = 0 was a 2 m step of the error the controller saw,
and the vehicle was lost in 0.3 s. Afterwards ``y["state"]`` is never read.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from .._stats import chi2_quantile
from ..build.compiler import compile_functions
from ..model.actuators import pack_actuators
from ..model.dynamics import pack_parameters
from ..model.estimation import (
    ACCEL_BIAS,
    FORCE,
    GYRO_BIAS,
    MEASUREMENTS,
    NE,
    ROTOR,
    TILT_OFFSET,
    augmented_size,
)
from ..model.layout import (
    ATTITUDE_RATE,
    DQ_SLICE,
    LOAD,
    LOAD_RATE,
    NQ,
    NX,
    POSITION,
    PSI,
    TILT,
    TILT_RATE,
    VELOCITY,
)
from ..model.params import PlantParameters, PositionServo
from ..native.ekf import (
    EKF_OPTIMIZE,
    EKF_STEM,
    KINDS,
    NEES_STEM,
    ekf_functions,
    fused_step,
    nees_functions,
)
from ..scenario.sensors import EstimatorConfig

__all__ = [
    "ExtendedKalmanFilter",
    "measured_kinds",
    "LOG_PREFIXES",
    "reset_state",
    "resettable",
    "model_parameters",
    "trim_input",
    "tilt_offset_noise",
]

#: Every per-sample log the filter writes starts with one of these (the loop truncates them
#: with the state's).
LOG_PREFIXES = ("estimate_", "innovation_", "nis_", "nees_")
#: The measurement kinds each sensor type reports.
_KINDS = {
    "imu": ("imu",),
    "position": ("position", "velocity"),
    "attitude": ("attitude",),
    "heading": ("heading",),
    "tilt": ("tilt",),
    "load": ("load",),
}


def measured_kinds(rows) -> tuple[str, ...]:
    """The measurement kinds the sensor rows report, in :data:`MEASUREMENTS` order."""
    kinds = {k for r in rows for k in _KINDS[r.type]}
    return tuple(k for k in MEASUREMENTS if k in kinds)


@cache
def _functions(substeps: int, actuated: bool) -> dict:
    """The filter's functions compiled (name -> callable), from the file the compiled loop's
    library links (:func:`tiltrotor.native.ekf.ekf_functions`: one object for both)."""
    funs = ekf_functions(substeps, KINDS, actuated)
    compiled = compile_functions(EKF_STEM, funs, optimize=EKF_OPTIMIZE)
    out = {f.name(): c for f, c in zip(funs, compiled, strict=True)}
    nees = nees_functions(actuated)  # the simulation's, in a file of its own
    out |= {f.name(): c for f, c in zip(nees, compile_functions(NEES_STEM, nees), strict=True)}
    return out


#: A reading's gating decision, taken once (kept in the re-runs; the C filter's codes).
REJECTED, ACCEPTED, RESET = 0, 1, 2
_WORDS = {REJECTED: "rejected", ACCEPTED: "accepted", RESET: "reset"}


def resettable(kind: str) -> bool:
    """Whether readings of ``kind`` can reset the state entries they measure (module
    docstring): those that measure entries directly, not the IMU."""
    return MEASUREMENTS[kind].order is not None


def _entries(kind: str) -> list[int]:
    """The augmented state's entries a resettable kind measures."""
    m = MEASUREMENTS[kind]
    return [NQ * m.order + i for i in m.indices]


def reset_state(x: np.ndarray, P: np.ndarray, kind: str, nu, variance):
    """The state (NE,) and covariance (NE, NE) reset by a reading of ``kind`` with innovation
    ``nu`` (m,) and noise ``variance`` (m,) (module docstring); new arrays."""
    x, P = x.copy(), P.copy()
    idx = _entries(kind)
    x[idx] = x[idx] + np.asarray(nu, dtype=float).ravel()
    P[idx, :] = 0.0
    P[:, idx] = 0.0
    P[idx, idx] = np.asarray(variance, dtype=float)
    return x, P


@dataclass
class _Step:
    """One inner step of the buffer: the state before its updates, the input held over the
    period before it, its readings (with their gating decision once made) and the state after."""

    prior: tuple[np.ndarray, np.ndarray, np.ndarray | None]  # x, P, J (model.estimation)
    u_before: np.ndarray
    readings: list = field(default_factory=list)
    post: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    lag: int = 0  # the steps its covariance has not been predicted over


def trim_input(params: PlantParameters, trim):
    """The hover ``trim`` with its input as the vehicle ``params`` takes it: with position
    servos the tilt angles they hold [rad] in place of the holding torques (the rule of
    :meth:`tiltrotor.model.plant.ModelPlant.trim`); ``trim`` itself otherwise. The input
    before t = 0, which the filter's first step and the IMU reading of t = 0 hold."""
    if not isinstance(params.tilt, PositionServo):
        return trim
    u = np.concatenate([np.asarray(trim.u, dtype=float)[:2], np.asarray(trim.q)[TILT]])
    return dataclasses.replace(trim, u=u)


#: Servo time constants in which the tilt offsets' random walk crosses the band a servo rests
#: in (:func:`tilt_offset_noise`). On the paper square with ``mocap-lab`` on the hardware vehicle
#: (seed 0) 1, 3, 10 and 30 gave the pitch's normalised squared error a mean of 4.2, 2.3, 2.1 and
#: 1.8 and the tilts' 1.15, 1.2, 1.36 and 1.85 (100: 7), rms_xy 0.042-0.044 m throughout: 3 keeps
#: both near their consistent 1 (the servo's stops change as its command reverses, slower than
#: its response).
OFFSET_CROSSING = 3.0


def tilt_offset_noise(params: PlantParameters) -> tuple[float, float]:
    """The actuated filter's tilt input offsets (:mod:`tiltrotor.model.estimation`): their
    random walk's intensity [rad^2/s] and their variance at the start [rad^2], from the servo.

    A position servo rests anywhere within w = 2 deadband + resolution of its command (its
    dead band either side, its encoder's step): the start's offset is uniform over w
    (w^2 / 12), and the offset's walk crosses w in :data:`OFFSET_CROSSING` servo time
    constants 1 / kp (w^2 kp / OFFSET_CROSSING). Torque-driven tilts have none: 0, 0 (the
    filter keeps b at 0)."""
    t = params.tilt
    if not isinstance(t, PositionServo):
        return 0.0, 0.0
    width = 2 * math.radians(t.deadband_deg) + math.radians(t.encoder_resolution_deg)
    kp = t.response.gains()[0]
    return width**2 * kp / OFFSET_CROSSING, width**2 / 12


def model_parameters(params: PlantParameters) -> np.ndarray:
    """The filter's model parameters of the vehicle ``params``: its packed parameters, and on
    a vehicle with actuator dynamics its packed actuators after them (the actuated filter,
    :mod:`tiltrotor.model.estimation`)."""
    p = pack_parameters(params)
    return p if params.ideal_actuators else np.concatenate([p, pack_actuators(params)])


class ExtendedKalmanFilter:
    """The EKF over the plant state, the IMU biases and a force on the vehicle (module
    docstring); on a vehicle with actuator dynamics (rotor lag, position servos) it predicts
    with the actuated plant model and estimates the rotor thrusts too
    (:mod:`tiltrotor.model.estimation`), starting from the trim's thrusts.

    Parameters
    ----------
    config : EstimatorConfig
        The scenario's ``[estimator]`` table (tuning).
    rows : tuple
        The run's sensors (for the kinds it logs and the buffer's depth).
    params : PlantParameters
        The model it predicts with (the controller's nominal vehicle).
    Ts : float
        The inner period [s].
    """

    def __init__(self, config: EstimatorConfig, rows, params: PlantParameters, Ts: float):
        self.config, self.Ts = config, Ts
        self.params = params
        self.actuated = not params.ideal_actuators
        self.ne = augmented_size(self.actuated)
        # the actuated model's servo and rotor modes are too fast for one covariance
        # prediction over several steps (the hardware vehicle on mocap-lab with 3: IMU readings
        # rejected in the first second): every step
        self.covariance_steps = 1 if self.actuated else config.covariance_steps
        self.p = model_parameters(params)
        self.kinds = measured_kinds(rows)
        functions = _functions(config.substeps, self.actuated)
        self._predict = functions["tr_ekf_predict"]
        self._predict_mean = functions["tr_ekf_predict_mean"]
        self._nees = functions["tr_ekf_nees"]
        self._updates = {k: functions[f"tr_ekf_update_{k}"] for k in self.kinds}
        self._gates = {
            k: chi2_quantile(config.gate_probability, MEASUREMENTS[k].size) for k in self.kinds
        }
        delays = [getattr(r, "delay_ms", 0.0) * 1e-3 for r in rows]
        self.depth = math.ceil(max(delays, default=0.0) / Ts) + 3
        c = config
        q = np.full(self.ne, c.angle_noise**2)
        q[VELOCITY] = c.velocity_noise**2
        q[ATTITUDE_RATE] = c.rate_noise**2
        q[TILT_RATE] = c.tilt_rate_noise**2
        q[LOAD_RATE] = c.load_rate_noise**2
        imu = next((r for r in rows if r.type == "imu"), None)
        if imu is not None:  # its bias walks as its table says
            q[GYRO_BIAS], q[ACCEL_BIAS] = imu.gyro_bias_walk**2, imu.accel_bias_walk**2
        q[FORCE] = c.force_noise**2
        q[ROTOR] = c.thrust_noise**2  # empty on the paper's vehicle
        q[TILT_OFFSET], offset0 = tilt_offset_noise(params)
        self.q = q
        p0 = np.full(self.ne, c.initial_angle**2)
        p0[POSITION], p0[PSI] = c.initial_position**2, c.initial_yaw**2
        p0[DQ_SLICE] = c.initial_rate**2
        p0[LOAD], p0[LOAD_RATE] = c.initial_load**2, c.initial_load_rate**2
        p0[GYRO_BIAS], p0[ACCEL_BIAS] = c.initial_gyro_bias**2, c.initial_accel_bias**2
        p0[FORCE] = c.initial_force**2
        p0[ROTOR] = c.initial_thrust**2
        p0[TILT_OFFSET] = offset0
        self.P0 = np.diag(p0)
        self._buffer: list[_Step] = []
        self._k = 0
        self._counts: dict[str, int] = {}
        self._last_good: dict[str, float] = {}

    def logs(self) -> dict[str, tuple]:
        """The per-sample logs it fills (name -> the shape of one sample; ``info`` carries
        them each step): of the augmented state the entries of the paper's vehicle
        (:data:`~tiltrotor.model.estimation.NE`; not the actuated filter's rotor thrusts), and
        ``nees_state``, which the loop fills from :meth:`nees` (the true state is its)."""
        out = {"estimate_variance": (NE,), "estimate_extra": (NE - NX,), "nees_state": ()}
        for k in self.kinds:
            out[f"innovation_{k}"] = (MEASUREMENTS[k].size,)
            out[f"nis_{k}"] = ()
        return out

    def counters(self) -> dict[str, int]:
        """Readings accepted, rejected and (those that can) resetting per kind, and those too
        old for the buffer."""
        return dict(self._counts)

    def _start(self, trim) -> np.ndarray:
        """The augmented state at the trim (NE,): its state, no bias or force, and the
        actuated filter's rotor thrusts at the trim's thrust commands."""
        x = np.zeros(self.ne)
        x[:NX] = np.asarray(trim.x, dtype=float)
        if self.actuated:  # u's first entries: the thrust commands, the thrusts at rest
            x[ROTOR] = np.asarray(trim.u, dtype=float)[: x[ROTOR].size]
        return x

    def reset(self, trim) -> None:
        x = self._start(trim)
        u = np.asarray(trim_input(self.params, trim).u, dtype=float).copy()
        self._buffer = [_Step((x, self.P0.copy(), None), u)]  # J: at the launch point
        self._k = 0
        self._counts = {
            f"estimator_{w}_{k}": 0 for k in self.kinds for w in ("accepted", "rejected")
        }
        self._counts.update({f"estimator_reset_{k}": 0 for k in self.kinds if resettable(k)})
        self._counts["estimator_too_old"] = 0
        self._last_good = {k: 0.0 for k in self.kinds}  # the timeout counts from the start

    def compiled_form(self, trim) -> dict:
        """What the compiled loop's filter (:class:`tiltrotor.native.ekf.CompiledEstimator`)
        starts from after ``reset(trim)``: the buffer's depth, the period, the substeps, the
        noise, the covariance's steps, the gates by kind, whether it is the actuated filter, the model's parameters and
        the start's state, covariance and input."""
        x = self._start(trim)
        return {
            "depth": self.depth,
            "actuated": self.actuated,
            "Ts": self.Ts,
            "substeps": self.config.substeps,
            "covariance_steps": self.covariance_steps,
            "q": self.q,
            "gate": dict(self._gates),
            "reset_timeout": self.config.reset_timeout,
            "nees_every": self.config.nees_every,
            "p": self.p,
            "x": x,
            "P": self.P0,
            "u": np.asarray(trim_input(self.params, trim).u, dtype=float),
        }

    def step(self, t: float, y: dict, u: np.ndarray) -> tuple[np.ndarray, dict]:
        """The estimate at t = k Ts (20,) and ``info`` (its logs), from the readings arrived
        by t and the input u applied over the period before."""
        k = self._k
        if k == 0 and "state" in y:  # the launch point (module docstring)
            launch = np.asarray(y["state"], dtype=float)
            self._buffer[0].prior[0][POSITION] = launch[POSITION]
            self._buffer[0].prior[0][PSI] = launch[PSI]
        if k == 0:  # the acceleration's Jacobian at the start: the prediction over no time
            x0, P0, _ = self._buffer[0].prior
            J = self._predict(x0, P0, self._buffer[0].u_before, self.p, 0.0, self.q, 0.0)[2]
            self._buffer[0].prior = (x0, P0, np.asarray(J, dtype=float))
        if k > 0:
            self._buffer.append(_Step(None, np.asarray(u, dtype=float).copy()))
            if len(self._buffer) > self.depth:
                self._buffer.pop(0)
        first = k - len(self._buffer) + 1  # the step of buffer[0]
        start = k
        for r in y.get("readings", ()):
            j = int(fused_step(r.time, self.Ts))
            if j < first:
                self._counts["estimator_too_old"] += 1
                continue
            self._buffer[j - first].readings.append([r, None])
            start = min(start, j)
        info = {name: np.full(shape, np.nan) for name, shape in self.logs().items()}
        for s in range(start, k + 1):
            self._run(s - first, s, info)
        self._k += 1
        x, P, _ = self._buffer[-1].post
        info["estimate_variance"] = np.diag(P)[:NE].copy()
        info["estimate_extra"] = x[NX:NE].copy()
        return x[:NX].copy(), info

    def posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """The newest estimate of the augmented state (NE,) and its covariance (NE, NE), after
        the last step's updates (copies)."""
        x, P, _ = self._buffer[-1].post
        return x.copy(), P.copy()

    def nees(self, x: np.ndarray) -> float:
        """The normalised estimation error squared of the newest estimate against the true
        state x (20,), at the steps ``nees_every`` apart from the first (NaN between them) (:func:`tiltrotor.model.estimation.nees_function`, the compiled loop's
        ``tr_ekf_nees``): for the simulation, which knows x; the filter itself never does."""
        if (self._k - 1) % self.config.nees_every:  # sampled every nees_every steps
            return math.nan
        xe, P, _ = self._buffer[-1].post
        return float(np.asarray(self._nees(xe, P, np.asarray(x, dtype=float)[:NX])).ravel()[0])

    def _prior(self, before: _Step, entry: _Step) -> None:
        """entry's prior from the step before: its state predicted one step, its covariance
        and J too once the steps it owes reach its ``covariance_steps`` (through the transition over
        all of them), else carried by the kinematics alone with one more step owed (module
        docstring)."""
        x, P, J = before.post
        h, lag = self.Ts / self.config.substeps, before.lag + 1
        if lag < self.covariance_steps:
            xn, Pn = self._predict_mean(x, P, entry.u_before, self.p, h, self.q)
            entry.prior = (np.asarray(xn, dtype=float), np.asarray(Pn, dtype=float), J)
            entry.lag = lag
            return
        out = self._predict(x, P, entry.u_before, self.p, h, self.q, lag * self.Ts)
        entry.prior = tuple(np.asarray(a, dtype=float) for a in out)
        entry.lag = 0

    def _run(self, i: int, s: int, info: dict) -> None:
        """Buffer entry i (step s): predicted from the one before (unless it is the oldest,
        whose prior is kept), then each of its readings fused in time order."""
        entry = self._buffer[i]
        if i > 0:  # the step before may have changed: predict again
            self._prior(self._buffer[i - 1], entry)
        x, P, J = entry.prior
        entry.readings.sort(key=lambda item: (item[0].time, item[0].kind == "imu"))
        for item in entry.readings:
            r, decided = item
            if decided == REJECTED:
                continue
            xn, Pn, nu, nis = self._updates[r.kind](
                x, P, r.value, r.variance, entry.u_before, self.p, r.time - s * self.Ts, J
            )
            if decided is None:
                nis = float(np.asarray(nis).ravel()[0])
                item[1] = decided = self._decide(r, nis)  # kept for the re-runs
                info[f"innovation_{r.kind}"] = np.asarray(nu, dtype=float).ravel()
                info[f"nis_{r.kind}"] = nis
                if decided == REJECTED:
                    continue
            if decided == RESET:
                x, P = reset_state(x, P, r.kind, nu, r.variance)
            else:
                x, P = np.asarray(xn, dtype=float).ravel(), np.asarray(Pn, dtype=float)
        entry.post = (x, P, J)

    def _decide(self, r, nis: float) -> int:
        """A reading's decision on its first fusion (module docstring: the gate, and the reset
        after ``reset_timeout`` without a reading of its kind fused), counted."""
        if nis <= self._gates[r.kind]:
            decided = ACCEPTED
        elif resettable(r.kind) and r.time - self._last_good[r.kind] >= self.config.reset_timeout:
            decided = RESET
        else:
            decided = REJECTED
        if decided != REJECTED:
            self._last_good[r.kind] = r.time
        self._counts[f"estimator_{_WORDS[decided]}_{r.kind}"] += 1
        return decided
