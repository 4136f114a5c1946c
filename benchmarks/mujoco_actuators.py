"""MuJoCo with actuator dynamics against our model (issue 31, item 1), physical force model.

Per actuator set: the largest difference of the state derivative at 200 random states
(relative to its largest entry), of the states and efforts over 1 s of open-loop command steps
from the hover (absolute), and the cost of one 12 ms interval on each engine (RK4 at 1 ms).
Then the paper scenario on the compiled loop (our model) and on ``engine = "mujoco"`` with a
rotor lag the cascade does not know (``--lag UP DOWN`` [s], default PX4's x500: 12.5 ms up, 25
ms down): the largest difference of every state, thrust state and effort.

Usage: python benchmarks/mujoco_actuators.py [--lag UP DOWN] [--json] [--out FILE]
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from _common import bench_main

from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.model.plant import ModelPlant
from tiltrotor.sim import load_scenario, run_closed_loop
from tiltrotor.sim.closed_loop import LostControl
from tiltrotor.sim.mujoco_plant import MujocoPlant

SERVO = {  # a Dynamixel-class servo: 50 ms position response, 300 deg/s
    "type": "position",
    "response": {"type": "first_order", "tau": 0.05, "velocity_tau": 0.005},
    "slew_deg_s": 300.0,
    "angle_min_deg": -60.0,
    "angle_max_deg": 60.0,
    "encoder_resolution_deg": 0.0,
    "deadband_deg": 0.0,
}
LAG = {"actuators.rotor.tau_up": 0.03, "actuators.rotor.tau_down": 0.05}


def _servo(params, **fields):
    d = params.to_dict()
    d["actuators"]["tilt"] = SERVO | fields
    return type(params).from_dict(d)


def _cases(p) -> dict:
    return {
        "ideal": p,
        "rotor lag 30/50 ms": p.replace(**LAG),
        "rotor lag, slew 50 N/s": p.replace(**LAG, **{"actuators.rotor.slew": 50.0}),
        "position servo": _servo(p),
        "servo, 0.02 N m limit": _servo(p).replace(**{"actuators.tilt_torque_max": 0.02}),
        "servo, lag, 12-bit encoder, 0.1 deg deadband": _servo(
            p.replace(**LAG), encoder_resolution_deg=360 / 4096, deadband_deg=0.1
        ),
    }


def _interval_us(plant, x, u, Ts: float, n: int = 300) -> float:
    z3 = np.zeros(3)
    plant.step(x, u, z3, z3, Ts)  # compile/load outside the timing
    t = time.perf_counter()
    for _ in range(n):
        plant.step(x, u, z3, z3, Ts)
    return (time.perf_counter() - t) / n * 1e6


def _compare(params, Ts: float, rng) -> dict:
    ours, theirs = ModelPlant(params, 1e-3), MujocoPlant(params, 1e-3)
    tr = ours.trim()
    lagged = bool(ours.actuator_states)
    rel = 0.0
    for _ in range(200):
        x = tr.x + np.concatenate([0.2 * rng.standard_normal(10), 0.5 * rng.standard_normal(10)])
        x = np.concatenate([x, tr.u[:2] + 2.0 * rng.standard_normal(2)]) if lagged else x
        u = tr.u + np.array([2.0, 2.0, 0.1, 0.1]) * rng.standard_normal(4)
        d, dl = rng.uniform(-4, 4, 3), rng.uniform(-1, 1, 3)
        a = ours.simulator.xdot(x, u, np.concatenate([d, dl]))
        rel = max(rel, float(np.abs(a - theirs.xdot(x, u, d, dl)).max() / np.abs(a).max()))
    # thrust steps; the tilt angles stepped with position servos, the torques held otherwise
    servo = float(params.tilt.type == "position")
    steps = [np.array([1.0, -1.0, 0.1, -0.05]), np.array([-0.5, 0.8, -0.1, 0.08])]
    steps = [s * np.array([1.0, 1.0, servo, servo]) for s in steps]
    x0 = np.concatenate([tr.x, ours.actuator_trim(tr)])
    x, xm, z3 = x0.copy(), x0.copy(), np.zeros(3)
    dx = de = 0.0
    for k in range(round(1.0 / Ts)):
        u = tr.u + steps[(k // 20) % 2]
        x, xm = ours.step(x, u, z3, z3, Ts), theirs.step(xm, u, z3, z3, Ts)
        dx = max(dx, float(np.abs(x - xm).max()))
        de = max(de, float(np.abs(ours.last_effort - theirs.last_effort).max()))
    return {
        "xdot_rel": rel,
        "open_loop_1s_state": dx,
        "open_loop_1s_effort": de,
        "open_loop_1s_max_state": float(np.abs(x).max()),
        "interval_us_ours": _interval_us(ours, x0, tr.u, Ts),
        "interval_us_mujoco": _interval_us(theirs, x0, tr.u, Ts),
    }


def _fly(scenario, **kw):
    try:
        return run_closed_loop(scenario, **kw)
    except LostControl as exc:  # both engines lose it alike: compare up to there
        return exc.results


def _paper(p, up: float, down: float) -> dict:
    vehicle = p.replace(**{"actuators.rotor.tau_up": up, "actuators.rotor.tau_down": down})
    design = get_design(p, load_controller_config())[0]
    sc = load_scenario()
    mj = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, engine="mujoco"))
    ours = _fly(sc, params=p, vehicle=vehicle, design=design)
    theirs = _fly(mj, params=p, vehicle=vehicle, design=design)
    out = {
        "rotor_lag_s": [up, down],
        "status": [ours.meta["status"], theirs.meta["status"]],
        "t_end_s": [float(ours["t"][-1]), float(theirs["t"][-1])],
        "counters_equal": ours.meta["counters"] == theirs.meta["counters"],
    }
    for key in ("x", "u", "rotor_thrust", "effort"):
        out[f"max_diff_{key}"] = float(np.nanmax(np.abs(ours[key] - theirs[key])))
    return out


def run(args) -> dict:
    Ts = load_controller_config().inner.Ts
    p = load_parameters(forces="physical")
    rng = np.random.default_rng(31)
    cases = {name: _compare(params, Ts, rng) for name, params in _cases(p).items()}
    return {"actuators": cases, "paper_scenario": _paper(p, *args.lag)}


def _table(res: dict) -> str:
    rows = [
        f"{'actuators':<46} {'xdot rel':>9} {'1 s x':>9} {'effort':>9} {'us ours':>8} {'us MuJoCo':>9}"
    ]
    for name, c in res["actuators"].items():
        rows.append(
            f"{name:<46} {c['xdot_rel']:9.1e} {c['open_loop_1s_state']:9.1e} "
            f"{c['open_loop_1s_effort']:9.1e} {c['interval_us_ours']:8.0f} "
            f"{c['interval_us_mujoco']:9.0f}"
        )
    rows.append("paper scenario, compiled loop (ours) vs engine = 'mujoco':")
    rows += [f"  {k}: {v}" for k, v in res["paper_scenario"].items()]
    return "\n".join(rows)


def _arguments(ap) -> None:
    ap.add_argument(
        "--lag",
        nargs=2,
        type=float,
        default=(0.0125, 0.025),
        metavar=("UP", "DOWN"),
        help="rotor time constants [s] of the paper-scenario flight",
    )


if __name__ == "__main__":
    bench_main(run, "mujoco_actuators", __doc__, table=_table, arguments=_arguments)
