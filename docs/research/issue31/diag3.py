import analysis
from modes import *
orig = analysis.maps_cascade
def no_alpha(Jx, Jr, Js, i):
    saved = PTS[f"{i}_Ox"]
    class P(dict): pass
    return orig(Jx, Jr, Js, i)
import numpy as np
PT = dict(PTS)
for key in list(PT):
    if key.endswith("_Ox"):
        O = PT[key].copy(); O[:, 6:8] = 0.0; O[:, 16:18] = 0.0; PT[key] = O
analysis.PTS = PT
import modes as md; md.PTS = PT
for bw in (12.0, 16.0, 20.0):
    c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05, bandwidths=(4.0, bw, bw, 8.0))
    lp = build(c); print(bw, "cascade rho without the outer loop's alpha feedback", round(lp.rho(),4)); modes(lp, 2)
