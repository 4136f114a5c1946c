"""Diagnostic: the hardware cascade (candidate C) at hover with the outer loop's direct read of the
inner loop's thrust command (Ou) removed. usage: diag_ou.py TAG RATIO dur,box ..."""
import sys
import numpy as np
import analysis, modes as md
from modes import Candidate, build
tag, ratio = sys.argv[1], int(sys.argv[2])
PT = dict(np.load("./points.npz"))
if tag != "shipped":
    PT.update({k: v for k, v in np.load(f"./outer_{tag}.npz").items()})
analysis.RATIO = ratio; md.RATIO = ratio
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K, _ = analysis.design(c)
for a in sys.argv[3:]:
    dur, box = (float(x) for x in a.split(","))
    analysis.SHAPER["H"] = analysis.shaper_fir(dur, int(box))
    for zero in (False, True):
        P = dict(PT)
        if zero:
            P["0_Ou"] = np.zeros_like(PT["0_Ou"])
        analysis.PTS = P; md.PTS = P
        lp = build(c, i=0, tr=0.05, K=K); r = lp.rho()
        dm = lp.delay_margin() if r < 1 else 0.0
        print(f"{tag} shaper {a} Ou {'zeroed' if zero else 'kept  '}: rho {r:.4f} delay {dm*1e3:.1f} ms", flush=True)
