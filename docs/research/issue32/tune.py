import sys, json
import numpy as np
from tiltrotor.sim import load_scenario, run_closed_loop
from tiltrotor._config import from_table
from tiltrotor.scenario.scenario import Scenario
SEEDS = [int(s) for s in sys.argv[2].split(",")] if len(sys.argv) > 2 else [0, 1, 2]
def evaluate(changes, name="paper-mocap", seeds=SEEDS):
    """Mean over the seeds of [NEES inside, NEES mean, rms_xy, load-angle estimate rms]."""
    out = []
    for sd in seeds:
        d = load_scenario(name).to_dict(); d["simulation"]["seed"] = sd
        d["estimator"].update(changes)
        m = run_closed_loop(from_table(Scenario, d), loop="compiled").metrics
        out.append([m["nees_state_inside"], m["nees_state_mean"], m["rms_xy"], m["estimate_rms_load"]])
    return np.array(out).mean(axis=0)
#: the search's start: the [estimator] defaults before session 17
base = dict(velocity_noise=0.001, rate_noise=0.1, tilt_rate_noise=0.005, load_rate_noise=0.0005, angle_noise=1e-4, force_noise=0.5)
if __name__ == "__main__" and sys.argv[1] == "scan":
    print("base", evaluate({}).round(4))
    for k, v in base.items():
        for f in (0.3, 3.0):
            print(k, f, evaluate({k: v * f}).round(4), flush=True)
elif __name__ == "__main__":
    ch = json.loads(sys.argv[1]); print(ch, evaluate(ch).round(4))
