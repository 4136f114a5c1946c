"""Hardware candidate C inside the cascade with an outer variant of another outer period
(outer_TAG.npz from outer_variant.py, which holds that variant's outer Jacobians and shaper FIR).
usage: eval_period.py TAG RATIO [dur,box ...] [--points=0,7] [--full]
RATIO = T_so / T_si of the variant (5 for 60 ms). Without dur,box the variant's own shaper (its
H in outer_TAG.npz) is used. --full: rho, sensor delay margin and loop-at-a-time disks (evaluate);
otherwise rho and delay margin for rotor lags 30 / 50 ms."""
import sys
import numpy as np
import analysis, modes as md
from modes import Candidate, build
from analysis import evaluate
tag, ratio = sys.argv[1], int(sys.argv[2])
shapers = [tuple(float(x) for x in a.split(",")) for a in sys.argv[3:] if "," in a and not a.startswith("--")]
pts = [0]
for a in sys.argv:
    if a.startswith("--points="): pts = [int(p) for p in a.split("=")[1].split(",")]
full = "--full" in sys.argv
PT = dict(np.load("./points.npz"))
PT.update({k: v for k, v in np.load(f"./outer_{tag}.npz").items()})
analysis.PTS = PT; md.PTS = PT
analysis.RATIO = ratio; md.RATIO = ratio
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K, _ = analysis.design(c)
for sh in shapers or [None]:
    if sh is None:
        analysis.SHAPER.pop("H", None); label = "own"
    else:
        analysis.SHAPER["H"] = analysis.shaper_fir(sh[0], int(sh[1])); label = f"{sh[0]},{int(sh[1])}"
    if full:
        print(f"{tag} shaper {label}", flush=True); evaluate(c, pts, K=K); continue
    for i in pts:
        for tr in (0.03, 0.05):
            lp = build(c, i=i, tr=tr, K=K); r = lp.rho()
            dm = lp.delay_margin() if r < 1 else 0.0
            print(f"{tag} pt {i} shaper {label} tr {tr}: rho {r:.4f} delay {dm*1e3:.1f} ms", flush=True)
