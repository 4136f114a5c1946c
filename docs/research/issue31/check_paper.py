"""Cross-check of lin.Loop + analysis.maps_cascade against tiltrotor.analysis.margins on the
paper vehicle at hover (same Jacobians): spectral radius, sensor delay margin, disk margins."""
import numpy as np
from analysis import PTS, maps_cascade, TS, RATIO
from lin import Loop
from tiltrotor.analysis.margins import LinearCascade
i = 0
g = lambda k: PTS[f"{i}_{k}"]
lc = LinearCascade(Ac=g("Ac"), Bc=g("Bc"), Jx=g("Jx"), Jr=g("Jr"), Js=g("Js"), Ox=g("Ox"), Ou=g("Ou"), Oo=g("Oo"), H=g("H"), Ts=TS, ratio=RATIO)
mine = Loop(g("Ac"), g("Bc"), maps_cascade(g("Jx"), g("Jr"), g("Js"), i), TS, RATIO)
print("rho margins.py", lc.spectral_radius(), "mine", mine.rho())
print("delay margins.py", lc.delay_margin(None), "mine", mine.delay_margin())
for ch in range(4):
    print(ch, lc.disk_margin((ch,))["gain_db"], mine.disk(ch)["gain_db"])
