"""Where things plug in: references, disturbances, controllers, outer loops and plants.

Each interface is a :class:`typing.Protocol` (duck typing: any object with these members fits)
with a conformance checker in the spirit of Gymnasium's ``check_env``: it calls the object the
way the simulator will and raises :class:`ConformanceError` listing every problem (shapes,
finiteness, smoothness, identical output on repeat). The built-ins use the same interfaces.
"""

from __future__ import annotations

import weakref
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .model.layout import (
    GAMMA_2,
    NQ,
    NU,
    NX,
    PLANAR,
    PLANAR_ORDERS,
    POSITION,
    PSI,
    REF_PLANAR,
    REF_POSITION,
    REF_PSI,
    REF_ROW_NAMES,
    REF_SHAPE,
    THRUST,
    Z,
    rate,
)

__all__ = [
    "Reference",
    "Disturbance",
    "Controller",
    "OuterLoop",
    "Estimator",
    "Plant",
    "ConformanceError",
    "PluginFault",
    "reference_value",
    "first_bad_reference",
    "force_value",
    "controller_output",
    "outer_output",
    "estimator_output",
    "plant_state",
    "plant_saturation",
    "check_reference",
    "check_disturbance",
    "check_controller",
    "check_controller_once",
    "check_outer_loop",
    "check_estimator",
    "check_plant",
]


class ConformanceError(ValueError):
    """A plug-in does not follow its interface; the message lists every problem found."""


class PluginFault(ConformanceError):
    """A plug-in returned, in flight, what its protocol forbids (a non-finite value, a wrong
    shape or type). One line naming the component, the time, what it returned and what the
    protocol expects; the closed loop stops cleanly on it and keeps the run until then.

    Attributes
    ----------
    component : str
        ``"reference"``, ``"disturbance[i].force"``, ``"controller.step"``, ...
    t : float
        The time of the call [s].
    """

    def __init__(self, component: str, t: float, what: str, expected: str):
        self.component, self.t = component, float(t)
        super().__init__(f"{component} at t = {t:.3f} s returned {what}; {expected}")


#: What each in-flight call must return (quoted in :class:`PluginFault`).
_EXPECT_REFERENCE = f"the Reference protocol expects a finite {REF_SHAPE} array"
_EXPECT_FORCE = "the Disturbance protocol expects a finite (3,) array [N]"
_EXPECT_CONTROLLER = (
    f"the Controller protocol expects (u, info): u a finite ({NU},) array [N, N, N m, N m] and "
    "info a dict"
)


def _shown(value: Any) -> str:
    """A short description of what a plug-in returned, for a one-line message."""
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} ({value.dtype})"
    text = repr(value)
    return f"{text[:60]}{'...' if len(text) > 60 else ''} ({type(value).__name__})"


