"""Delay robustness of the compensated cascade (issue 20): the paper square flown with a
measurement delay of d inner steps (12 ms each) while the controller compensates c steps, for
d = 0..8 and c = d-2..d+2, and a compensated 24 ms delay on mismatched vehicles. Each cell is
the square's rms planar error [m], or the time the vehicle was lost.

Usage: python benchmarks/delay_margin.py [--json] [--out results/bench_delay_margin.json]
"""

from __future__ import annotations

import copy
import dataclasses

from _common import bench_main

from tiltrotor._config import from_table
from tiltrotor.control.config import load_controller_config
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop

MAX_DELAY = 8
MISMATCH = (
    {"mass.load": 0.5},
    {"mass.load": 2.0},
    {"geometry.rope_length": 0.5},
    {"geometry.rope_length": 2.0},
    {"mass.main_body": 0.8},
    {"mass.main_body": 1.2},
)


def _config(steps: int):
    cfg = load_controller_config()
    inner = dataclasses.replace(cfg.inner, predict_steps=steps, predict_measured_delay=False)
    return dataclasses.replace(cfg, inner=inner)


def _scenario(delay: int, plant=None) -> Scenario:
    data = copy.deepcopy(load_scenario().to_dict())
    if delay:
        data["disturbance"] = [*data["disturbance"], {"type": "noise", "delay_steps": delay}]
    if plant:
        data["plant"] = dict(plant)
    return from_table(Scenario, data)


def _fly(sc, config) -> dict:
    try:
        res = run_closed_loop(sc, config)
    except IncompleteRun as exc:
        res = exc.results
    m = res.metrics
    lost = res.meta["status"] != "completed"
    return {
        "status": m["status"],
        "rms_xy": m["rms_xy"],
        "lost_at": float(res["t"][-1]) if lost else None,
    }


def run() -> dict:
    grid = {}
    for d in range(MAX_DELAY + 1):
        for c in range(max(0, d - 2), min(MAX_DELAY, d + 2) + 1):
            grid[f"{d},{c}"] = _fly(_scenario(d), _config(c))
    mismatch = {
        ", ".join(f"{k} x{v:g}" for k, v in p.items()): {
            "compensated_24ms": _fly(_scenario(2, p), _config(2)),
            "undelayed": _fly(_scenario(0, p), _config(0)),
        }
        for p in MISMATCH
    }
    held = all(grid[f"{d},{d}"]["status"] == "completed" for d in range(MAX_DELAY + 1))
    off_by_one = [k for k, v in grid.items() if abs(_offset(k)) == 1 and v["status"] == "completed"]
    return {
        "grid": grid,
        "mismatch": mismatch,
        "exact_compensation_flies_up_to_steps": MAX_DELAY if held else None,
        "off_by_one_step_flown": off_by_one,
    }


def _offset(key: str) -> int:
    """c - d of a grid key "d,c"."""
    d, c = (int(v) for v in key.split(","))
    return c - d


def _table(res: dict) -> str:
    lines = ["actual delay d [steps] x compensated c: rms_xy [m] or lost at [s]"]
    for d in range(MAX_DELAY + 1):
        cells = []
        for c in range(d - 2, d + 3):
            r = res["grid"].get(f"{d},{c}")
            if r is None:
                cells.append(f"{'-':>10}")
            elif r["lost_at"] is None:
                cells.append(f"{r['rms_xy']:10.4f}")
            else:
                cells.append(f"{'lost ' + format(r['lost_at'], '.1f'):>10}")
        lines.append(f"d={d}  c=d-2..d+2 " + " ".join(cells))
    lines.append("compensated 24 ms on a mismatched vehicle (rms_xy; undelayed in brackets)")
    for name, r in res["mismatch"].items():
        a, b = r["compensated_24ms"], r["undelayed"]
        lines.append(f"  {name:<26} {a['rms_xy']:.4f} ({b['rms_xy']:.4f}) {a['status']}")
    return "\n".join(lines)


if __name__ == "__main__":
    bench_main(run, "delay_margin", __doc__, table=_table)
