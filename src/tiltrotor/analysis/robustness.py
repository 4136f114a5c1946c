"""Robustness table: the scenario with perturbed plants (controllers keep the nominal model) and the
literal eq. (33) variant of the MPC."""

from __future__ import annotations

import dataclasses

from ..control.config import load_controller_config
from ..model.params import load_parameters
from ..model.simulate import SimulationError
from ..scenario.scenario import load_scenario
from ..sim.closed_loop import LostControl, run_closed_loop
from ..sim.criteria import PERTURBED_RELAX, TRACKING_BOUNDS, within_bounds

__all__ = ["CASES", "BOUNDS", "robustness_table", "within_bounds"]

#: (name, plant overrides) — factors on the TOML keys of params/paper.toml.
CASES = (
    ("nominal", {}),
    ("load mass +30%", {"mass.load": 1.3}),
    ("load mass -30%", {"mass.load": 0.7}),
    ("rope +20%", {"geometry.rope_length": 1.2}),
    ("rope -20%", {"geometry.rope_length": 0.8}),
    ("body mass +10%", {"mass.main_body": 1.1}),
    ("body mass -10%", {"mass.main_body": 0.9}),
)

#: Acceptance bounds of the paper scenario (issue 5), relaxed by PERTURBED_RELAX (2x) for the
#: perturbed cases: :data:`tiltrotor.sim.criteria.TRACKING_BOUNDS`, re-exported.
BOUNDS = TRACKING_BOUNDS


def robustness_table(
    scenario_path=None, controller_path=None, params_path=None, duration=None, quiet=True
) -> list[dict]:
    scenario = load_scenario(scenario_path)
    if duration is not None:
        scenario = scenario.shortened(duration)
    params = load_parameters(params_path)
    config = load_controller_config(controller_path, params)
    literal = dataclasses.replace(
        config, outer=dataclasses.replace(config.outer, initial_condition="literal")
    )
    runs = [(name, scenario.with_plant(ov), config) for name, ov in CASES]
    runs.append(("literal eq. (33)", scenario, literal))
    rows = []
    for name, sc, cfg in runs:
        row = {
            "case": name,
            "plant": dict(sc.plant),
            "initial_condition": cfg.outer.initial_condition,
        }
        try:
            res = run_closed_loop(sc, cfg, params, progress=not quiet)
            m = res.meta["metrics"]
            row.update(m)
            relax = 1.0 if name == "nominal" else PERTURBED_RELAX
            row["stable"] = within_bounds(m, relax)
        except (SimulationError, LostControl) as exc:  # a lost case is a row, not the end
            row.update(
                {
                    k: float("nan")
                    for k in ("rms_xy", "rms_z", "rms_psi", "max_gamma_dev", "saturation_seconds")
                }
            )
            row.update(
                {
                    "qp_fallbacks": -1,
                    "qp_soft_steps": -1,
                    "E_violations": -1,
                    "V_violations": -1,
                    "stable": False,
                    "error": str(exc)[:200],
                }
            )
        rows.append(row)
    return rows