def _as_array(
    value: Any,
    component: str,
    t: float,
    shape: tuple,
    expected: str,
    label: str = "",
    finite: bool = True,
) -> np.ndarray:
    """``value`` as a float array of ``shape``, finite unless ``finite`` is False; else
    :class:`PluginFault` (``label`` names the returned item, e.g. ``"u "``)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PluginFault(component, t, f"{label}{_shown(value)}", expected) from None
    if arr.shape != shape:
        sequence = isinstance(value, np.ndarray | list | tuple)
        what = f"of shape {arr.shape}" if sequence else _shown(value)
        raise PluginFault(component, t, f"{label}{what}", expected)
    if finite and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        where = (
            f" in row {REF_ROW_NAMES[bad[0]]}"
            if shape == REF_SHAPE
            else f" at index {int(bad[-1])}"
        )
        value = arr[tuple(bad)]
        raise PluginFault(component, t, f"{label}a non-finite value ({value}){where}", expected)
    return arr


def reference_value(ref: Any, t: float, finite: bool = True) -> np.ndarray:
    """``ref(t)`` checked as the loop uses it: a finite (4, 5) float array, else
    :class:`PluginFault` naming the row (``finite=False``: the shape and type only, for
    analyses that sample a reference before its flight and leave NaN to the flight)."""
    return _as_array(ref(t), "reference", t, REF_SHAPE, _EXPECT_REFERENCE, finite=finite)


def first_bad_reference(values: np.ndarray, ts: np.ndarray) -> tuple[int, PluginFault] | None:
    """The index and the fault of the first non-finite sample of a block of reference values
    (n, 4, 5) at the times ``ts`` (n,) [s], or None when every sample is finite (the compiled
    loop checks each block it samples ahead)."""
    bad = ~np.isfinite(values).reshape(len(ts), -1).all(axis=1)
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    try:
        _as_array(values[i], "reference", float(ts[i]), REF_SHAPE, _EXPECT_REFERENCE)
    except PluginFault as exc:
        return i, exc
    raise AssertionError("internal: a non-finite sample passed the check")  # pragma: no cover


def force_value(value: Any, component: str, t: float) -> np.ndarray:
    """A disturbance's force checked: a finite (3,) float array, else :class:`PluginFault`."""
    return _as_array(value, component, t, (3,), _EXPECT_FORCE)


def _array_and(
    out: Any, component: str, t: float, shape: tuple, names: tuple[str, str], second, expected: str
) -> tuple[np.ndarray, Any]:
    """A ``(array, second)`` pair checked: a 2-tuple, its second item of type ``second``, its
    first a finite float array of ``shape`` (``names`` label the two in the message)."""
    if not (isinstance(out, tuple) and len(out) == 2):
        what = f"a {len(out)}-tuple" if isinstance(out, tuple) else _shown(out)
        raise PluginFault(component, t, what, expected)
    arr, other = out
    if not isinstance(other, second):
        raise PluginFault(component, t, f"{names[1]} = {_shown(other)}", expected)
    if isinstance(arr, str | bytes):
        raise PluginFault(component, t, f"{names[0]} = {_shown(arr)}", expected)
    return _as_array(arr, component, t, shape, expected, f"{names[0]} "), other


def controller_output(out: Any, t: float) -> tuple[np.ndarray, dict]:
    """A controller's ``step`` output checked against its protocol: ``(u, info)`` with u a
    finite (4,) array and info a dict; else :class:`PluginFault` saying what it returned."""
    return _array_and(out, "controller.step", t, (NU,), ("u", "info"), dict, _EXPECT_CONTROLLER)


@runtime_checkable
class Reference(Protocol):
    """A flight reference.

    ``ref(t)`` returns an array (4, 5): rows x, y, z [m] and psi [rad]; columns the value and its
    first four time derivatives (the inner loop feeds the fourth forward, so they must be
    consistent and continuous). ``duration`` [s] is how long it moves (it may be held after).
    """

    duration: float

    def __call__(self, t: float) -> np.ndarray: ...


@runtime_checkable
class Disturbance(Protocol):
    """An external force. ``force(t, x)`` -> (3,): the inertial force on the vehicle [N] at time
    t [s] in state x (20,). A disturbance may also act on the load through an optional
    ``load_force(t, x)`` -> (3,) [N]."""

    def force(self, t: float, x: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Controller(Protocol):
    """A whole flight controller. ``reset(trim)`` before a run (``trim`` has ``q``, ``u``, ``x``);
    ``step(t, x, reference)`` every inner period with the state (20,) and ``reference(t)``
    (4, 5), returning the input u (4,) [N, N, N m, N m] and a dict ``info`` of what to log."""

    def reset(self, trim: Any) -> None: ...

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, dict]: ...


