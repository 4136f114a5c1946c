"""How far the hover holds beyond the envelope's forces (issue 20): the largest held force along
each axis, and the largest sine amplitude at each frequency near the load's resonance, that the
cascade flies without loss.

Held forces act for 60 s from t = 1 s (0.3 s ramp); a held case counts as flown if the vehicle
is not lost, its position error stays within 0.5 m and its yaw error within 0.2 rad after 5 s
(the envelope's criteria). A sine case counts as flown if it is not lost; its peak rope swing
is reported. Amplitudes are searched on a grid (0.5 N steps).

Usage: python benchmarks/force_margin.py [--controller TOML] [--json] [--out results/bench_force_margin.json]
"""

from __future__ import annotations

import numpy as np
from _common import bench_main, controller_argument

from tiltrotor._config import from_table
from tiltrotor.control.config import load_controller_config
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop
from tiltrotor.sim.criteria import yaw_error

HELD = {"+x": ("x", 1.0), "-x": ("x", -1.0), "+y": ("y", 1.0), "+z": ("z", 1.0), "-z": ("z", -1.0)}
HELD_AMPLITUDES = np.arange(4.0, 10.01, 0.5)
SINE_FREQUENCIES = (0.5, 0.6, 0.7, 0.8, 0.9)
SINE_AMPLITUDES = np.arange(2.0, 6.01, 0.5)


def _hover(disturbance: dict, duration: float) -> Scenario:
    return from_table(
        Scenario,
        {
            "trajectory": {"type": "hover", "position": [0.0, 0.0, 0.0], "yaw": 0.0},
            "disturbance": [disturbance],
            "simulation": {"duration": duration, "plant_dt": 0.003, "seed": 0},
        },
    )


def _fly(sc: Scenario, config=None):
    try:
        return run_closed_loop(sc, config)
    except IncompleteRun as exc:
        return exc.results


def _held(channel: str, amplitude: float, config=None) -> dict:
    res = _fly(
        _hover(
            {"type": "step", "channel": channel, "start": 1.0, "amplitude": amplitude, "ramp": 0.3},
            61.0,
        ),
        config,
    )
    m = res.metrics
    t = res["t"]
    late = t >= 5.0
    psi = float(np.abs(yaw_error(res["x"], res["ref"]))[late].max()) if late.any() else np.nan
    pos = float(np.abs(res["x"][:, :3] - res["ref"][:, :3]).max())
    ok = res.meta["status"] == "completed" and pos <= 0.5 and psi <= 0.2
    return {"ok": bool(ok), "max_error": pos, "psi_late": psi, "status": m["status"]}


def _sine(amplitude: float, frequency: float, config=None) -> dict:
    res = _fly(
        _hover(
            {
                "type": "sine",
                "channel": "x",
                "amplitude": amplitude,
                "frequency": frequency,
                "start": 1.0,
            },
            30.0,
        ),
        config,
    )
    m = res.metrics
    return {"ok": res.meta["status"] == "completed", "swing": m["max_load_swing"]}


def _largest(flags: list[tuple[float, bool]]) -> float | None:
    """The largest amplitude below the first failure (None if the smallest fails)."""
    best = None
    for a, ok in flags:
        if not ok:
            break
        best = a
    return best


def run(args) -> dict:
    config = load_controller_config(args.controller)
    held = {}
    for name, (ch, sign) in HELD.items():
        cells = []
        for a in HELD_AMPLITUDES:
            r = _held(ch, sign * float(a), config)
            cells.append((float(a), r["ok"], r))
            if not r["ok"]:
                break
        held[name] = {
            "largest_N": _largest([(a, ok) for a, ok, _ in cells]),
            "cells": {f"{a:g}": r for a, _, r in cells},
        }
    sine = {}
    for f in SINE_FREQUENCIES:
        cells = []
        for a in SINE_AMPLITUDES:
            r = _sine(float(a), f, config)
            cells.append((float(a), r["ok"], r))
            if not r["ok"]:
                break
        sine[f"{f:g}"] = {
            "largest_N": _largest([(a, ok) for a, ok, _ in cells]),
            "cells": {f"{a:g}": r for a, _, r in cells},
        }
    return {"controller": args.controller or "shipped", "held": held, "sine": sine}


def _table(res: dict) -> str:
    lines = [
        f"controller {res['controller']}",
        "held force at hover, 60 s: the largest amplitude flown [N] (first failure)",
    ]
    for name, r in res["held"].items():
        last = list(r["cells"].items())[-1]
        why = "" if last[1]["ok"] else f"  ({last[0]} N: {last[1]['status']}, "
        if why:
            why += f"max err {last[1]['max_error']:.2f} m, yaw {last[1]['psi_late']:.2f} rad)"
        lines.append(f"  {name:<4} {r['largest_N']}{why}")
    lines.append(
        "sine along x at hover, 30 s: the largest amplitude flown [N], peak rope swing [rad]"
    )
    for f, r in res["sine"].items():
        cells = " ".join(
            f"{a}:{format(c['swing'], '.2f') if c['ok'] else 'lost'}" for a, c in r["cells"].items()
        )
        lines.append(f"  {f} Hz  {r['largest_N']}   {cells}")
    return "\n".join(lines)


if __name__ == "__main__":
    bench_main(
        run,
        "force_margin",
        __doc__,
        table=_table,
        arguments=controller_argument,
    )
