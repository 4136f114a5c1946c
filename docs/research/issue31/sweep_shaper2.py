"""Hover cascade: spectral radius and sensor delay margin vs the shaper (duration, box)."""
import analysis, itertools
from modes import *
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
for dur, box in itertools.product((0.06, 0.09, 0.12), (10, 15, 20)):
    analysis.SHAPER["H"] = analysis.shaper_fir(dur, box)
    lp = build(c, tr=0.05)
    r = lp.rho()
    dm = lp.delay_margin() if r < 1 else 0.0
    print(f"dur {dur} box {box}: rho {r:.4f} delay {dm*1e3:.1f} ms", flush=True)
