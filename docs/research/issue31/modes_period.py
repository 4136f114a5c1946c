"""Dominant modes of the hardware cascade (candidate C) with an outer variant of another period.
usage: modes_period.py TAG RATIO dur,box [point]"""
import sys
import numpy as np
import analysis, modes as md
from modes import Candidate, build, modes
tag, ratio = sys.argv[1], int(sys.argv[2])
dur, box = (float(x) for x in sys.argv[3].split(","))
i = int(sys.argv[4]) if len(sys.argv) > 4 else 0
PT = dict(np.load("./points.npz"))
PT.update({k: v for k, v in np.load(f"./outer_{tag}.npz").items()})
analysis.PTS = PT; md.PTS = PT
analysis.RATIO = ratio; md.RATIO = ratio
analysis.SHAPER["H"] = analysis.shaper_fir(dur, int(box))
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
modes(build(c, i=i, tr=0.05), k=6)
