"""Command-line interface: a thin layer over the library."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

__all__ = ["main"]


def _cmd_trim(args) -> int:
    from .model import TRIM_KEYS, load_plant

    plant = load_plant(args.params)
    tr = plant.trim(psi=args.psi)
    values = tr.as_dict()
    if args.json:
        print(json.dumps(values))
        return 0
    units = {"f_R": "N", "f_L": "N", "tau_alpha_R": "N m", "tau_alpha_L": "N m"}
    print(f"Hover trim (psi = {args.psi:g} rad), residual max|G - B u| = {tr.residual:.2e}")
    print(f"{'unknown':<12} {'value':>16}  unit")
    for k in TRIM_KEYS:
        print(f"{k:<12} {values[k]:>16.9g}  {units.get(k, 'rad')}")
    return 0


def _cmd_openloop(args) -> int:
    from .model import Q_NAMES, load_plant

    plant = load_plant(args.params)
    tr = plant.trim()
    x0 = tr.x.copy()
    x0[10 + 8] = args.swing  # initial load swing rate dgamma_1 [rad/s]
    sim = plant.simulator(dt=args.dt)
    t, X = sim.simulate(x0, tr.u, duration=args.duration, T=0.012)
    print(f"Open-loop run at the trim inputs, load kicked with dgamma_1 = {args.swing} rad/s")
    print(f"{'t [s]':>6} " + " ".join(f"{n:>9}" for n in Q_NAMES))
    for k in range(0, len(t), max(1, len(t) // 10)):
        print(f"{t[k]:6.2f} " + " ".join(f"{v:9.4f}" for v in X[k, :10]))
    print("(no controller: the vehicle drifts away from hover, as an unstable open loop should)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tiltrotor", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("trim", help="hover trim of the plant")
    p.add_argument("--params", default=None, help="plant parameter TOML (default: paper)")
    p.add_argument("--psi", type=float, default=0.0, help="yaw of the trim [rad]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_trim)

    p = sub.add_parser("openloop", help="open-loop plant run from trim with a load kick")
    p.add_argument("--params", default=None)
    p.add_argument("--duration", type=float, default=3.0, help="[s]")
    p.add_argument("--swing", type=float, default=0.5, help="initial dgamma_1 [rad/s]")
    p.add_argument("--dt", type=float, default=1e-3, help="RK4 step [s]")
    p.set_defaults(func=_cmd_openloop)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    np.set_printoptions(precision=6, suppress=True)
    try:
        return int(args.func(args) or 0)
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"tiltrotor: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