@runtime_checkable
class Estimator(Protocol):
    """What turns the measurements into the state the controller reads. ``reset(trim)`` before
    a run; ``step(t, y, u)`` every inner period with the measurements ``y`` (a dict:
    ``y["state"]``, the measured state (20,): the true state through the scenario's sensor
    chain, noise and delay; with ``[[sensor]]`` rows also ``y["readings"]``, the sensors'
    readings arrived since the step before, :class:`tiltrotor.sim.instruments.Reading`) and
    the input u (4,) applied over the period before (the trim's at
    the first step); returns the estimate x_hat (20,) in the plant's state layout and a dict
    ``info`` (logged as the run's ``x_estimate``)."""

    def reset(self, trim: Any) -> None: ...

    def step(self, t: float, y: dict, u: np.ndarray) -> tuple[np.ndarray, dict]: ...


@runtime_checkable
class OuterLoop(Protocol):
    """The outer loop of the cascade. ``step(x, planar_reference, u)`` every outer period with
    the state (20,), the planar reference (2, 3) (x and y rows: value, velocity, acceleration) and
    the input being applied (4,); returns the attitude command [phi_d, theta_d] (2,) [rad] and
    ``info``."""

    def reset(self) -> None: ...

    def step(
        self, x: np.ndarray, planar_reference: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, dict]: ...


def _times(duration: float, n: int = 41) -> np.ndarray:
    return np.linspace(0.0, max(float(duration), 1.0), n)


def time_derivative(ref, t: float, h: float = 5e-4) -> np.ndarray:
    """d/dt ref(t) by Richardson-extrapolated central differences (error O(h^4))."""

    def central(step):
        return (np.asarray(ref(t + step)) - np.asarray(ref(t - step))) / (2 * step)

    return (4 * central(h / 2) - central(h)) / 3


_EXPECT_OUTER = (
    "the OuterLoop protocol expects (command, info): command a finite (2,) array [rad] and "
    "info a dict"
)
_EXPECT_PLANT_STEP = f"the Plant protocol expects the state after T: a ({NX},) array"
_EXPECT_ESTIMATOR = (
    f"the Estimator protocol expects (x_hat, info): a finite ({NX},) array and a dict"
)
_EXPECT_SATURATE = (
    f"the Plant protocol expects (u_applied, saturated): a finite ({NU},) array and a bool"
)


def outer_output(out: Any, t: float) -> tuple[np.ndarray, dict]:
    """An outer loop's ``step`` output checked against its protocol (see
    :func:`controller_output`)."""
    names = ("command", "info")
    return _array_and(out, "outer_loop.step", t, (2,), names, dict, _EXPECT_OUTER)


def plant_state(value: Any, t: float, n: int = NX) -> np.ndarray:
    """A plant's ``step`` output: a (n,) float array, the (20,) rigid-body state followed by
    the plant's actuator states if it has any (a non-finite state is the flight's divergence,
    reported by the safety monitor, not the protocol's), else :class:`PluginFault`."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PluginFault("plant.step", t, _shown(value), _EXPECT_PLANT_STEP) from None
    if arr.shape != (n,):
        expect = _EXPECT_PLANT_STEP if n == NX else f"the ({NX} + {n - NX},) state it was given"
        raise PluginFault("plant.step", t, f"of shape {arr.shape}", expect)
    return arr


def plant_saturation(out: Any, t: float) -> tuple[np.ndarray, bool]:
    """A plant's ``saturate`` output checked: (finite (4,) array, bool)."""
    names, kinds = ("u_applied", "saturated"), bool | np.bool_
    u, sat = _array_and(out, "plant.saturate", t, (NU,), names, kinds, _EXPECT_SATURATE)
    return u, bool(sat)


