"""h7: eval_outer.py with the inner candidate C's bandwidths as an option.
usage: h7_eval.py TAG dur,box [--bw=4,20,20,8] [--points=0,7] [--full | --inner]
Without --full: rho and sensor delay margin for plant rotor lags 30 / 50 ms; --full: evaluate()
(rho, delay, loop-at-a-time disks at f_R, f_L, alpha_c R, alpha_c L, both rotor lags); --inner: the same for the inner loop alone."""
import sys
import numpy as np
import analysis, modes as md
from analysis import Candidate, evaluate
from modes import build
tag = sys.argv[1]
dur, box = (float(v) for v in sys.argv[2].split(","))
opts = dict(a[2:].split("=", 1) if "=" in a else (a[2:], "") for a in sys.argv[3:])
pts = [int(p) for p in opts.get("points", "0").split(",")]
bw = tuple(float(v) for v in opts.get("bw", "4,20,20,8").split(","))
PT = dict(np.load("./points.npz"))
if tag != "shipped":
    PT.update({k: v for k, v in np.load(f"./outer_{tag}.npz").items()})
analysis.PTS = PT; md.PTS = PT
analysis.SHAPER["H"] = analysis.shaper_fir(dur, int(box))
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05, bandwidths=bw)
K, _ = analysis.design(c)
if "inner" in opts:  # the inner loop alone (outer loop open; x, y, dx, dy dropped)
    print(f"inner alone, bw {bw}", flush=True)
    evaluate(c, pts, inner_only=True, K=K)
elif "full" in opts:
    print(f"{tag} shaper {dur},{int(box)} bw {bw}", flush=True)
    evaluate(c, pts, K=K)
else:
    for i in pts:
        for tr in (0.03, 0.05):
            lp = build(c, i=i, tr=tr, K=K); r = lp.rho()
            dm = lp.delay_margin() if r < 1 else 0.0
            print(f"{tag} pt {i} shaper {dur},{int(box)} bw {bw} tr {tr}: rho {r:.4f} delay {dm*1e3:.1f} ms", flush=True)
