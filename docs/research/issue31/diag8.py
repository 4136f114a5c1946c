import sys, numpy as np, analysis, modes as md
from modes import *
tag = sys.argv[1]
PT = dict(np.load("./points.npz")); PT.update(dict(np.load(f"./outer_{tag}.npz")))
analysis.PTS = PT; md.PTS = PT
analysis.SHAPER["H"] = analysis.shaper_fir(float(sys.argv[2]), int(sys.argv[3]))
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
modes(build(c, tr=0.05), 3)