def check_reference(ref: Any, times=None, rtol: float = 1e-3, max_duration: float = np.inf) -> None:
    """Check a :class:`Reference`: callable; ``duration`` a finite number in [0,
    ``max_duration``] [s]; ``ref(t)`` of shape (4, 5) and finite; the same output on repeat; and
    each derivative column equal to the time derivative of the previous one
    (Richardson-extrapolated central differences, within ``rtol`` of the row's largest
    derivative). Raises :class:`ConformanceError` listing the problems."""
    problems: list[str] = []
    if not callable(ref):
        raise ConformanceError(
            f"reference: {_shown(ref)} is not a Reference: not callable as ref(t) (a Reference "
            "has duration [s] and __call__(t) -> (4, 5) array)"
        )
    dur = getattr(ref, "duration", None)
    if isinstance(dur, bool) or not isinstance(dur, int | float) or not np.isfinite(dur) or dur < 0:
        raise ConformanceError(f"reference: duration must be a finite number >= 0, got {dur!r}")
    if dur > max_duration:
        raise ConformanceError(
            f"reference.duration: {dur:g} s is longer than the longest run ({max_duration:g} s)"
        )
    times = _times(dur) if times is None else np.asarray(times, dtype=float)
    values, errors = [], []
    for t in times:
        r = np.asarray(ref(float(t)))
        if r.shape != REF_SHAPE:
            raise ConformanceError(f"reference({t:g}): shape {r.shape}, expected {REF_SHAPE}")
        if not np.isfinite(r).all():
            problems.append(f"reference({t:g}) is not finite")
            continue
        if not np.array_equal(r, np.asarray(ref(float(t)))):
            problems.append(f"reference({t:g}) differs on repeat")
        values.append(r)
        errors.append((t, np.abs(time_derivative(ref, float(t))[:, :4] - r[:, 1:]).max(axis=1)))
    if values:
        # Tolerance relative to each row's largest derivative over the samples: a C4 reference
        # may have a jump in the 5th derivative, which differences see as O(h) errors there.
        scale = np.maximum(np.abs(np.array(values)[:, :, 1:]).max(axis=(0, 2)), 1e-3)
        for t, err in errors:
            for row in np.flatnonzero(err > rtol * scale):
                problems.append(
                    f"reference({t:g}) row {('x', 'y', 'z', 'psi')[row]}: the derivatives are "
                    f"not consistent (|d/dt column k - column k+1| = {err[row]:.3g})"
                )
    if problems:
        raise ConformanceError("; ".join(problems[:10]))


def check_disturbance(dist: Any, x: np.ndarray, times=None) -> None:
    """Check a :class:`Disturbance`: ``force(t, x)`` (and ``load_force`` if present) of shape
    (3,), finite, and the same on repeat. Raises :class:`ConformanceError`."""
    problems: list[str] = []
    times = _times(20.0) if times is None else times
    for name in ("force", "load_force"):
        fn = getattr(dist, name, None)
        if not callable(fn):
            if name == "force":
                raise ConformanceError("disturbance: no force(t, x) method")
            continue
        for t in times:
            f = np.asarray(fn(float(t), x))
            if f.shape != (3,):
                raise ConformanceError(f"disturbance.{name}({t:g}): shape {f.shape}, expected (3,)")
            if not np.isfinite(f).all():
                problems.append(f"disturbance.{name}({t:g}) is not finite")
            elif not np.array_equal(f, np.asarray(fn(float(t), x))):
                problems.append(f"disturbance.{name}({t:g}) differs on repeat")
    if problems:
        raise ConformanceError("; ".join(problems[:10]))


def _check_step_output(name: str, out, size: int) -> list[str]:
    problems = []
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        return [f"{name}: must return (array, info dict)"]
    arr = np.asarray(out[0])
    if arr.shape != (size,):
        problems.append(f"{name}: output shape {arr.shape}, expected ({size},)")
    elif not np.isfinite(arr).all():
        problems.append(f"{name}: output not finite")
    return problems


def _require_methods(name: str, obj: Any, methods: tuple[str, ...]) -> None:
    missing = [m for m in methods if not callable(getattr(obj, m, None))]
    if missing:
        raise ConformanceError(
            f"{name} ({type(obj).__name__}): no method {', '.join(m + '()' for m in missing)}"
        )


