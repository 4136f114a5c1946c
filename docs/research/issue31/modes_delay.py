"""Dominant modes of the hardware cascade (candidate C, outer variant TAG at RATIO) with a sensor
delay [s]: which mode leaves the unit circle at the delay margin.
usage: modes_delay.py TAG RATIO dur,box DELAY [point]"""
import math, sys
import numpy as np
import analysis, modes as md
from modes import Candidate, build, NAMES
tag, ratio = sys.argv[1], int(sys.argv[2])
dur, box = (float(x) for x in sys.argv[3].split(","))
delay = float(sys.argv[4]); i = int(sys.argv[5]) if len(sys.argv) > 5 else 0
PT = dict(np.load("./points.npz"))
if tag != "shipped":
    PT.update({k: v for k, v in np.load(f"./outer_{tag}.npz").items()})
analysis.PTS = PT; md.PTS = PT
analysis.RATIO = ratio; md.RATIO = ratio
analysis.SHAPER["H"] = analysis.shaper_fir(dur, int(box))
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
lp = build(c, i=i, tr=0.05)
w, V = np.linalg.eig(lp.monodromy(meas_delay=delay))
To = lp.ratio * lp.T
for j in np.argsort(-np.abs(w))[:6:2]:
    v = np.abs(V[: len(lp.keep), j]); v = v / max(v.max(), 1e-300)
    print(f"delay {delay*1e3:.1f} ms |l|={abs(w[j]):.4f} f={abs(np.angle(w[j]))/(2*math.pi*To):.3f}Hz",
          [NAMES[lp.keep[q]] for q in np.argsort(-v)[:5]])
