import itertools
from modes import *
for bw_att, eps in itertools.product((8.0, 12.0, 16.0, 20.0, 30.0), (0.05,)):
    c = Candidate("C", rotor="lag", design_model="actuated", epsilon=eps, bandwidths=(4.0, bw_att, bw_att, 8.0))
    try:
        lp = build(c); li = build(c, inner_only=True)
        print(bw_att, eps, "cascade rho", round(lp.rho(),4), "inner-only delay", round(li.delay_margin()*1e3,1), "ms")
        modes(lp, 1)
    except Exception as e:
        print(bw_att, eps, "failed", type(e).__name__, str(e)[:100])
