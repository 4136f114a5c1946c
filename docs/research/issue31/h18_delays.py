"""Issue 31 follow-up (h18): the envelope's measurement-delay cases at the delay in seconds they
have at the paper's 12 ms inner period. Their noise entries count inner steps (``delay_steps``):
at a 6 ms inner period "delay 2 steps" is 12 ms, not 24 ms. Flies each delay case with the
steps scaled by 12 ms / inner.Ts, judged as the envelope judges it (rms_xy <= 0.08 m).

usage: h18_delays.py ['JSON overrides']   (over params/hardware-controller.toml, as
h16_candidate.py; default none: the shipped controller)
"""

import dataclasses
import json
import sys

from h16_candidate import candidate_file

from tiltrotor._config import from_table
from tiltrotor.analysis.envelope import margin_cases, run_case
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim.thresholds import vehicle_thresholds

PAPER_TS = 0.012  # [s] the inner period the envelope's delay cases were written for

overrides = json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}
params = load_parameters("hardware")
config = load_controller_config(candidate_file("h18_delays", overrides))
design, _ = get_design(params, config)
scale = round(PAPER_TS / config.inner.Ts)
for case in (c for c in margin_cases(load_scenario("paper")) if c.kind == "delay"):
    data = case.scenario.to_dict()
    for d in data["disturbance"]:
        if d["type"] == "noise":
            d["delay_steps"] *= scale
    scaled = dataclasses.replace(case, scenario=from_table(Scenario, data))
    row = run_case(scaled, config, params, design, vehicle_thresholds(params))
    ms = 1e3 * case.value * PAPER_TS
    print(
        f"{case.name:30s} {ms:4.0f} ms ({case.value * scale} steps): rms_xy "
        f"{row['rms_xy']:.3f} m, max error {row['max_error']:.3f} m, {row['status']}, "
        f"recovered {row['recovered']}"
    )
