"""Where a controller stops flying as the hardware gets worse (issue 31, "robustness is a margin").

Each family varies one property of the flown vehicle or of its sensor chain, from the vehicle's
own value towards worse, with the controller unchanged (designed on the nominal parameters, so
nothing is redesigned):

``servo_tau``
    the position servo's time constant, as a factor on the vehicle's (first-order response);
``servo_slew``
    the servo's slew limit [deg/s];
``rotor_lag``
    the rotor's rising time constant [ms], the falling one in the vehicle's ratio (5/3 without a
    lag of its own, the hardware vehicle's ratio);
``delay``
    a transport delay [ms] on every measurement that the controller does not know of
    (``[[measurement]] group = "all"``);
``gyro_delay``
    the same delay behind PX4's default gyro filter on the body rates (the shipped sensor
    chain ``px4-gyro`` of ``params/sensor-chains.toml``: 40 Hz, 2nd order).

A family is flown on a grid of values in order, on every scenario; the first value that loses a
scenario (the safety envelope, a non-finite state) ends the grid, and the boundary is bisected
between the last value that flew and that one. A family that does not apply to the vehicle (a
servo family on torque servos) is reported with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass

from .._config import from_table
from ..model.params import FirstOrderResponse, PlantParameters, PositionServo
from ..model.simulate import SimulationError
from ..scenario.measurement import shipped_chain
from ..scenario.scenario import Scenario
from ..sim.closed_loop import IncompleteRun, run_closed_loop

__all__ = [
    "FAMILIES",
    "Family",
    "flown_with",
    "family_boundary",
    "boundary_table",
    "run_actuator_sweeps",
]

#: The hardware vehicle's falling-to-rising rotor time constant (50 ms / 30 ms).
DEFAULT_DOWN_UP = 5.0 / 3.0


@dataclass(frozen=True)
class Family:
    """A swept property: its name, unit, grid (from the best towards worse) and what it is."""

    name: str
    unit: str
    grid: tuple[float, ...]
    doc: str


FAMILIES = {
    "servo_tau": Family(
        "servo_tau", "x", (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0), "servo time constant factor"
    ),
    "servo_slew": Family(
        "servo_slew", "deg/s", (300.0, 200.0, 150.0, 120.0, 90.0, 60.0, 30.0), "servo slew"
    ),
    "rotor_lag": Family(
        "rotor_lag", "ms", (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, 80.0, 120.0), "rotor lag (up)"
    ),
    "delay": Family(
        "delay", "ms", (0.0, 2.5, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0), "unmodelled delay"
    ),
    "gyro_delay": Family(
        "gyro_delay",
        "ms",
        (0.0, 2.5, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0),
        "unmodelled delay behind the PX4 gyro filter",
    ),
}
#: The sensor chain the ``gyro_delay`` family flies behind its delay.
GYRO_CHAIN = "px4-gyro"


def _servo(vehicle: PlantParameters) -> PositionServo | None:
    return vehicle.tilt if isinstance(vehicle.tilt, PositionServo) else None


def flown_with(
    family: str, value: float, vehicle: PlantParameters, scenario: Scenario
) -> tuple[PlantParameters, Scenario] | str:
    """The vehicle and scenario of ``family`` at ``value``, or why the family does not apply."""
    servo = _servo(vehicle)
    if family == "servo_tau":
        if servo is None or not isinstance(servo.response, FirstOrderResponse):
            return "needs a position servo with a first-order response"
        tau = servo.response.tau * value
        # the velocity loop stays as it is, or as fast relative to tau as the vehicle's is
        ratio = servo.response.velocity_tau / servo.response.tau
        keys = {
            "actuators.tilt.response.tau": tau,
            "actuators.tilt.response.velocity_tau": min(servo.response.velocity_tau, tau * ratio),
        }
        return vehicle.replace(**keys), scenario
    if family == "servo_slew":
        if servo is None:
            return "needs a position servo"
        return vehicle.replace(**{"actuators.tilt.slew_deg_s": value}), scenario
    if family == "rotor_lag":
        r = vehicle.rotor
        ratio = r.tau_down / r.tau_up if r.lagged else DEFAULT_DOWN_UP
        up = value / 1e3
        keys = {"actuators.rotor.tau_up": up, "actuators.rotor.tau_down": up * ratio}
        if up == 0:
            keys["actuators.rotor.slew"] = 0.0
        return vehicle.replace(**keys), scenario
    if family in ("delay", "gyro_delay"):
        data = scenario.to_dict()
        added = [{"group": "all", "delay_ms": value}]
        if family == "gyro_delay":
            added += shipped_chain(GYRO_CHAIN, delay_ms=value)
        data["measurement"] = [*data["measurement"], *added]
        return vehicle, from_table(Scenario, data)
    raise ValueError(f"family: expected one of {sorted(FAMILIES)}, got {family!r}")


def _flies(vehicle, scenario, params, config, controller) -> tuple[bool, dict]:
    """Whether the flight completes (and its metrics, or where it was lost)."""
    try:
        res = run_closed_loop(
            scenario, config, params, vehicle=vehicle, controller=controller, loop="auto"
        )
    except IncompleteRun as exc:
        return False, {"status": exc.results.meta["status"], "message": str(exc)}
    except SimulationError as exc:
        return False, {"status": "diverged", "message": str(exc)}
    m = res.meta["metrics"]
    return True, {"status": "completed", **{k: m[k] for k in ("rms_xy", "rms_z", "rms_psi")}}


def family_boundary(
    family: str,
    vehicle: PlantParameters,
    scenarios: dict[str, Scenario],
    params: PlantParameters,
    config,
    controller=None,
    bisections: int = 4,
) -> dict:
    """Fly ``family``'s grid on every scenario; returns the rows flown and the boundary: the
    last value that flew every scenario and the first that lost one (bisected ``bisections``
    times between them), or None where the grid never lost one."""
    fam = FAMILIES[family]
    rows, last_ok, first_bad = [], None, None

    def fly(value: float) -> bool:
        ok_all = True
        for name, sc in scenarios.items():
            case = flown_with(family, value, vehicle, sc)
            if isinstance(case, str):
                raise _NotApplicable(case)
            ok, info = _flies(*case, params, config, controller)
            rows.append({"family": family, "value": value, "scenario": name, **info})
            ok_all &= ok
            if not ok:
                break
        return ok_all

    try:
        for value in fam.grid:
            if fly(value):
                last_ok = value
            else:
                first_bad = value
                break
    except _NotApplicable as exc:
        return {"family": family, "unit": fam.unit, "applies": False, "reason": str(exc)}
    if last_ok is not None and first_bad is not None:
        lo, hi = last_ok, first_bad
        for _ in range(bisections):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fly(mid) else (lo, mid)
        last_ok, first_bad = lo, hi
    return {
        "family": family,
        "unit": fam.unit,
        "applies": True,
        "flies_to": last_ok,
        "lost_at": first_bad,
        "rows": rows,
    }


class _NotApplicable(Exception):
    """A family that does not apply to the vehicle."""


def boundary_table(results: list[dict]) -> list[dict]:
    """One row per family: where it stops flying (for printing)."""
    out = []
    for r in results:
        if not r["applies"]:
            out.append({"family": r["family"], "flies to": "-", "lost at": r["reason"]})
            continue
        lost = "never on the grid" if r["lost_at"] is None else f"{r['lost_at']:.4g} {r['unit']}"
        flies = "-" if r["flies_to"] is None else f"{r['flies_to']:.4g} {r['unit']}"
        out.append({"family": r["family"], "flies to": flies, "lost at": lost})
    return out


def run_actuator_sweeps(
    params_path=None,
    controller_path=None,
    families: tuple[str, ...] = tuple(FAMILIES),
    scenarios: tuple[str, ...] = ("paper", "figure8", "delivery"),
    duration: float | None = None,
) -> list[dict]:
    """:func:`family_boundary` of each family for the vehicle of ``params_path`` (flown and
    nominal) and the controller of ``controller_path``, on the named shipped scenarios (each
    shortened to ``duration`` [s] if given)."""
    from ..control.config import load_controller_config
    from ..model.params import load_parameters
    from ..scenario.scenario import load_scenario

    for f in families:
        if f not in FAMILIES:
            raise ValueError(f"--families: expected names among {sorted(FAMILIES)}, got {f!r}")
    params = load_parameters(params_path)
    config = load_controller_config(controller_path, params)
    flown = {}
    for name in scenarios:
        sc = load_scenario(name)
        flown[name] = (
            sc if duration is None else sc.shortened(min(duration, sc.simulation.duration))
        )
    return [family_boundary(f, params, flown, params, config) for f in families]
