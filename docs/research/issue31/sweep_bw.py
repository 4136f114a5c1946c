import sys, analysis
from modes import *
analysis.SHAPER["H"] = analysis.shaper_fir(float(sys.argv[1]), int(sys.argv[2]))
for bw in [(4, 20, 20, 12), (4, 20, 20, 16), (6, 20, 20, 12), (4, 25, 25, 12)]:
    c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05, bandwidths=tuple(float(b) for b in bw))
    out = []
    try:
        for i in (0, 7, 9, 11, 14, 17):
            lp = build(c, i=i, tr=0.05); out.append(f"{FACTS[i]['name'][:10]}:{lp.rho():.3f}")
    except Exception as e:
        out.append(str(e)[:60])
    print(bw, " ".join(out), flush=True)
