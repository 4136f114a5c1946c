"""The margins' operating points and the flights to their steady states (issue 20; split out of
:mod:`tiltrotor.analysis.margins` in issue 33).

Each point is flown for :data:`SETTLE_SECONDS` by the compiled closed loop
(:mod:`tiltrotor.sim.compiled_loop`, which agrees with the Python loop, the reference, to 1e-12
on every state of these flights and is some twenty times faster), and the state its cascade
ends in is read out of the C context (:func:`~tiltrotor.native.cascade_state.read_state`): the
linearisation takes the Python cascade's inner and outer maps from that state.

A vehicle whose tilt servos quantise (an encoder step) or ignore small errors (a dead band)
flies to its steady state without them (:func:`smooth_vehicle`), as the linearisation leaves
them out: the state the flight ends in is then the equilibrium of the model linearised, and it
is the same in both loops. With them, the two loops part by 1e-12 at 2.3 s and by 1e-3 at
13.6 s of a held push on the shipped hardware vehicle, and a figure taken there was that of
the round-off of the loop that flew (held +y's spectral radius 0.9700 by the Python loop,
0.9984 by the compiled one; a delay margin inf against 16.8 ms).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._config import from_table
from ..control.baselines import cascade as default_controller
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign
from ..control.shaping import SMOOTH_STEP_PEAKS
from ..model.params import PlantParameters, PositionServo
from ..native.cascade_state import CascadeState, read_state
from ..scenario.references import ReferenceBase, SpeedProfile
from ..scenario.scenario import Scenario
from ..sim.closed_loop import LostControl, fly_prepared, prepare
from ..sim.results import Results
from .envelope import HELD

__all__ = [
    "OperatingPoint",
    "operating_points",
    "Cruise",
    "settle_scenario",
    "Settled",
    "settle",
    "smooth_vehicle",
    "SETTLE_SECONDS",
    "CRUISE_ACCEL",
]

SETTLE_SECONDS = 24.0  # flight to the steady state (a multiple of T_so)
SETTLE_ATTEMPTS = 4  # a lost settle flight is flown again, shorter, at most this often
CRUISE_ACCEL = 0.5  # [m/s^2] peak acceleration of the speed ramp to a cruise point


@dataclass(frozen=True)
class OperatingPoint:
    """A steady state of the cascade: hover at ``position`` and ``yaw``, optionally cruising at
    ``velocity`` [m/s] (after a C4 speed ramp), under a held ``force`` [N] on the vehicle (the
    held-force case :data:`~tiltrotor.analysis.envelope.HELD`, flown to the steady state), with
    the flown vehicle's parameters scaled by ``plant`` (the controller keeps the nominal ones)."""

    name: str
    velocity: tuple[float, float] = (0.0, 0.0)
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    plant: tuple[tuple[str, float], ...] = ()


def operating_points(quick: bool = False) -> list[OperatingPoint]:
    """Hover; cruise at 0.5, 1, 1.5 m/s along x and y; held 4 N along +-x, y, the diagonal and
    +-z; yaw 90 deg (also with 4 N along its nose); rope 0.5 and 2 m; load 0.5 and 3 x. Held -x
    is the hardware vehicle's worst held push in flight (issue 31: its yaw-roll mode lost it with
    yaw at 12 rad/s), which the margins must see."""
    f = HELD.magnitude
    pts = [OperatingPoint("hover")]
    speeds = (1.0,) if quick else (0.5, 1.0, 1.5)
    for v in speeds:
        pts.append(OperatingPoint(f"cruise x {v:g} m/s", velocity=(v, 0.0)))
        pts.append(OperatingPoint(f"cruise y {v:g} m/s", velocity=(0.0, v)))
    for k in ("+x", "-z") if quick else ("+x", "-x", "+y", "diagonal", "+z", "-z"):
        pts.append(OperatingPoint(f"held {k} {f:g} N", force=HELD.along(k)))
    pts.append(OperatingPoint("yaw 90 deg", yaw=math.pi / 2))
    if not quick:
        pts.append(
            OperatingPoint(f"yaw 90 deg, held +y {f:g} N", force=HELD.along("+y"), yaw=math.pi / 2)
        )
        for key, vals in (("geometry.rope_length", (0.5, 2.0)), ("mass.load", (0.5, 3.0))):
            for s in vals:
                pts.append(OperatingPoint(f"{key} x{s:g}", plant=((key, s),)))
    return pts


