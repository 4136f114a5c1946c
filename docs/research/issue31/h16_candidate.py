"""Issue 31 follow-up (h16): one candidate of the hardware controller, judged at once: its design,
the margins at every operating point (held -x among them), the paper scenario, and the held 4 N
pushes (the first ``held_seconds``, default 20 s, of the envelope's minute) and 4 N gusts the
envelope failed. Prints the row and appends it to ./results.jsonl.

usage: h16_candidate.py NAME 'JSON overrides {"outer": {...}, "inner": {...}}' [held_seconds]

The overrides apply over the shipped params/hardware-controller.toml. The table of the h16 report
(the comments of outer.R and outer.disturbance_gain there) was measured over its earlier
outer.disturbance_gain = 0.03: to reproduce a row, set the gain explicitly, e.g.
h16_candidate.py r15 '{"outer": {"R": [0.0887574, 0.0666667], "disturbance_gain": 0.03}}'.
"""

import dataclasses
import json
import sys
import time
import tomllib
from pathlib import Path

from threadpoolctl import threadpool_limits

import tiltrotor
from tiltrotor.analysis import margins
from tiltrotor.analysis.envelope import envelope_cases, run_case
from tiltrotor.analysis.steady_state import operating_points
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim import run_closed_loop
from tiltrotor.sim.thresholds import vehicle_thresholds

FLOWN = ("held +x 4 N", "held -x 4 N", "held diagonal 4 N", "held +y 4 N", "held figure8 +y 4 N")
FLOWN += ("gust +x 4 N", "gust +y 4 N")


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(a) for a in v) + "]"
    return repr(v)


def candidate_file(name: str, overrides: dict) -> Path:
    """The shipped hardware controller with ``overrides``, written to ./cand_NAME.toml."""
    src = Path(tiltrotor.__file__).parent / "params" / "hardware-controller.toml"
    table = tomllib.loads(src.read_text())
    for section, keys in overrides.items():
        table.setdefault(section, {}).update(keys)
    path = Path(f"cand_{name}.toml")
    path.write_text(
        "".join(
            f"[{s}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in kv.items())
            for s, kv in table.items()
        )
    )
    return path


def least_disk(row: dict) -> tuple:
    """(gain [dB], phase [deg], loop) of a point's weakest loop."""
    return min((v["gain_db"], v["phase_deg"], k) for k, v in row["loops"].items())


def margin_summary(config, params, design, base) -> dict:
    targets = vehicle_thresholds(params).margins
    with threadpool_limits(limits=1, user_api="blas"):
        rows = [
            margins._point_margins(p, base, config, params, design, targets)
            for p in operating_points()
        ]
    hx = next(r for r in rows if r["point"]["name"] == "held -x 4 N")
    rest = [r for r in rows if r is not hx]  # the 18 points before held -x joined them
    worst = min(rest, key=lambda r: least_disk(r)[0])
    g, ph, loop = least_disk(worst)
    gx, phx, loopx = least_disk(hx)
    dms = [1e3 * r["min_delay_margin"] for r in rest]
    return {
        "all_meet_18": all(r["meets_targets"] for r in rest),
        "fails": [r["point"]["name"] for r in rows if not r["meets_targets"]],
        "least_disk": [worst["point"]["name"], round(g, 2), round(ph, 2), loop],
        "delay_margin_ms": [round(min(dms), 1), round(max(dms), 1)],
        # h18: every point's weakest loop [dB, deg] and its least delay margin [ms]
        "per_point": {
            r["point"]["name"]: [
                *(round(v, 2) for v in least_disk(r)[:2]),
                round(1e3 * r["min_delay_margin"], 1),
            ]
            for r in rows
        },
        "held_-x_margin": [
            round(gx, 2),
            round(phx, 1),
            loopx,
            round(1e3 * hx["min_delay_margin"], 1),
        ],
    }


def main() -> None:
    name, overrides = sys.argv[1], json.loads(sys.argv[2])
    held_seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 20.0
    params = load_parameters("hardware")
    config = load_controller_config(candidate_file(name, overrides))
    t0 = time.time()
    design, _ = get_design(params, config)
    out = {"name": name, "over": overrides, "design_s": round(time.time() - t0, 1)}
    base = load_scenario("paper")
    out |= margin_summary(config, params, design, base)
    m = run_closed_loop(base, config, params, design=design).meta["metrics"]
    keys = ("status", "rms_xy", "rms_psi", "saturation_seconds", "qp_soft_steps", "qp_fallbacks")
    out["paper"] = {k: m[k] for k in keys}
    out["peaks"] = {}
    for case in (c for c in envelope_cases(base) if c.name in FLOWN):
        if case.kind == "held" and "figure8" not in case.name:
            sim = dataclasses.replace(case.scenario.simulation, duration=held_seconds)
            case = dataclasses.replace(
                case, scenario=dataclasses.replace(case.scenario, simulation=sim)
            )
        row = run_case(case, config, params, design, vehicle_thresholds(params))
        out["peaks"][case.name] = {
            k: row.get(k) for k in ("max_error", "status", "recovered", "tilt_torque_hf_rms")
        }
    print(json.dumps(out))
    with open("results.jsonl", "a") as fh:
        fh.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