def _check_repeatable(name: str, reset, step, size: int, steps: int) -> None:
    """Run ``reset()`` then ``step(k)`` for k < steps twice: every output a finite (size,) array
    with an info dict, and the second run identical to the first."""

    def run() -> list[np.ndarray]:
        reset()
        outs = []
        for k in range(steps):
            out = step(k)
            problems = _check_step_output(f"{name}.step (step {k})", out, size)
            if problems:
                raise ConformanceError("; ".join(problems))
            outs.append(np.array(out[0], dtype=float))
        return outs

    first, second = run(), run()
    if any(not np.array_equal(a, b) for a, b in zip(first, second, strict=True)):
        raise ConformanceError(f"{name}: a second reset does not give the same outputs")


def check_controller(
    controller: Any,
    trim: Any,
    reference: np.ndarray | None = None,
    steps: int = 12,
    dt: float | None = None,
) -> None:
    """Check a :class:`Controller`: after ``reset(trim)``, ``step(t, x, reference)`` returns a
    finite input (4,) and a dict, for ``steps`` steps of ``dt`` [s] at the trim (default: the
    shipped controller's inner period); a second reset gives the same outputs again. Raises
    :class:`ConformanceError`."""
    dt = _inner_period() if dt is None else dt
    _require_methods("controller", controller, ("reset", "step"))
    ref = np.zeros(REF_SHAPE) if reference is None else np.asarray(reference, dtype=float)
    if reference is None:
        ref[REF_POSITION, 0] = trim.q[POSITION]
        ref[REF_PSI, 0] = trim.q[PSI]
    _check_repeatable(
        "controller",
        lambda: controller.reset(trim),
        lambda k: controller.step(k * dt, trim.x, ref),
        NU,
        steps,
    )


#: The controllers :func:`check_controller` passed in this process, with the (trim state,
#: inner period) of the check: a campaign's worker flies one controller object in every run.
_CHECKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def check_controller_once(controller, trim, dt: float) -> None:
    """:func:`check_controller` at ``trim`` and ``dt`` [s], unless this object passed it there
    before in this process (what :func:`tiltrotor.sim.closed_loop.run_closed_loop` calls: 24
    steps of the cascade in Python, ~20 ms a run). A controller that cannot be weakly
    referenced or hashed is checked every time."""
    key = (np.asarray(trim.x, dtype=float).tobytes(), float(dt))
    try:
        if _CHECKED.get(controller) == key:
            return
    except TypeError:
        check_controller(controller, trim, dt=dt)
        return
    check_controller(controller, trim, dt=dt)
    _CHECKED[controller] = key


def estimator_output(out: Any, t: float) -> tuple[np.ndarray, dict]:
    """An estimator's ``step`` output checked in flight: (finite (20,) array, dict)."""
    return _array_and(out, "estimator.step", t, (NX,), ("x_hat", "info"), dict, _EXPECT_ESTIMATOR)


def check_estimator(
    estimator: Any, trim: Any = None, steps: int = 12, dt: float | None = None
) -> None:
    """Check an :class:`Estimator` the way the closed loop calls it: after ``reset(trim)``,
    ``step(t, {"state": trim.x}, trim.u)`` returns a finite estimate (20,) and a dict for
    ``steps`` steps of ``dt`` [s] (default: the shipped inner period), the same after a second
    reset; and measuring the hover trim at rest, the estimate stays at it (within 1e-6 of each
    entry's scale, which catches a permuted state layout). ``trim``: the paper vehicle's hover
    trim by default. Raises :class:`ConformanceError`."""
    dt = _inner_period() if dt is None else dt
    _require_methods("estimator", estimator, ("reset", "step"))
    if trim is None:
        from .model.plant import load_plant

        trim = load_plant().trim()
    x = np.asarray(trim.x, dtype=float)
    outs = []

    def step(k):
        out = estimator.step(k * dt, {"state": x.copy()}, np.asarray(trim.u, dtype=float).copy())
        outs.append(out)
        return out

    _check_repeatable("estimator", lambda: estimator.reset(trim), step, NX, steps)
    last = np.asarray(outs[-1][0], dtype=float)
    scale = np.maximum(np.abs(x), 1.0)
    off = np.abs(last - x) / scale
    if off.max() > 1e-6:
        i = int(np.argmax(off))
        raise ConformanceError(
            f"estimator: measuring the hover trim at rest, the estimate leaves it (entry {i} of "
            f"the state is {last[i]:.6g}, the trim's {x[i]:.6g}): a permuted state layout?"
        )


