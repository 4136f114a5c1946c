"""The compiled outer step of the stochastic tube against the robust one (issue 34), in one run.

The paper scenario's first 10 s, flown in the compiled loop by the shipped (robust) tube and by
the stochastic tubes at p = 0.9 and 0.99 (Chebyshev PRS), alternated ``--repeats`` times in one
process, so that the machine's load falls on all three alike; prints each flight's median outer
step [us] and their median.

Usage: python benchmarks/stochastic_step.py [--repeats 5]
"""

from __future__ import annotations

import argparse

import numpy as np

from tiltrotor.control.baselines import configure
from tiltrotor.control.config import load_controller_config
from tiltrotor.sim import load_scenario, run_closed_loop

#: The flight: the paper scenario's first seconds [s].
DURATION = 10.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="flights per controller")
    args = ap.parse_args()
    base = load_controller_config()
    configs = {"robust": base}
    for level in (0.9, 0.99):
        over = {"outer.guarantee": "stochastic", "outer.chance_level": level}
        configs[f"stochastic{round(100 * level)}"] = configure(base, over, "benchmark")
    scenario = load_scenario().shortened(DURATION)
    steps: dict[str, list[float]] = {name: [] for name in configs}
    for _ in range(args.repeats):
        for name, cfg in configs.items():
            res = run_closed_loop(scenario, cfg, loop="compiled")
            steps[name].append(res.metrics["outer_step_us_median"])
    for name, v in steps.items():
        print(
            f"{name}: outer step median per flight [us] {np.round(v, 1).tolist()}, "
            f"median {np.median(v):.1f}"
        )


if __name__ == "__main__":
    main()
