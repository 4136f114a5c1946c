"""Judge an estimator tuning: python cand.py JSON"""
import sys, json, dataclasses
import numpy as np
from tiltrotor.sim import load_scenario, run_closed_loop
from tiltrotor.sim.closed_loop import LostControl
from tiltrotor.analysis.envelope import envelope_cases
ch = json.loads(sys.argv[1]); what = sys.argv[2].split(",") if len(sys.argv) > 2 else ["seeds", "rtk", "gnss", "mass"]
def tuned(sc):
    return dataclasses.replace(sc, estimator=dataclasses.replace(sc.estimator, **ch))
def fly(sc, seed):
    sc = tuned(dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, seed=seed)))
    try:
        r = run_closed_loop(sc); m = r.metrics
        return (r.meta["status"], round(m["rms_xy"], 4), round(m["nees_state_inside"], 3), round(m["estimate_rms_load"], 4))
    except LostControl as e:
        return ("lost", str(e)[:40])
if "seeds" in what:
    res = [fly(load_scenario("paper-mocap"), s) for s in range(2, 10)]
    print("mocap seeds 2-9", res, "mean inside", np.mean([r[2] for r in res if len(r) > 2]), flush=True)
if "rtk" in what:
    print("rtk", [fly(load_scenario("paper-rtk"), s) for s in range(2)], flush=True)
if "gnss" in what:
    print("gnss", [fly(load_scenario("paper-gnss"), s) for s in range(2)], flush=True)
if "mass" in what:
    cases = {c.name: c.scenario for c in envelope_cases(load_scenario("paper-mocap"))}
    for f in ("1.2", "0.8"):
        res = [fly(cases[f"mass.main_body x{f}"], s) for s in range(10)]
        ok = sum(r[0] == "completed" and r[1] <= 0.15 for r in res)
        print("mass", f, ok, "/10", res, flush=True)
