"""Issue 31, session 18 (lead): paper, figure8 and delivery on the hardware vehicle, alone and behind the 40 Hz gyro filter + 10 ms delay."""
import json, copy
from tiltrotor._config import from_table
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim import run_closed_loop
hw = load_parameters("hardware")
CHAIN = [{"group": "all", "delay_ms": 10.0},
         {"group": "body_rates", "delay_ms": 10.0, "filter_order": 2, "filter_cutoff_hz": 40.0}]
for name in ("paper", "figure8", "delivery"):
    for chain in (False, True):
        d = copy.deepcopy(load_scenario(name).to_dict())
        if chain:
            d["measurement"] = CHAIN
        r = run_closed_loop(from_table(Scenario, d), params=hw)
        m = r.metrics
        print(json.dumps({"flight": name, "chain": chain, "status": r.meta["status"],
              "rms_xy": round(m["rms_xy"], 4), "rms_psi": round(m["rms_psi"], 4),
              "saturation_s": m["saturation_seconds"], "soft": m["qp_soft_steps"],
              "loop": r.meta.get("loop")}), flush=True)
