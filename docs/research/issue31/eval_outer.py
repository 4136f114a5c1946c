"""hw candidate C at the given points with an outer variant (outer_TAG.npz) and shaper choices.
usage: eval_outer.py TAG [dur,box ...] [--points 0] [--full]"""
import sys, numpy as np
import analysis, modes as md
from modes import *
tag = sys.argv[1]
shapers = [tuple(float(x) for x in a.split(",")) for a in sys.argv[2:] if "," in a and not a.startswith("--")]
pts = [0]
for a in sys.argv:
    if a.startswith("--points="): pts = [int(p) for p in a.split("=")[1].split(",")]
full = "--full" in sys.argv
PT = dict(np.load("./points.npz"))
if tag != "shipped":
    PT.update({k: v for k, v in np.load(f"./outer_{tag}.npz").items()})
analysis.PTS = PT; md.PTS = PT
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
for dur, box in shapers or [(0.14, 10)]:
    analysis.SHAPER["H"] = analysis.shaper_fir(dur, int(box))
    if full:
        evaluate(c, pts); continue
    for i in pts:
        for tr in (0.03, 0.05):
            lp = build(c, i=i, tr=tr); r = lp.rho()
            dm = lp.delay_margin() if r < 1 else 0.0
            print(f"{tag} pt {i} shaper {dur},{int(box)} tr {tr}: rho {r:.4f} delay {dm*1e3:.1f} ms", flush=True)