class Cruise(ReferenceBase):
    """Reference: hover, then a C4 speed ramp to ``velocity`` held for ever (yaw fixed). The
    loop's own steps (multiples of the inner period ``Ts`` [s] up to ``duration``) are sampled
    once, vectorised, and looked up; any other time is computed."""

    def __init__(self, velocity, yaw: float, duration: float, Ts: float, altitude: float = 1.0):
        self.v = np.asarray(velocity, dtype=float)
        speed = float(np.hypot(*self.v))
        self.dir = self.v / speed if speed > 0 else np.zeros(2)
        # the C4 ramp's acceleration peaks at SMOOTH_STEP_PEAKS[1] speed / ramp: at most
        # CRUISE_ACCEL
        ramp = max(3.0, SMOOTH_STEP_PEAKS[1] * speed / CRUISE_ACCEL)
        self.profile = SpeedProfile(length=1e6, speed=max(speed, 1e-9), ramp=ramp, start=1.0)
        self.yaw, self.altitude, self.duration, self.Ts = yaw, altitude, duration, Ts
        self._steps = self.sample(np.arange(math.ceil(duration / Ts) + 1) * Ts)

    def sample(self, times) -> np.ndarray:
        t = np.asarray(times, dtype=float).ravel()
        ref = np.zeros((t.size, 4, 5))
        if np.any(self.dir):
            s = self.profile.jets(t)
            ref[:, 0], ref[:, 1] = self.dir[0] * s, self.dir[1] * s
        ref[:, 2, 0], ref[:, 3, 0] = self.altitude, self.yaw
        return ref

    def __call__(self, t: float) -> np.ndarray:
        k = round(t / self.Ts)
        if 0 <= k < len(self._steps) and k * self.Ts == t:
            return self._steps[k].copy()
        return self.sample([t])[0]


def settle_scenario(base: Scenario, duration: float, force) -> Scenario:
    """``base`` flown for ``duration`` [s] from rest at the origin under the held ``force``
    (3,) [N] (:data:`~tiltrotor.analysis.envelope.HELD`'s ramp), on the nominal vehicle."""
    data = base.to_dict()
    data["simulation"]["duration"] = duration
    data["disturbance"] = HELD.steps(force)
    data["plant"] = {}
    data["initial"] = {"position": [0.0, 0.0, 0.0], "load_angles": [0.0, 0.0]}
    return from_table(Scenario, data)


@dataclass
class Settled:
    """A flight to the steady state of an operating point (:func:`settle`).

    Attributes
    ----------
    results : Results
        The flight (its last sample is the steady state).
    scenario : Scenario
        The scenario flown (its duration shortened when the full flight was lost).
    reference : Cruise
        Its reference.
    lost : str
        Why the full flight was lost, or ''.
    state : CascadeState
        The state the cascade ended in.
    controller : Controller
        The Python cascade of the flight (never stepped when the compiled loop flew): its inner
        step map and its outer controller, whose memory is ``state.outer``, are the maps the
        margins linearise.
    """

    results: Results
    scenario: Scenario
    reference: Cruise
    lost: str
    state: CascadeState
    controller: object


def settle(
    point: OperatingPoint,
    base: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    design: ControllerDesign,
) -> Settled:
    """Fly to the steady state of ``point`` (from ``base``'s settings, for
    :data:`SETTLE_SECONDS`, by the compiled loop, on the :func:`smooth_vehicle`). A lost flight
    (an unstable loop) is flown again to 60 % of the time it lasted, where it was still near
    the equilibrium (at most :data:`SETTLE_ATTEMPTS` times; then :class:`LostControl`)."""
    To = config.outer.Ts
    duration = math.ceil(SETTLE_SECONDS / To) * To
    sc = settle_scenario(base, duration, point.force)
    if point.plant:
        sc = dataclasses.replace(sc, plant=dict(point.plant))
    ref = Cruise(point.velocity, point.yaw, duration, config.inner.Ts)
    lost = ""
    vehicle = smooth_vehicle(params)
    for _ in range(SETTLE_ATTEMPTS):
        ctrl = default_controller(params, design, config)
        setup = prepare(
            sc,
            config,
            params,
            reference=ref,
            controller=ctrl,
            design=design,
            loop="compiled",
            vehicle=vehicle,
        )
        try:
            res = fly_prepared(setup)
            break
        except LostControl as exc:  # Ctrl-C, a timeout or a plug-in's failure end the margins
            lost, last = str(exc), exc.results
            t_lost = float(last.arrays["t"][-1])
            duration = max(To, math.floor(0.6 * t_lost / To) * To)
            sc = dataclasses.replace(
                sc, simulation=dataclasses.replace(sc.simulation, duration=duration)
            )
    else:
        raise LostControl(
            f"margins: the flight to the steady state of {point.name!r} was lost "
            f"{SETTLE_ATTEMPTS} times (the last: {lost})",
            last,
        )
    if setup.native is None:  # the Python cascade flew: its own state
        oc = ctrl.outer.controller
        state = CascadeState(ctrl.inner.state, ctrl.shaped_attitude(), oc.snapshot())
    else:
        state = read_state(setup.native)
        ctrl.outer.controller.restore(state.outer)
    return Settled(res, sc, ref, lost, state, ctrl)


def smooth_vehicle(params: PlantParameters) -> PlantParameters:
    """The vehicle ``params`` without its tilt servos' encoder step and dead band, the vehicle
    the settle flights fly (see the module docstring); ``params`` itself when it has neither."""
    tilt = params.tilt
    if isinstance(tilt, PositionServo) and (tilt.encoder_resolution_deg or tilt.deadband_deg):
        return params.replace(
            **{"actuators.tilt.deadband_deg": 0.0, "actuators.tilt.encoder_resolution_deg": 0.0}
        )
    return params
