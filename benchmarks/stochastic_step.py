"""The compiled outer step of the stochastic tube against the robust one (issue 34), in one run.

The paper scenario's first 10 s, flown in the compiled loop by the shipped (robust) tube and by
the stochastic tubes at p = 0.9 and 0.99 (Chebyshev PRS), alternated ``--repeats`` times in one
process, so that the machine's load falls on all three alike; prints each flight's median and
99th percentile outer step [us], their medians, each against the robust tube's, and the
fraction of the stochastic tube's steps whose QP from the measured error was infeasible (the
recovery initialisation's second solve, from the nominal state).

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
#: The tail percentile reported [%].
TAIL = 99.0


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
    med: dict[str, list[float]] = {name: [] for name in configs}
    tail: dict[str, list[float]] = {name: [] for name in configs}
    second: dict[str, list[float]] = {name: [] for name in configs}
    for _ in range(args.repeats):
        for name, cfg in configs.items():
            res = run_closed_loop(scenario, cfg, loop="compiled")
            us = np.asarray(res["t_outer"]) * 1e6
            med[name].append(float(np.median(us)))
            tail[name].append(float(np.percentile(us, TAIL)))
            second[name].append(float(np.mean(res["outer_recovery"])))
    ref_med, ref_tail = np.median(med["robust"]), np.median(tail["robust"])
    for name in configs:
        m, t = np.median(med[name]), np.median(tail[name])
        print(
            f"{name}: outer step per flight [us] median {np.round(med[name], 1).tolist()}, "
            f"p{TAIL:g} {np.round(tail[name], 1).tolist()}; medians {m:.1f} ({m / ref_med:.2f} x "
            f"robust), p{TAIL:g} {t:.1f} ({t / ref_tail:.2f} x robust); steps with a second "
            f"solve {100 * np.mean(second[name]):.1f} %"
        )


if __name__ == "__main__":
    main()
