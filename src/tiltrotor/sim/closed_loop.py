"""The multi-rate closed loop of Sec. 6: a :class:`~tiltrotor.interfaces.Controller` every T_si
(by default the paper's cascade, whose outer tube MPC runs every T_so), the full nonlinear plant
in between with zero-order hold, the reference and the disturbances of the scenario (or plug-ins),
and the safety monitor.

The controller sees the plant state (state feedback, as in the paper) and uses the nominal
parameters; the plant may use perturbed ones (``scenario.plant``) and enforces its own actuator
limits. The simulator knows nothing of the controller's internals: it logs its ``info``.

The plant is a seam (:class:`tiltrotor.interfaces.Plant`): by default our model
(:class:`~tiltrotor.model.plant.ModelPlant`), MuJoCo with ``[simulation] engine = "mujoco"``, or
any user plant through ``plant=``. A user with a loop of their own takes the pieces from
:mod:`tiltrotor.sim.harness`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from .._config import ConfigError
from ..control.baselines import cascade as default_controller
from ..control.baselines import is_built_in
from ..control.config import ControllerConfig, load_controller_config, vehicle_controller
from ..control.design import ControllerDesign, get_design
from ..control.guards import ControllerInputError
from ..control.outer_log import OuterLog
from ..interfaces import (
    Controller,
    Disturbance,
    Estimator,
    PluginFault,
    Reference,
    check_controller_once,
    check_disturbance,
    check_estimator,
    check_plant,
    check_reference,
    controller_output,
    force_value,
    plant_saturation,
    reference_value,
)
from ..interfaces import Plant as PlantProtocol
from ..model.actuators import pack_actuators
from ..model.dynamics import pack_parameters
from ..model.layout import (
    D_LOAD,
    D_VEHICLE,
    GAMMA_1,
    GAMMA_2,
    LOAD,
    ND,
    NU,
    NX,
    PHI,
    POSE,
    POSITION,
    PSI,
    REF_IN_Q,
    REF_INNER,
    REF_PLANAR,
    REF_POSITION,
    REF_PSI,
    REF_X,
    REF_Y,
    ROLL_PITCH,
    THETA,
    X,
    Y,
    Z,
)
from ..model.params import ParameterError, PlantParameters, PositionServo, load_parameters
from ..model.plant import ModelPlant, Plant, TrimError
from ..model.simulate import SimulationError
from ..native import lowering
from ..scenario.references import MAX_DURATION
from ..scenario.scenario import Scenario, check_polytope, load_scenario
from ..scenario.sensors import delayed_rows
from .compiled_loop import estimator_lowering, fly_compiled, lower_run
from .estimator import LOG_PREFIXES, ExtendedKalmanFilter, trim_input
from .flown import actuator_logs, flown_vehicle, plant_interval, plant_start
from .instruments import SensorSuite
from .measuring import Sensor, measure
from .results import Results
from .sensor_chain import SensorChain
from .status import FlightRecord, RunStatus

__all__ = [
    "run_closed_loop",
    "prepare",
    "initial_state",
    "fly_python",
    "fly_prepared",
    "RunSetup",
    "RunStatus",
    "compensated",
    "IncompleteRun",
    "RunInterrupted",
    "LostControl",
    "RunTimeout",
    "PluginFailed",
    "SafetyMonitor",
    "Sensor",
]


class IncompleteRun(RuntimeError):
    """A run that stopped early; ``results`` holds everything logged until then."""

    def __init__(self, message: str, results: Results):
        super().__init__(message)
        self.results = results


class RunInterrupted(IncompleteRun):
    """Ctrl-C during the run (``results.meta["status"] == "interrupted"``)."""


class LostControl(IncompleteRun):
    """The vehicle left the safe envelope or the state became non-finite (``"diverged"``)."""


class RunTimeout(IncompleteRun):
    """The run exceeded its wall-clock budget (``"timeout"``)."""


class PluginFailed(IncompleteRun):
    """A plug-in returned, in flight, what its protocol forbids (``"plugin_fault"``): the
    message names the component, the time and what it returned
    (:class:`~tiltrotor.interfaces.PluginFault`)."""


def run_closed_loop(
    scenario: Scenario | None = None,
    config: ControllerConfig | None = None,
    params: PlantParameters | None = None,
    *,
    progress: bool = False,
    **options,
) -> Results:
    """Fly the scenario; returns a :class:`~tiltrotor.sim.results.Results` with everything logged.

    :func:`prepare` (with ``scenario``, ``config``, ``params`` and the keyword ``options``:
    ``reference``, ``disturbance``, ``controller``, ``design``, ``timeout``, ``loop``, ``plant``;
    see there), then the loop it chose (:func:`fly_python` or
    :func:`~tiltrotor.sim.compiled_loop.fly_compiled`), with a progress bar if ``progress``.

    Raises
    ------
    LostControl
        The vehicle left the safety envelope (``exc.results`` holds the run until then).
    RunInterrupted
        Ctrl-C (``exc.results`` holds the run until then).
    RunTimeout
        The wall-clock budget ran out (``exc.results`` holds the run until then).
    PluginFailed
        A plug-in returned a non-finite value or a wrong shape or type in flight (one line
        naming it and the time; ``exc.results`` holds the run until then).
    ConfigError
        Bad input (one line naming the field).
    """
    setup = prepare(scenario, config, params, **options)
    bar = None
    if progress:
        from tqdm import tqdm

        what = "closed loop (compiled)" if setup.native is not None else "closed loop"
        bar = tqdm(total=setup.n, unit="step", desc=what, mininterval=0.5)
    try:
        return fly_prepared(setup, bar)
    finally:
        if bar is not None:
            bar.close()


def fly_prepared(setup: RunSetup, bar=None) -> Results:
    """Fly the run :func:`prepare` made (:func:`run_closed_loop` after it; ``setup.native``, the
    compiled loop's cascade, then holds the state it ended in). Raises as that does."""
    if setup.native is not None:
        return _results(setup, fly_compiled(setup.native, setup, bar))
    return _results(setup, fly_python(setup, bar))


@dataclass(kw_only=True)
class RunSetup:
    """Everything a run needs, prepared and validated by :func:`prepare`; both loops fly it.

    ``controller`` is what the Python loop steps (the compiled cascade when a user's plant
    flies a built-in cascade); ``native`` is the compiled closed loop when the run flies it
    (else None); ``flown`` is the vehicle the Python loop steps; ``loop_reason`` says why.
    """

    scenario: Scenario
    config: ControllerConfig
    params: PlantParameters
    plant_params: PlantParameters
    design: ControllerDesign
    plant: Plant  # our model of the flown vehicle (trim, limits, packed parameters)
    sim: object  # its PlantSimulator
    flown: PlantProtocol  # what the Python loop steps (our model, MuJoCo or the user's)
    controller: Controller
    native: object | None
    loop_reason: str
    log: dict
    n: int  # inner steps to fly
    ratio: int  # inner steps per outer step
    Ts: float  # inner period [s]
    reference: Reference
    disturbances: list  # prepared
    sensor: Sensor
    monitor: SafetyMonitor
    x0: np.ndarray  # initial state (20,)
    timeout: float | None
    chain: SensorChain | None = None  # the scenario's [[measurement]] chain, if any
    estimator: Estimator | None = None  # between the measurements and the controller
    instruments: SensorSuite | None = None  # the scenario's [[sensor]] rows, if any


def prepare(
    scenario: Scenario | None = None,
    config: ControllerConfig | None = None,
    params: PlantParameters | None = None,
    *,
    reference: Reference | None = None,
    disturbance: Disturbance | None = None,
    controller: Controller | None = None,
    design: ControllerDesign | None = None,
    timeout: float | None = None,
    loop: str = "auto",
    plant: PlantProtocol | None = None,
    vehicle: PlantParameters | None = None,
    estimator: Estimator | None = None,
) -> RunSetup:
    """Validate the inputs of :func:`run_closed_loop` and prepare its run: the design, the
    controller, the flown vehicle, the initial state, the logs, the random streams and the
    loop that flies it. Raises :class:`~tiltrotor._config.ConfigError` for bad input.

    Parameters
    ----------
    scenario, config, params
        Defaults: the paper scenario, the shipped controller configuration, the paper's vehicle.
    reference : Reference, optional
        Overrides the scenario's ``[trajectory]`` (checked by
        :func:`tiltrotor.interfaces.check_reference` first).
    disturbance : Disturbance, optional
        Replaces the scenario's ``[[disturbance]]`` list (checked by
        :func:`tiltrotor.interfaces.check_disturbance` first); an optional ``load_force``
        acts on the load.
    controller : Controller, optional
        Replaces the paper's cascade (:class:`tiltrotor.control.cascade.CascadeController` on
        the nominal parameters). It sees the plant state (state feedback); its ``info`` is
        logged: ``info["outer"]`` on the outer-step time base (``outer_<key>`` arrays).
    design : ControllerDesign, optional
        A design computed before (default: from the cache).
    timeout : float, optional
        Wall-clock budget of the loop [s]; the run stops with status ``"timeout"`` beyond it
        (checked every step by the Python loop, between chunks of
        :data:`~tiltrotor.sim.compiled_loop.CHUNK_SECONDS` of flight by the compiled one).
    loop : {"auto", "compiled", "python"}
        ``"auto"`` flies the compiled loop (:mod:`tiltrotor.sim.compiled_loop`) when every component
        has a compiled form (the built-in cascade and disturbances) and the Python loop
        otherwise; ``"python"`` forces the Python loop (the reference implementation);
        ``"compiled"`` requires the compiled one. ``results.meta["loop_reason"]`` says why.
    plant : Plant, optional
        The vehicle to fly (:class:`tiltrotor.interfaces.Plant`, checked by
        :func:`tiltrotor.interfaces.check_plant` first) instead of our model or the scenario's
        ``[simulation] engine``. It flies the Python loop, starting at rest at its own
        ``trim()`` attitude (the scenario's engine starts at the design's trim, as our model
        does); with ``loop="auto"`` the built-in cascade runs there compiled
        (:class:`~tiltrotor.native.library.NativeCascade`), with ``loop="python"`` in Python.
        A plant with ``params`` (:class:`~tiltrotor.model.params.PlantParameters`) is recorded
        as the flown vehicle (thrust and torque limits of the metrics included).
    vehicle : PlantParameters, optional
        The flown vehicle's parameters, when they differ from the ``params`` the controller is
        designed on (e.g. actuator dynamics the controller does not know of): our model of
        them flies, in either loop; the scenario's ``[plant]`` factors scale them.
    estimator : Estimator, optional
        Between the measurements and the controller (:class:`tiltrotor.interfaces.Estimator`,
        checked by :func:`tiltrotor.interfaces.check_estimator` first); the controller then
        reads its estimate, logged as ``x_estimate``. The built-in EKF on the scenario's
        sensors flies either loop (:func:`~tiltrotor.sim.compiled_loop.estimator_lowering`),
        any other the Python loop. None: the
        controller reads the measured state (the paper's state feedback).
    """
    scenario = scenario or load_scenario()
    params = params or load_parameters()
    config = config or load_controller_config(vehicle_controller(params))
    reference = _checked_inputs(scenario, config, reference, disturbance, timeout, loop)
    plant_params, model = _flown_model(vehicle or params, scenario)
    _check_tilt_inputs(plant_params, params, controller)
    user_plant, seam = _flown_plant(plant, scenario, plant_params, config, loop)
    if user_plant is not None and isinstance(getattr(user_plant, "params", None), PlantParameters):
        plant_params = user_plant.params
    if design is None:
        design, _ = get_design(params, config)
    trim = design.trim
    Ts_i = config.inner.Ts
    ratio = config.inner_steps_per_outer
    n = int(round(scenario.simulation.duration / Ts_i))
    x = initial_state(plant.trim() if plant is not None else trim, reference, scenario)
    disturbances = list(scenario.disturbance) if disturbance is None else [disturbance]
    # one random stream per entry, by its index: SeedSequence(seed).spawn; then the sensor
    # chain's and the sensors' (spawned children are the same whatever their number)
    streams = np.random.SeedSequence(scenario.simulation.seed).spawn(len(disturbances) + 2)
    sensor_stream = streams.pop()
    sensor = Sensor.for_disturbances(disturbances, streams)
    chain = None
    if scenario.measurement:  # the spare last stream: the disturbances' draws stay as they were
        rng = np.random.default_rng(streams[-1])
        chain = SensorChain(scenario.measurement, n, Ts_i, scenario.simulation.plant_dt, rng)
    told = Sensor.told_delay(scenario, sensor.delay)
    controller, config = _run_controller(controller, config, params, design, told)
    disturbances = [
        d.prepare(plant_params, scenario.simulation.duration, Ts_i, np.random.default_rng(s))
        if hasattr(d, "prepare")
        else d
        for d, s in zip(disturbances, streams, strict=False)
    ]
    instruments, estimator = _sensors_and_estimator(
        scenario, estimator, params, plant_params, n, Ts_i, sensor_stream, sensor.delay
    )
    lowered_estimator = None  # the built-in EKF on the scenario's sensors flies compiled
    if estimator is not None:
        check_estimator(estimator, trim_input(params, trim), dt=Ts_i)
        why = estimator_lowering(estimator, instruments)
        if why and loop == "compiled":
            raise ConfigError(f"loop: 'compiled' impossible here: {why}")
        if why and user_plant is None:  # like a user's plant: the Python loop, the cascade compiled
            seam = f"estimator={type(estimator).__name__}"
        lowered_estimator = None if why else estimator
    python_only = user_plant
    if python_only is None and estimator is not None and lowered_estimator is None:
        python_only = estimator
    controller, native, reason = _choose_loop(
        controller, disturbances, python_only, seam, loop, lowered_estimator
    )
    controller.reset(trim)
    log = _empty_log(n, ratio, Ts_i)
    log["x"][0] = x
    if estimator is not None:
        log["x_estimate"] = np.full((n + 1, NX), np.nan)
        logs = estimator.logs() if callable(getattr(estimator, "logs", None)) else {}
        for name, shape in logs.items():  # one sample's shape each
            log[name] = np.full((n + 1, *shape), np.nan)
    flown = (
        user_plant if user_plant is not None else ModelPlant(model, scenario.simulation.plant_dt)
    )
    actuator_logs(flown, log)
    return RunSetup(
        scenario=scenario,
        config=config,
        params=params,
        plant_params=plant_params,
        design=design,
        plant=model,
        sim=model.simulator(dt=scenario.simulation.plant_dt),
        flown=flown,
        controller=controller,
        native=native,
        loop_reason=reason,
        log=log,
        n=n,
        ratio=ratio,
        Ts=Ts_i,
        reference=reference,
        disturbances=disturbances,
        sensor=sensor,
        monitor=SafetyMonitor(scenario.safety, config.outer.E),
        x0=x.copy(),
        timeout=timeout,
        chain=chain,
        estimator=estimator,
        instruments=instruments,
    )


def _sensors_and_estimator(scenario, estimator, params, plant_params, n, Ts, stream, delay=0):
    """The scenario's sensors (a :class:`~tiltrotor.sim.instruments.SensorSuite` drawing from
    ``stream``, or None) and the estimator the run flies: the user's, else the scenario's
    ``[estimator]`` (an :class:`~tiltrotor.sim.estimator.ExtendedKalmanFilter` on the nominal
    ``params``), else None. A measurement ``delay`` [inner steps] (the ``noise``
    disturbances') delays every sensor's readings: on sensors they are the measurement."""
    rows = scenario.sensors()
    if not rows:
        return None, estimator
    if delay:
        rows = delayed_rows(rows, delay * Ts * 1e3)
    for row in rows:
        if row.type == "imu" and row.rate_hz * Ts < 1.0 - 1e-9:
            raise ConfigError(
                f"sensor: the IMU's rate_hz {row.rate_hz:g} Hz is below the inner rate "
                f"{1 / Ts:g} Hz (each reading is the mean of an inner period's samples)"
            )
    actuators = None if plant_params.ideal_actuators else pack_actuators(plant_params)
    suite = SensorSuite(rows, n, Ts, stream, pack_parameters(plant_params), actuators)
    if estimator is None:
        estimator = ExtendedKalmanFilter(scenario.estimator, rows, params, Ts)
    return suite, estimator


def _checked_inputs(scenario, config, reference, disturbance, timeout, loop) -> Reference:
    """Check the inputs of :func:`prepare` that need no design, in the order the errors are
    reported: the reference (the scenario's if None) and its acceleration polytope, the
    ``timeout``, the ``disturbance`` plug-in, the scenario's timing and the ``loop``.

    Returns
    -------
    Reference
        The reference to fly. Raises :class:`~tiltrotor._config.ConfigError` for bad input.
    """
    if reference is None:  # the scenario's, checked against its limits and the polytope
        reference = scenario.reference(config.outer.accel_max)
    else:
        check_reference(reference, max_duration=MAX_DURATION)
        check_polytope(reference, scenario.simulation.duration, config.outer.accel_max)
    if timeout is not None and not (
        isinstance(timeout, int | float) and not isinstance(timeout, bool) and timeout >= 0
    ):  # 0: the loop stops at its first check
        raise ConfigError(f"timeout: a wall-clock budget [s] >= 0 or None, got {timeout!r}")
    if disturbance is not None:
        check_disturbance(disturbance, np.zeros(NX))
    scenario.check_timing(config.inner.Ts)
    if loop not in ("auto", "compiled", "python"):
        raise ConfigError(f"loop: expected 'auto', 'compiled' or 'python', got {loop!r}")
    return reference


def _check_tilt_inputs(vehicle: PlantParameters, params: PlantParameters, controller) -> None:
    """The built-in cascade commands what its model's tilt servos take (torques for the paper's,
    angles for position servos, :mod:`tiltrotor.control.servo_inner`): the flown vehicle's
    servos must take the same (a user's controller, through ``controller=``, is its own
    judge)."""
    flown, modelled = (isinstance(p.tilt, PositionServo) for p in (vehicle, params))
    if controller is None and flown != modelled:
        kind = {True: "commanded angles ('position')", False: "torques ('torque')"}
        raise ConfigError(
            f"actuators.tilt.type: the flown vehicle's tilt servos take {kind[flown]}; the "
            f"controller's model (params) has servos that take {kind[modelled]}: fly the "
            "vehicle with its own parameters as the controller's model"
        )


def _flown_model(params: PlantParameters, scenario: Scenario) -> tuple[PlantParameters, Plant]:
    """The parameters of the flown vehicle (``params``, the nominal or the run's ``vehicle``,
    scaled by the scenario's ``[plant]`` overrides) and our model of it, which must be able to hover within its own limits.

    Raises :class:`~tiltrotor._config.ConfigError` (``scenario plant overrides: ...``) if the
    overrides are invalid or the vehicle cannot trim.
    """
    try:
        return flown_vehicle(params, scenario.plant)
    except (ParameterError, TrimError) as exc:
        raise ConfigError(f"scenario plant overrides: {exc}") from None


def initial_state(trim, reference: Reference, scenario: Scenario) -> np.ndarray:
    """Where :func:`run_closed_loop` starts a scenario (and a loop of one's own,
    :mod:`tiltrotor.sim.harness`): at rest at the trim attitude (``trim.x`` (20,): the design's
    trim, or a user ``plant``'s own), on ``reference(0)`` in x, y, z [m] and psi [rad] (checked
    as the loop checks it), plus the scenario's ``[initial]`` position [m] and load-angle [rad]
    offsets. Returns x0 (20,)."""
    x = np.array(trim.x, dtype=float)
    r0 = reference_value(reference, 0.0)
    x[POSITION] = r0[REF_POSITION, 0]
    x[PSI] = r0[REF_PSI, 0]
    x[POSITION] += np.array(scenario.initial.position)
    x[LOAD] += np.array(scenario.initial.load_angles)
    return x


def _run_controller(controller, config, params, design, delay: int):
    """The controller the run flies and the configuration it runs with: the paper's cascade
    on the nominal ``params`` (its configuration :func:`compensated` for a sensor ``delay``
    [inner steps]) if ``controller`` is None, else the one given, checked at the design's trim
    unless it is a built-in (:func:`~tiltrotor.control.baselines.is_built_in`).

    Returns
    -------
    (Controller, ControllerConfig)
    """
    if controller is None:
        config = compensated(config, delay)
        controller = default_controller(params, design, config)
    elif not is_built_in(controller):
        check_controller_once(controller, design.trim, config.inner.Ts)
    return controller, config


def _choose_loop(controller, disturbances, python_only, seam: str, loop: str, estimator=None):
    """Which loop flies the run, and why.

    A user's (or MuJoCo) plant, or an estimator (``python_only``, named by ``seam``), flies
    the Python loop, the built-in cascade compiled there when
    ``loop == "auto"`` can lower it; else the compiled closed loop when every component has a
    compiled form and ``loop`` allows it (with the built-in EKF ``estimator`` in it, if given).

    Returns
    -------
    (Controller, native or None, str)
        The controller the Python loop steps, the compiled closed loop (None for the Python
        loop) and the reason (``results.meta["loop_reason"]``). Raises
        :class:`~tiltrotor._config.ConfigError` if ``loop == "compiled"`` is impossible.
    """
    if python_only is not None:
        # the Python loop drives the user's plant; the built-in cascade may still run compiled
        lowered = lowering.lower(controller) if loop == "auto" else None
        if lowered is not None and lowered.native is not None:
            return lowered.native, None, f"{seam} flies the Python loop (the controller compiled)"
        why = "loop = 'python'" if lowered is None else lowered.reason
        return controller, None, f"{seam} flies the Python loop (the controller in Python: {why})"
    if loop == "python":
        return controller, None, "loop = 'python' was asked for"
    lowered = lower_run(controller, disturbances, estimator)
    native = lowered.native
    if native is not None:
        return controller, native, "every component has a compiled form"
    if loop == "compiled":
        raise ConfigError(f"loop: 'compiled' impossible here: {lowered.reason}")
    return controller, None, f"the Python loop: {lowered.reason}"


def _empty_log(n: int, ratio: int, Ts_i: float) -> dict:
    """The run's logs, allocated for ``n`` inner steps of ``Ts_i`` [s] (``n + 1`` samples of
    the state ``x`` (·, 20), input ``u`` (·, 4), disturbances ``d``/``d_load`` (·, 3), references
    ``ref`` (·, 6), saturation flags; per-step timings) and the outer steps, one every ``ratio``
    inner steps. ``x[0]`` is left for the caller."""
    n_out = (n + ratio - 1) // ratio
    return {
        "t": np.arange(n + 1) * Ts_i,
        "x": np.empty((n + 1, NX)),
        "u": np.zeros((n + 1, NU)),
        "d": np.zeros((n + 1, D_VEHICLE.stop - D_VEHICLE.start)),
        "d_load": np.zeros((n + 1, D_LOAD.stop - D_LOAD.start)),
        "ref": np.full((n + 1, POSE.stop), np.nan),  # x, y, z, phi, theta, psi references
        "saturated": np.zeros(n + 1, dtype=bool),
        "t_inner": np.zeros(n),
        "t_plant": np.zeros(n),
        "t_outer_log": np.arange(n_out) * Ts_i * ratio,
        "t_outer": np.zeros(n_out),
    }


def compensated(config: ControllerConfig, delay: int) -> ControllerConfig:
    """The configuration the built-in cascade flies with a sensor ``delay`` inner steps old:
    the sensor reports how old its measurement is (a timestamp), and the cascade compensates
    that delay unless the configuration fixes its own (``[inner] predict_steps``, issue 20)."""
    inner = config.inner
    if inner.predict_measured_delay and not inner.predict_steps and delay:
        inner = dataclasses.replace(inner, predict_steps=int(delay))
        return dataclasses.replace(config, inner=inner)
    return config


def _flown_plant(plant, scenario, plant_params, config, loop):
    """The vehicle the Python loop flies instead of our model (a user's plant or the
    scenario's MuJoCo engine, checked), or None; and how the run names it."""
    if plant is None and scenario.simulation.engine == "mujoco":
        from .mujoco_plant import MujocoPlant

        seam = "simulation.engine = 'mujoco'"
        try:
            plant = MujocoPlant(plant_params, dt=scenario.simulation.plant_dt)
        except (ImportError, ValueError) as exc:
            raise ConfigError(f"{seam}: {exc}") from None
    elif plant is None:
        return None, ""
    else:
        seam = f"plant={type(plant).__name__}"
    check_plant(plant, T=config.inner.Ts)
    if loop == "compiled":
        raise ConfigError(
            f"loop: 'compiled' flies our own model; {seam} flies the Python loop "
            "(loop='auto' or 'python')"
        )
    return plant, seam


def fly_python(setup: RunSetup, bar=None) -> FlightRecord:
    """Fly the run of ``setup`` with the Python loop (the reference implementation), writing
    into ``setup.log``."""
    log, n, ratio, Ts_i = setup.log, setup.n, setup.ratio, setup.Ts
    controller, flown, sensor = setup.controller, setup.flown, setup.sensor
    reference, disturbances, monitor = setup.reference, setup.disturbances, setup.monitor
    u = trim_input(setup.params, setup.design.trim).u.copy()  # as the actuators take it
    x = plant_start(flown, setup.x0)  # the rigid-body state, then any actuator states
    actuated = "effort" in log
    chain, estimator = setup.chain, setup.estimator
    if chain is not None:
        chain.reset(setup.x0)
    if estimator is not None:
        estimator.reset(setup.design.trim)
    if setup.instruments is not None:
        setup.instruments.reset(setup.x0)
    outer_log = OuterLog(log["t_outer"].size)
    z3 = np.zeros(3)
    flown.step(x.copy(), u, z3, z3, Ts_i)  # load the compiled plant before timing the run
    wall0 = time.perf_counter()
    t_logging = 0.0
    plant_saturated = 0
    deadline = math.inf if setup.timeout is None else wall0 + setup.timeout
    status, message, n_done = RunStatus.COMPLETED, "", n
    k = 0
    try:
        for k in range(n):
            t = k * Ts_i
            r_t = reference_value(reference, t)
            t0 = time.perf_counter()
            seen = measure(k, t, x, u, chain, sensor, estimator, log, setup.instruments)
            u_cmd, info = controller_output(controller.step(t, seen, r_t), t)
            u, plant_sat = plant_saturation(flown.saturate(u_cmd), t)
            plant_saturated += plant_sat
            t1 = time.perf_counter()
            d = np.zeros(ND)  # on the vehicle, on the load
            for i, dist in enumerate(disturbances):
                d[D_VEHICLE] += force_value(dist.force(t, x[:NX]), f"disturbance[{i}].force", t)
                if hasattr(dist, "load_force"):
                    f_load = dist.load_force(t, x[:NX])
                    d[D_LOAD] += force_value(f_load, f"disturbance[{i}].load_force", t)
            x, effort = plant_interval(flown, x, u, d, Ts_i, chain, t)
            t2 = time.perf_counter()
            outer = info.get("outer")
            if outer is not None:
                j = k // ratio
                log["t_outer"][j] = outer.get("seconds", 0.0)
                outer_log.record(info, j)
            log["t_inner"][k] = t1 - t0 - (outer.get("seconds", 0.0) if outer else 0.0)
            log["t_plant"][k] = t2 - t1
            log["x"][k + 1] = x[:NX]
            if actuated:
                log["rotor_thrust"][k + 1] = x[NX:]
                log["effort"][k] = effort
            log["u"][k] = u
            log["d"][k] = d[D_VEHICLE]
            log["d_load"][k] = d[D_LOAD]
            log["ref"][k, REF_IN_Q] = r_t[:, 0]
            log["ref"][k, ROLL_PITCH] = info.get("attitude_reference", (np.nan, np.nan))
            log["saturated"][k] = plant_sat or bool(info.get("saturated", False))
            violation = monitor(x[:NX], r_t[REF_INNER], r_t[REF_PLANAR])
            t_logging += time.perf_counter() - t2
            if violation:
                raise _Unsafe(f"lost control at t = {(k + 1) * Ts_i:.3f} s: {violation}")
            if t2 > deadline:
                raise _Timeout(
                    f"timeout: {setup.timeout:g} s of wall time spent at t = {(k + 1) * Ts_i:.3f} s"
                )
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        status, message, n_done = RunStatus.INTERRUPTED, f"interrupted at t = {k * Ts_i:.3f} s", k
    except _Unsafe as exc:
        status, message, n_done = RunStatus.DIVERGED, str(exc), k + 1
    except _Timeout as exc:
        status, message, n_done = RunStatus.TIMEOUT, str(exc), k + 1
    except PluginFault as exc:  # nothing of step k was applied: the run ends at t_k
        status, message, n_done = RunStatus.PLUGIN_FAULT, str(exc), k
    except (SimulationError, ControllerInputError) as exc:
        status, n_done = RunStatus.DIVERGED, k
        message = f"lost control at t = {k * Ts_i:.3f} s: {exc}"
    wall = time.perf_counter() - wall0
    log.update(outer_log.arrays("outer_"))
    counters = controller.counters() if hasattr(controller, "counters") else {}
    counters["plant_saturated_steps"] = plant_saturated
    for part in (estimator, setup.instruments):
        if callable(getattr(part, "counters", None)):
            counters.update(part.counters())
    return FlightRecord(status, message, n_done, u, counters, wall, "python", t_logging)


def _results(setup: RunSetup, record: FlightRecord) -> Results:
    """Truncate the logs to what was flown, build the Results, raise for an incomplete run."""
    log, n, ratio, Ts_i = setup.log, setup.n, setup.ratio, setup.Ts
    n_done, status, message = record.n_done, record.status, record.message
    if n_done < n:
        log = _truncated(log, n_done, ratio)
    log["u"][n_done] = record.u_last if n_done == n else log["u"][max(n_done - 1, 0)]
    log["d"][n_done] = log["d"][max(n_done - 1, 0)]
    log["d_load"][n_done] = log["d_load"][max(n_done - 1, 0)]
    log["ref"][n_done] = log["ref"][max(n_done - 1, 0)]
    if "effort" in log:
        log["effort"][n_done] = log["effort"][max(n_done - 1, 0)]
    timing = {
        "wall_seconds": record.wall,
        "plant_seconds": float(log["t_plant"].sum()),
        "inner_seconds": float(log["t_inner"].sum()),
        "outer_seconds": float(log["t_outer"].sum()),
        "logging_seconds": record.logging_seconds,
        "real_time_factor": n_done * Ts_i / record.wall,
    }
    results = Results.from_run(
        status=str(status),
        message=message,
        log=log,
        scenario=setup.scenario,
        config=setup.config,
        params=setup.params,
        plant_params=setup.plant_params,
        design=setup.design,
        timing=timing,
        counters=record.counters,
        loop=record.loop,
        loop_reason=setup.loop_reason,
    )
    if status is RunStatus.INTERRUPTED:
        raise RunInterrupted(message, results)
    if status is RunStatus.DIVERGED:
        raise LostControl(message, results)
    if status is RunStatus.TIMEOUT:
        raise RunTimeout(message, results)
    if status is RunStatus.PLUGIN_FAULT:
        raise PluginFailed(message, results)
    return results


class _Timeout(Exception):
    """Internal: the wall-clock budget ran out (raised inside the loop)."""


class _Unsafe(Exception):
    """The state left the safety envelope (raised inside the loop, reported as LostControl)."""


class SafetyMonitor:
    """The configured safety envelope (``[safety]`` of the scenario), checked every inner step.

    ``monitor(x, ref_inner, planar)`` with the state (20,), the reference rows z and psi (2, 5)
    and x, y (2, 5) (rows of ``reference(t)``: ``r[2:4]`` and ``r[0:2]``) returns ``""`` inside
    the envelope, else one line saying what left it.

    Parameters
    ----------
    safety : SafetyConfig
    E : sequence of 4 floats
        The MPC's error bounds; the position bound is ``position_error_factor * E_x`` on x and z
        and ``position_error_factor * E_y`` on y [m].
    """

    def __init__(self, safety, E):
        self.tilt_max = safety.tilt_max
        self.load_max = safety.load_angle_max
        f = safety.position_error_factor
        self.pos_max = (f * E[0], f * E[1], f * E[0])

    def __call__(self, x: np.ndarray, ref_inner: np.ndarray, planar: np.ndarray) -> str:
        """'' inside the envelope, else what left it (one line, with the numbers)."""
        if not np.isfinite(x).all():
            return "non-finite state"
        phi, theta, g1, g2 = float(x[PHI]), float(x[THETA]), float(x[GAMMA_1]), float(x[GAMMA_2])
        cp_, ct = math.cos(phi), math.cos(theta)
        tilt = math.acos(max(-1.0, min(1.0, cp_ * ct)))
        if tilt > self.tilt_max:
            return f"tilt = {tilt:.3g} rad > {self.tilt_max:g} rad"
        # cosine of the rope's angle to the downward vertical: z row of R_B^I R_C4^B [0, 0, -1]
        c1 = math.cos(g1)
        cos_rope = ct * cp_ * c1 * math.cos(g2) - math.sin(theta) * math.sin(g2) * c1
        cos_rope -= ct * math.sin(phi) * math.sin(g1)
        rope = math.acos(max(-1.0, min(1.0, cos_rope)))
        if rope > self.load_max:
            return f"load angle = {rope:.3g} rad > {self.load_max:g} rad"
        # ref_inner's first row is z
        err = (x[X] - planar[REF_X, 0], x[Y] - planar[REF_Y, 0], x[Z] - ref_inner[0, 0])
        for axis, e, bound in zip("xyz", err, self.pos_max, strict=True):
            if abs(e) > bound:
                return f"|{axis} error| = {abs(e):.3g} m > {bound:g} m"
        return ""


#: Logs with a row per inner-step sample (n + 1 rows).
_PER_SAMPLE = (
    "t",
    "x",
    "u",
    "d",
    "d_load",
    "ref",
    "saturated",
    "rotor_thrust",
    "effort",
    "x_estimate",
)


def _truncated(log: dict, n_done: int, ratio: int) -> dict:
    """The logs of the first ``n_done`` inner steps (and the outer steps among them)."""
    n_out = (n_done + ratio - 1) // ratio
    out = {}
    for name, arr in log.items():
        if name in _PER_SAMPLE or name.startswith(LOG_PREFIXES):
            out[name] = arr[: n_done + 1].copy()
        elif name in ("t_inner", "t_plant"):
            out[name] = arr[:n_done].copy()
        else:  # outer-step arrays
            out[name] = arr[:n_out].copy()
    return out