def check_outer_loop(outer: Any, trim: Any, steps: int = 4) -> None:
    """Check an :class:`OuterLoop`: after ``reset()``, ``step(x, planar_reference, u)`` returns a
    finite attitude command (2,) and a dict at the trim, the same after a second reset."""
    _require_methods("outer loop", outer, ("reset", "step"))
    planar = np.zeros((REF_PLANAR.stop - REF_PLANAR.start, PLANAR_ORDERS))
    planar[:, 0] = trim.q[PLANAR]
    _check_repeatable(
        "outer loop", outer.reset, lambda k: outer.step(trim.x, planar, trim.u), 2, steps
    )


@runtime_checkable
class Plant(Protocol):
    """A simulated vehicle that :func:`~tiltrotor.sim.closed_loop.run_closed_loop` flies through
    ``plant=`` (our model behind it is :class:`tiltrotor.sim.harness.ModelPlant`, MuJoCo's
    :class:`tiltrotor.sim.mujoco_plant.MujocoPlant`).

    State layout: x = [q, dq] (20,) with q = [x, y, z, phi, theta, psi, alpha_R, alpha_L,
    gamma_1, gamma_2] [m, rad] (:data:`tiltrotor.model.Q_NAMES`: ZYX Euler angles of the body,
    servo tilts, load angles R_C4^B = Ry(gamma_2) Rx(gamma_1)) and dq its time derivative.
    Input u = [f_R, f_L, tau_alpha_R, tau_alpha_L] [N, N, N m, N m] (with position servos the
    commanded tilt angles [rad] instead of the torques).

    A plant with actuator dynamics that have states of their own (a rotor lag) lists them in
    ``actuator_states`` (a tuple of (name, unit)); its ``step`` then takes and returns the
    (20 + n,) state, those n after the rigid-body 20, and ``actuator_trim(trim)`` gives their
    values at the hover trim (n,). The closed loop measures only the first 20.

    ``trim()`` returns the hover equilibrium (attributes ``q`` (10,), ``u`` (4,), ``x`` (20,));
    ``step(x, u, d, d_load, T)`` the state after T seconds [s] with u and the inertial forces
    on the vehicle d (3,) [N] and on the load d_load (3,) [N] held; ``saturate(u)`` the input
    the actuators deliver and whether a limit was hit, ``(u_applied (4,), bool)``. A plant may
    carry ``params`` (:class:`~tiltrotor.model.params.PlantParameters`): the run's metadata
    then records them as the flown vehicle.
    """

    def trim(self) -> Any: ...

    def step(
        self, x: np.ndarray, u: np.ndarray, d: np.ndarray, d_load: np.ndarray, T: float
    ) -> np.ndarray: ...

    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, bool]: ...


def _inner_period() -> float:
    """The shipped controller's inner period [s] (the checks' default step)."""
    from .control.config import load_controller_config

    return load_controller_config().inner.Ts


