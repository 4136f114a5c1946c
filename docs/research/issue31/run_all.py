"""Margins of a candidate at every operating point (cascade), both rotor lags.
usage: run_all.py NAME [shaper_duration] [box] [points]"""
import json, sys
import analysis
from analysis import *
name = sys.argv[1]
dur = float(sys.argv[2]) if len(sys.argv) > 2 else 0.14
box = int(sys.argv[3]) if len(sys.argv) > 3 else 10
pts = [int(p) for p in sys.argv[4].split(",")] if len(sys.argv) > 4 else list(range(18))
analysis.SHAPER["H"] = shaper_fir(dur, box)
CANDS = {
  "C": Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05),
  "C-none": Candidate("C-none", rotor="none", design_model="actuated", epsilon=0.05),
  "A": Candidate("A", rotor="lag", design_model="chain"),
  "C25": Candidate("C25", rotor="lag", design_model="actuated", epsilon=0.05, bandwidths=(4.0, 25.0, 25.0, 12.0)),
}
rows = evaluate(CANDS[name], pts, groups=("--groups" in sys.argv))
json.dump(rows, open(f"./res_{name}_{dur}_{box}.json", "w"), indent=1, default=float)
