"""The multi-rate closed loop of Sec. 6: outer tube MPC every T_so, reference filter and inner loop
every T_si, the full nonlinear plant in between with zero-order hold.

The controllers see the plant state (state feedback, as in the paper) and use the nominal
parameters; the plant may use perturbed ones (``scenario.plant``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .._config import ConfigError
from ..control.config import ControllerConfig, load_controller_config
from ..control.design import ControllerDesign, get_design
from ..control.guards import ControllerInputError
from ..control.inner import InnerController
from ..control.outer import OuterController
from ..interfaces import Disturbance, Reference, check_disturbance, check_reference
from ..model.params import ParameterError, PlantParameters, load_parameters
from ..model.plant import Plant, TrimError
from ..model.simulate import SimulationError
from .filters import ReferenceFilter, SmoothStepShaper
from .results import Results
from .scenario import Scenario, check_polytope, load_scenario

__all__ = ["run_closed_loop", "IncompleteRun", "RunInterrupted", "LostControl"]


class IncompleteRun(RuntimeError):
    """A run that stopped early; ``results`` holds everything logged until then."""

    def __init__(self, message: str, results: Results):
        super().__init__(message)
        self.results = results


class RunInterrupted(IncompleteRun):
    """Ctrl-C during the run (``results.meta["status"] == "interrupted"``)."""


class LostControl(IncompleteRun):
    """The vehicle left the safe envelope or the state became non-finite (``"diverged"``)."""


_FALLBACK_CODES = {"": 0, "shifted": 1, "feedback": 2}


def run_closed_loop(
    scenario: Scenario | None = None,
    config: ControllerConfig | None = None,
    params: PlantParameters | None = None,
    *,
    reference: Reference | None = None,
    disturbance: Disturbance | None = None,
    progress: bool = False,
    design: ControllerDesign | None = None,
) -> Results:
    """Fly the scenario; returns a :class:`~tiltrotor.sim.results.Results` with everything logged.

    Parameters
    ----------
    scenario, config, params
        Defaults: the paper scenario, the shipped controller configuration, the paper's vehicle.
    reference : Reference, optional
        Overrides the scenario's ``[trajectory]`` (checked by
        :func:`tiltrotor.interfaces.check_reference` first).
    disturbance : Disturbance, optional
        Replaces the scenario's ``[[disturbance]]`` list (checked by
        :func:`tiltrotor.interfaces.check_disturbance` first; its ``load_force`` is not modelled
        yet and is refused).
    progress : bool
        Show a progress bar.
    design : ControllerDesign, optional
        A design computed before (default: from the cache).

    Raises
    ------
    LostControl
        The vehicle left the safety envelope (``exc.results`` holds the run until then).
    RunInterrupted
        Ctrl-C (``exc.results`` holds the run until then).
    """
    scenario = scenario or load_scenario()
    config = config or load_controller_config()
    params = params or load_parameters()
    if reference is None:
        reference = scenario.reference()
    else:
        check_reference(reference)
    if disturbance is not None:
        check_disturbance(disturbance, np.zeros(20))
        if hasattr(disturbance, "load_force"):
            raise ValueError("disturbance.load_force: forces on the load are not modelled yet")
    check_polytope(reference, scenario.simulation.duration, config.outer.accel_max)
    scenario.check_timing(config.inner.Ts)
    try:
        plant_params = params.scaled(scenario.plant) if scenario.plant else params
        plant = Plant(plant_params)
        plant.trim()  # the flown vehicle must be able to hover within its own limits
    except (ParameterError, TrimError) as exc:
        raise ConfigError(f"scenario plant overrides: {exc}") from None
    if design is None:
        design, _ = get_design(params, config)
    sim = plant.simulator(dt=scenario.simulation.plant_dt)
    trim = design.trim
    inner = InnerController(params, design.inner)
    outer = OuterController(params, design.outer)
    inner.reset(trim.u)
    Ts_i = config.inner.Ts
    ratio = config.inner_steps_per_outer
    if config.inner.reference_shaper == "smoothstep":
        filt = SmoothStepShaper(config.inner.shaper_duration, Ts_i, 2, config.inner.shaper_box)
    else:
        filt = ReferenceFilter(config.inner.reference_filter, Ts_i, 2)
    # With a predicted shaper delay the command is realised delay_steps later: schedule and
    # feed forward the reference acceleration of that time (the trajectory is known ahead).
    lead = config.outer.delay_steps * config.outer.Ts
    filt.reset(trim.q[3:5])
    traj = reference
    n = int(round(scenario.simulation.duration / Ts_i))
    n_out = (n + ratio - 1) // ratio
    Np = config.outer.Np

    # Start at rest at the trim attitude, on the reference at t = 0, plus the initial offsets.
    x = trim.x.copy()
    r0 = traj(0.0)
    x[0:3] = r0[0:3, 0]
    x[5] = r0[3, 0]
    x[0:3] += np.array(scenario.initial.position)
    x[8:10] += np.array(scenario.initial.load_angles)

    log = {
        "t": np.arange(n + 1) * Ts_i,
        "x": np.empty((n + 1, 20)),
        "u": np.zeros((n + 1, 4)),
        "d": np.zeros((n + 1, 3)),
        "ref": np.zeros((n + 1, 6)),  # x, y, z, phi, theta, psi references
        "saturated": np.zeros(n + 1, dtype=bool),
        "t_inner": np.zeros(n),
        "t_plant": np.zeros(n),
        "t_outer_log": np.arange(n_out) * Ts_i * ratio,
        "outer_error": np.zeros((n_out, 10)),
        "outer_x_nom": np.zeros((n_out, Np + 1, 10)),
        "outer_tight_E": np.zeros((n_out, Np + 1, 4)),
        "outer_tight_V": np.zeros((n_out, Np, 2)),
        "outer_upsilon": np.zeros((n_out, 2)),
        "outer_delta_upsilon": np.zeros((n_out, 2)),
        "outer_cmd": np.zeros((n_out, 2)),
        "outer_status": np.zeros(n_out, dtype=np.int32),
        "outer_fallback": np.zeros(n_out, dtype=np.int32),
        "outer_active": np.zeros(n_out, dtype=np.int32),
        "t_outer": np.zeros(n_out),
    }
    log["x"][0] = x
    disturbances = list(scenario.disturbance) if disturbance is None else [disturbance]
    u = trim.u.copy()
    cmd = trim.q[3:5].copy()
    sim.step(x.copy(), u, np.zeros(3), Ts_i)  # load the compiled plant before timing the run
    wall0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="step", desc="closed loop", mininterval=0.5)
    t_logging = 0.0
    plant_saturated = 0
    monitor = SafetyMonitor(scenario.safety, config.outer.E)
    status, message, n_done = "completed", "", n
    k = 0
    try:
        for k in range(n):
            t = k * Ts_i
            r_t = traj(t)
            planar = r_t[0:2, 0:3]
            if k % ratio == 0:
                j = k // ratio
                t0 = time.perf_counter()
                ref_out = planar
                if lead > 0:
                    ref_out = planar.copy()
                    ref_out[:, 2] = traj(t + lead)[0:2, 2]
                out = outer.step(x, ref_out, u)
                log["t_outer"][j] = time.perf_counter() - t0
                cmd = np.array([out.phi_d, out.theta_d])
                t1 = time.perf_counter()
                sol = out.solution
                log["outer_error"][j] = out.error
                log["outer_x_nom"][j] = sol.x_nom
                log["outer_tight_E"][j] = sol.problem.tightened_E
                log["outer_tight_V"][j] = sol.problem.tightened_V
                log["outer_upsilon"][j] = out.upsilon
                log["outer_delta_upsilon"][j] = out.delta_upsilon
                log["outer_cmd"][j] = cmd
                log["outer_status"][j] = sol.status
                log["outer_fallback"][j] = _FALLBACK_CODES[sol.fallback]
                log["outer_active"][j] = sol.n_active
                t_logging += time.perf_counter() - t1
            fr = filt.state.copy()  # references at t_k; the filter then advances to t_k+1
            filt.step(cmd)
            ref_inner = r_t[2:4]
            ref = np.empty((4, 5))
            ref[0], ref[1], ref[2], ref[3] = ref_inner[0], fr[0], fr[1], ref_inner[1]
            t0 = time.perf_counter()
            sat_before = inner.stats.thrust_saturated + inner.stats.torque_saturated
            u, plant_sat = plant.saturate(inner.step(x, ref))
            plant_saturated += plant_sat
            t1 = time.perf_counter()
            d = np.zeros(3)
            for dist in disturbances:
                d += dist.force(t, x)
            x = sim.step(x, u, d, Ts_i)
            t2 = time.perf_counter()
            log["t_inner"][k] = t1 - t0
            log["t_plant"][k] = t2 - t1
            log["x"][k + 1] = x
            log["u"][k] = u
            log["d"][k] = d
            log["ref"][k] = [planar[0, 0], planar[1, 0], ref[0, 0], ref[1, 0], ref[2, 0], ref[3, 0]]
            log["saturated"][k] = plant_sat or (
                inner.stats.thrust_saturated + inner.stats.torque_saturated > sat_before
            )
            violation = monitor(x, ref_inner, planar)
            t_logging += time.perf_counter() - t2
            if violation:
                raise _Unsafe(f"lost control at t = {(k + 1) * Ts_i:.3f} s: {violation}")
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        status, message, n_done = "interrupted", f"interrupted at t = {k * Ts_i:.3f} s", k
    except _Unsafe as exc:
        status, message, n_done = "diverged", str(exc), k + 1
    except (SimulationError, ControllerInputError) as exc:
        status, message, n_done = "diverged", f"lost control at t = {k * Ts_i:.3f} s: {exc}", k
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    if n_done < n:
        log = _truncated(log, n_done, ratio)
    log["u"][n_done] = u if n_done == n else log["u"][max(n_done - 1, 0)]
    log["d"][n_done] = log["d"][max(n_done - 1, 0)]
    log["ref"][n_done] = log["ref"][max(n_done - 1, 0)]
    timing = {
        "wall_seconds": wall,
        "plant_seconds": float(log["t_plant"].sum()),
        "inner_seconds": float(log["t_inner"].sum()),
        "outer_seconds": float(log["t_outer"].sum()),
        "logging_seconds": t_logging,
        "real_time_factor": n_done * Ts_i / wall,
    }
    counters = {
        "inner_singular_delta": inner.stats.singular_delta,
        "inner_nonfinite": inner.stats.nonfinite,
        "inner_thrust_saturated_steps": inner.stats.thrust_saturated,
        "inner_torque_saturated_steps": inner.stats.torque_saturated,
        "outer_zeta_clipped": outer.stats.zeta_clipped,
        "outer_attitude_saturated": outer.stats.attitude_saturated,
        "outer_fallbacks": outer.stats.fallbacks,
        "plant_saturated_steps": plant_saturated,
    }
    results = Results.from_run(
        status=status,
        message=message,
        log=log,
        scenario=scenario,
        config=config,
        params=params,
        plant_params=plant_params,
        design=design,
        timing=timing,
        counters=counters,
    )
    if status == "interrupted":
        raise RunInterrupted(message, results)
    if status == "diverged":
        raise LostControl(message, results)
    return results


class _Unsafe(Exception):
    """The state left the safety envelope (raised inside the loop, reported as LostControl)."""


class SafetyMonitor:
    """The configured safety envelope (``[safety]`` of the scenario), checked every inner step.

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
        phi, theta, g1, g2 = float(x[3]), float(x[4]), float(x[8]), float(x[9])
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
        err = (x[0] - planar[0, 0], x[1] - planar[1, 0], x[2] - ref_inner[0, 0])
        for axis, e, bound in zip("xyz", err, self.pos_max, strict=True):
            if abs(e) > bound:
                return f"|{axis} error| = {abs(e):.3g} m > {bound:g} m"
        return ""


def _truncated(log: dict, n_done: int, ratio: int) -> dict:
    """The logs of the first ``n_done`` inner steps (and the outer steps among them)."""
    n_out = (n_done + ratio - 1) // ratio
    out = {}
    for name, arr in log.items():
        if name in ("t", "x", "u", "d", "ref", "saturated"):
            out[name] = arr[: n_done + 1].copy()
        elif name in ("t_inner", "t_plant"):
            out[name] = arr[:n_done].copy()
        else:  # outer-step arrays
            out[name] = arr[:n_out].copy()
    return out