def _checked_trim(plant: Any, trim: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """A plant's trim checked: (q, u, x, the problems found); a malformed trim raises."""
    problems: list[str] = []
    try:
        q, u, x = (np.asarray(getattr(trim, k), dtype=float) for k in ("q", "u", "x"))
    except AttributeError as exc:
        raise ConformanceError(f"plant.trim(): needs attributes q, u and x ({exc})") from None
    for name, a, n in (("q", q, NQ), ("u", u, NU), ("x", x, NX)):
        if a.shape != (n,) or not np.isfinite(a).all():
            raise ConformanceError(f"plant.trim().{name}: expected a finite ({n},) array")
    if not np.array_equal(x, np.concatenate([q, np.zeros(NQ)])):
        problems.append("plant.trim().x is not [q, 0]")
    out = plant.saturate(u.copy())
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ConformanceError("plant.saturate(u): must return (u_applied, saturated)")
    ua = np.asarray(out[0], dtype=float)
    if ua.shape != (NU,) or not np.allclose(ua, u, rtol=0, atol=1e-12) or bool(out[1]):
        problems.append("plant.saturate(trim.u) changes the trim input or reports saturation")
    return q, u, x, problems


def check_plant(plant: Any, T: float | None = None, tol: float = 1e-6) -> None:
    """Check a :class:`Plant` the way the closed loop calls it.

    ``trim()`` gives finite q (10,), u (4,) and x = [q, 0] (20,); ``saturate(trim.u)`` returns
    (u (4,), False) with u = trim.u (the trim lies inside the limits); ``step`` returns a finite
    (20,) state, the same on repeat, without changing its argument; the trim is an equilibrium
    (every entry of the state moves less than ``tol`` over one interval T [s]); 1 N more thrust
    on each rotor accelerates the vehicle upwards and a load force along +x swings the load
    towards +x, i.e. gamma_2 negative (catches a permuted state or input layout). Raises :class:`ConformanceError`
    listing the problems.
    """
    T = _inner_period() if T is None else T
    _require_methods("plant", plant, ("trim", "step", "saturate"))
    trim = plant.trim()
    q, u, x, problems = _checked_trim(plant, trim)
    z3 = np.zeros(3)
    n_act = len(getattr(plant, "actuator_states", ()))
    x_act = np.asarray(plant.actuator_trim(trim), dtype=float) if n_act else np.zeros(0)
    if x_act.shape != (n_act,) or not np.isfinite(x_act).all():
        raise ConformanceError(f"plant.actuator_trim(trim): expected a finite ({n_act},) array")

    def step(x0, u0, d=z3, dl=z3):
        arg = np.concatenate([x0, x_act])
        xn = np.asarray(plant.step(arg, u0.copy(), d.copy(), dl.copy(), T), dtype=float)
        if xn.shape != arg.shape:
            raise ConformanceError(
                f"plant.step: output shape {xn.shape}, expected {arg.shape} (its input's)"
            )
        if not np.array_equal(arg, np.concatenate([x0, x_act])):
            problems.append("plant.step changes the state passed to it")
        return xn

    x = np.concatenate([x, x_act])  # compared with whole steps below
    x1 = step(x[:NX], u)
    if not np.isfinite(x1).all():
        raise ConformanceError("plant.step from the trim: state not finite")
    if not np.array_equal(x1, step(x[:NX], u)):
        problems.append("plant.step differs on repeat")
    drift = float(np.abs(x1 - x).max())
    if drift > tol:
        problems.append(
            f"plant.trim() is not an equilibrium of plant.step: the state moves {drift:.3g} "
            f"in {T:g} s (> {tol:g})"
        )
    more = np.zeros(NU)
    more[THRUST] = 1.0  # 1 N more on each rotor
    up = step(x[:NX], u + more)
    if not up[rate(Z)] > x1[rate(Z)]:
        problems.append("plant.step: more thrust does not accelerate the vehicle up (dz)")
    swing = step(x[:NX], u, z3, np.array([1.0, 0.0, 0.0]))
    # the load hangs at R_C4^B [0, 0, -l] = [-l sin(gamma_2), ..]: +x on the load is gamma_2 < 0
    if not swing[rate(GAMMA_2)] < x1[rate(GAMMA_2)]:
        problems.append("plant.step: a load force along +x does not swing gamma_2 negative")
    if problems:
        raise ConformanceError("; ".join(problems))
