import sys, numpy as np
from tiltrotor.sim import load_scenario, run_closed_loop
r = run_closed_loop(load_scenario().shortened(10.0))
np.save(sys.argv[1], r["x"])
