"""Cascade spectral radius at hover with the attitude shaper changed (duration, box): H only."""
import dataclasses, numpy as np
import analysis, modes as md
from modes import *
from tiltrotor.analysis.margins import _shaper_fir
from tiltrotor.control.config import load_controller_config
cfg0 = load_controller_config()
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
PT = dict(np.load("./points.npz"))
for dur, box in ((0.14, 10), (0.10, 10), (0.12, 10), (0.16, 10), (0.2, 10), (0.14, 15), (0.14, 20), (0.10, 20), (0.06, 20)):
    cfg = dataclasses.replace(cfg0, inner=dataclasses.replace(cfg0.inner, shaper_duration=dur, shaper_box=box))
    PT["0_H"] = _shaper_fir(cfg)
    analysis.PTS = PT; md.PTS = PT
    lp = build(c)
    g = lambda k: PT[f"0_{k}"]
    paper = Loop(g("Ac"), g("Bc"), maps_cascade(g("Jx"), g("Jr"), g("Js"), 0), TS, RATIO).rho()
    print(f"duration {dur} box {box}: hw rho {lp.rho():.4f}   paper rho {paper:.4f}", flush=True)
