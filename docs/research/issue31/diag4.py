import analysis, modes as md
from modes import *
import numpy as np
def with_zeroed(cols):
    PT = dict(np.load("./points.npz"))
    O = PT["0_Ox"].copy(); O[:, cols] = 0.0; PT["0_Ox"] = O
    analysis.PTS = PT; md.PTS = PT
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
for label, cols in [("none", []), ("theta,dtheta", [4, 14]), ("g2,dg2", [9, 19]), ("theta", [4]), ("dtheta", [14]), ("dx", [10]), ("all attitude", [3,4,5,13,14,15])]:
    with_zeroed(cols); lp = build(c); print(label, round(lp.rho(), 4))
# the paper too
def paper(cols):
    with_zeroed(cols); g=lambda k: analysis.PTS[f"0_{k}"]
    return Loop(g("Ac"), g("Bc"), maps_cascade(g("Jx"), g("Jr"), g("Js"), 0), TS, RATIO).rho()
print("paper", paper([]), "paper no theta,dtheta", paper([4,14]))
